"""The match runner plays complete games and writes consistent PGN and JSON."""

from __future__ import annotations

import json
import os

import chess
import chess.pgn
import pytest

from evaluators import match


def read_games(path):
    games = []
    with open(path, encoding="utf-8") as f:
        while (game := chess.pgn.read_game(f)) is not None:
            games.append(game)
    return games


def test_random_vs_stockfish_alternating(tmp_path, stockfish_path):
    out = tmp_path / "m"
    code = match.main(
        [
            "--white",
            "random,seed=1",
            "--black",
            "stockfish:0,movetime=0.01",
            "--games",
            "2",
            "--alternate-colors",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert code == 0
    games = read_games(out / "games.pgn")
    assert [g.headers["White"] for g in games] == ["random,seed=1", "stockfish:0,movetime=0.01"]
    results = json.loads((out / "results.json").read_text())
    for game in games:
        board = game.board()
        for move in game.mainline_moves():
            assert board.is_legal(move)
            board.push(move)
        assert game.headers["Result"] in ("1-0", "0-1", "1/2-1/2")
        assert game.headers["Termination"]
        assert int(game.headers["PlyCount"]) == len(list(game.mainline_moves()))
    rnd = results["agents"]["random,seed=1"]
    assert rnd["as_white"]["games"] == 1 and rnd["as_black"]["games"] == 1
    sf = results["agents"]["stockfish:0,movetime=0.01"]["total"]
    assert sf["wins"] == rnd["total"]["losses"] and sf["draws"] == rnd["total"]["draws"]
    lo, hi = sf["score_ci95"]
    assert 0 <= lo <= sf["score"] <= hi <= 1


def test_same_agent_both_sides_and_ply_cap(tmp_path):
    results = match.run_match(
        "random,seed=2", "random,seed=2", 3, str(tmp_path), max_plies=10, progress=False
    )
    assert set(results["agents"]) == {"random,seed=2#1", "random,seed=2#2"}
    assert results["terminations"] == {"ply_cap": 3}
    assert results["agents"]["random,seed=2#1"]["total"]["draws"] == 3
    assert len(read_games(os.path.join(tmp_path, "games.pgn"))) == 3


class IllegalAgent:
    name = "illegal"

    def select_move(self, board, limit=None, stop=None):
        return chess.Move.from_uci("a1a8")

    def new_game(self):
        pass

    def close(self):
        pass


def test_broken_agent_forfeits():
    from actors.agents.random_agent import RandomAgent

    rec = match.play_game(IllegalAgent(), RandomAgent(0))
    assert rec.outcome.result == "0-1"
    assert rec.pgn.headers["Termination"] == "forfeit"
    assert "illegal" in rec.pgn.headers["ForfeitReason"]


def test_bad_agent_spec_is_a_clear_error(tmp_path, capsys):
    assert match.main(["--white", "nosuch", "--black", "random", "--out", str(tmp_path)]) == 2
    assert "unknown agent 'nosuch'" in capsys.readouterr().err
    with pytest.raises(ValueError, match="--games"):
        match.run_match("random", "random", 0, str(tmp_path))
