"""An agent that plays a uniformly random legal move with probability p, else its
inner agent's move: the weak rungs between the random mover and Stockfish Skill 0
(``stockfish:0,nodes=256,random=0.5``)."""

from __future__ import annotations

import random
import threading

import chess

from actors.agents.base import Agent, SearchLimit
from actors.agents.random_agent import RandomAgent


class NoisyAgent:
    """``inner``'s move, replaced by a uniform legal one with probability ``p``
    (seeded; the inner agent is not asked on those moves)."""

    def __init__(self, inner: Agent, p: float, seed: int | None = None):
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"random move probability must be in [0, 1], got {p}")
        self.inner = inner
        self.p = p
        self.name = f"{inner.name},random={p}"
        self._rng = random.Random(seed)
        self._random = RandomAgent(rng=self._rng)  # one stream: the coin, then the move

    def select_move(
        self,
        board: chess.Board,
        limit: SearchLimit | None = None,
        stop: threading.Event | None = None,
    ) -> chess.Move:
        if self._rng.random() < self.p:
            return self._random.select_move(board, limit, stop)
        return self.inner.select_move(board, limit, stop)

    def new_game(self) -> None:
        self.inner.new_game()

    def close(self) -> None:
        self.inner.close()
