"""Uniformly random legal moves."""

from __future__ import annotations

import random
import threading

import chess

from actors.agents.base import BaseAgent, SearchLimit


class RandomAgent(BaseAgent):
    """Picks uniformly among the legal moves (seeded)."""

    def __init__(self, seed: int | None = None, rng: random.Random | None = None):
        """``rng``: draw from this generator (shared with a caller) instead of a
        fresh one seeded with ``seed``."""
        self.name = "random"
        self._rng = rng if rng is not None else random.Random(seed)

    def select_move(
        self,
        board: chess.Board,
        limit: SearchLimit | None = None,
        stop: threading.Event | None = None,
    ) -> chess.Move:
        moves = list(board.legal_moves)
        if not moves:
            raise ValueError(f"no legal moves in {board.fen()}")
        return self._rng.choice(moves)
