"""The agent interface every chess player of this project implements.

An agent picks a move for a ``chess.Board`` (whose move stack carries the game
history) under an optional ``SearchLimit``; it may keep per-game state, reset by
``new_game``. The UCI front end, the match runner and the evaluators only use
this interface.
"""

from __future__ import annotations

import dataclasses
import threading
from typing import Protocol, runtime_checkable

import chess


@dataclasses.dataclass(frozen=True)
class SearchLimit:
    """Limits a GUI or match runner may put on one move (UCI ``go`` arguments).

    Times are in seconds; None means unset.
    """

    movetime: float | None = None
    nodes: int | None = None
    depth: int | None = None
    white_clock: float | None = None
    black_clock: float | None = None
    white_inc: float | None = None
    black_inc: float | None = None
    moves_to_go: int | None = None
    infinite: bool = False

    def time_budget(self, color: chess.Color) -> float | None:
        """Seconds to spend on this move: movetime, else a share of the clock."""
        if self.movetime is not None:
            return self.movetime
        clock = self.white_clock if color == chess.WHITE else self.black_clock
        if clock is None:
            return None
        inc = (self.white_inc if color == chess.WHITE else self.black_inc) or 0.0
        moves = self.moves_to_go or 30
        return max(0.01, min(clock * 0.5, clock / moves + 0.75 * inc))


@runtime_checkable
class Agent(Protocol):
    """A chess player."""

    name: str

    def select_move(
        self,
        board: chess.Board,
        limit: SearchLimit | None = None,
        stop: threading.Event | None = None,
    ) -> chess.Move:
        """A legal move for ``board``; should return soon after ``stop`` is set."""
        ...

    def new_game(self) -> None: ...

    def close(self) -> None: ...


class BaseAgent:
    """No-op ``new_game`` / ``close`` for agents that keep no per-game state."""

    name: str = "agent"

    def new_game(self) -> None:
        pass

    def close(self) -> None:
        pass
