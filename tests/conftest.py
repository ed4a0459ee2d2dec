"""Shared test fixtures: paths, seeded random games, Stockfish availability."""

from __future__ import annotations

import os
import random

import chess
import pytest

from configs.paths import ENV_VAR, chess_corpus

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED_CHESS = chess_corpus()  # the PGN corpus under the data root (configs/paths.py)


def shared_chess_file(name: str) -> str:
    """Path of a file of the corpus under the data root; skips the test when it is absent."""
    path = os.path.join(SHARED_CHESS, name)
    if not os.path.exists(path):
        pytest.skip(f"corpus file {path} not present (set {ENV_VAR}, see README)")
    return path


def random_game_boards(num_games: int, seed: int, max_plies: int = 300):
    """Yields boards (with move stacks) of seeded random games, every ply."""
    rng = random.Random(seed)
    for _ in range(num_games):
        board = chess.Board()
        while not board.is_game_over(claim_draw=False) and board.ply() < max_plies:
            yield board
            board.push(rng.choice(list(board.legal_moves)))


@pytest.fixture(scope="session")
def stockfish_path():
    from envs.chess.stockfish import StockfishNotFoundError, find_stockfish

    try:
        return find_stockfish()
    except StockfishNotFoundError as e:
        if os.environ.get("CI"):
            raise
        pytest.skip(str(e))


@pytest.fixture(scope="module")
def hybrid_ckpt(tmp_path_factory):
    """A tiny trained VQHybrid transition-model run (workdir), one per test module."""
    from tests.actors.test_learned_agents import tiny_checkpoint

    return tiny_checkpoint(tmp_path_factory, "vq_hybrid")


@pytest.fixture(scope="module")
def muzero_ckpt(tmp_path_factory):
    """A tiny trained MuZeroChess two-player run (workdir), one per test module."""
    from tests.actors.test_learned_agents import tiny_checkpoint

    return tiny_checkpoint(tmp_path_factory, "muzero_two_player")
