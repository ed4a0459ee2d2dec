"""Stockfish discovery, configuration and crash/hang recovery."""

from __future__ import annotations

import os
import signal

import chess
import pytest

from envs.chess.stockfish import (
    StockfishConfig,
    StockfishEngine,
    StockfishNotFoundError,
    find_stockfish,
)


def test_missing_binary_names_install_command(monkeypatch, tmp_path):
    monkeypatch.setenv("VQM_STOCKFISH", str(tmp_path / "no-such-stockfish"))
    with pytest.raises(StockfishNotFoundError, match="apt-get install -y stockfish"):
        find_stockfish()
    with pytest.raises(StockfishNotFoundError, match="no-such-stockfish"):
        StockfishEngine(StockfishConfig(path=str(tmp_path / "no-such-stockfish")))


def test_finds_usr_games_without_path(monkeypatch, stockfish_path):
    monkeypatch.delenv("VQM_STOCKFISH", raising=False)
    monkeypatch.setenv("PATH", "/nonexistent")
    assert os.path.basename(find_stockfish()) == "stockfish"


def test_config_validation():
    with pytest.raises(ValueError, match="skill_level"):
        StockfishConfig(skill_level=21)
    with pytest.raises(ValueError, match="limit"):
        StockfishConfig(move_time_s=None)


@pytest.mark.parametrize(
    "limit",
    [{"nodes": 200, "move_time_s": None}, {"depth": 3, "move_time_s": None}, {"move_time_s": 0.01}],
)
def test_plays_legal_moves_under_each_limit(stockfish_path, limit):
    with StockfishEngine(StockfishConfig(skill_level=5, **limit)) as engine:
        board = chess.Board()
        for _ in range(6):
            move = engine.play(board)
            assert board.is_legal(move)
            board.push(move)
        assert engine.incidents == 0


def test_restarts_after_crash_and_continues_same_position(stockfish_path):
    with StockfishEngine(StockfishConfig(skill_level=0, move_time_s=0.01)) as engine:
        board = chess.Board()
        board.push(engine.play(board))
        old_pid = engine.pid
        os.kill(old_pid, signal.SIGKILL)
        move = engine.play(board)
        assert board.is_legal(move)
        assert engine.incidents == 1 and engine.pid != old_pid


def test_restarts_after_hang(stockfish_path):
    config = StockfishConfig(skill_level=0, nodes=100, move_time_s=None, answer_timeout_s=1.0)
    with StockfishEngine(config) as engine:
        board = chess.Board()
        old_pid = engine.pid
        os.kill(old_pid, signal.SIGSTOP)  # alive but silent
        move = engine.play(board)
        assert board.is_legal(move)
        assert engine.incidents == 1 and engine.pid != old_pid
