"""Opponents that live inside ``SinglePlayerChess`` and move during ``step``.

An opponent is anything with ``select_move(board) -> chess.Move | None`` (None
ends the game, e.g. a replayed record that ran out of moves) and optionally
``new_game()``, ``close()`` and ``game_over(board) -> bool`` (the opponent ends
the game, with its ``result`` attribute, even when the agent is to move).
"""

from __future__ import annotations

import random
from collections.abc import Callable
from typing import Protocol

import chess
import chess.pgn
import numpy as np

from envs.chess import actions, observation
from envs.chess.stockfish import StockfishConfig, StockfishEngine


class Opponent(Protocol):
    def select_move(self, board: chess.Board) -> chess.Move | None: ...


class RandomOpponent:
    """Uniform over legal moves, seeded."""

    def __init__(self, seed: int | None = None):
        self._rng = random.Random(seed)

    def select_move(self, board: chess.Board) -> chess.Move:
        return self._rng.choice(list(board.legal_moves))


class PolicyOpponent:
    """Wraps a policy callable.

    The callable gets ``(observation int32[72], legal_mask bool[4672])`` and
    returns an action index, or gets a ``chess.Board`` and returns a move when
    ``takes_board=True``.
    """

    def __init__(self, policy: Callable, takes_board: bool = False):
        self._policy = policy
        self._takes_board = takes_board

    def select_move(self, board: chess.Board) -> chess.Move:
        if self._takes_board:
            move = self._policy(board)
            if not board.is_legal(move):
                raise ValueError(f"policy opponent chose illegal move {move} in {board.fen()}")
            return move
        action = self._policy(observation.encode_observation(board), actions.legal_mask(board))
        return actions.decode_move(board, int(np.asarray(action)))


class StockfishOpponent:
    """Stockfish at a given skill level and limit (restarts itself on failure)."""

    def __init__(self, config: StockfishConfig | None = None):
        self.engine = StockfishEngine(config or StockfishConfig(skill_level=0))

    def select_move(self, board: chess.Board) -> chess.Move:
        return self.engine.play(board)

    def close(self) -> None:
        self.engine.close()


class ReplayDivergedError(RuntimeError):
    """The game being replayed no longer matches the position on the board."""


class PgnReplayOpponent:
    """Plays the opponent's moves of a recorded game (for data checks).

    The agent is expected to play the recorded moves too; if the board leaves
    the recorded line, ``select_move`` raises ReplayDivergedError. When the record
    runs out of moves it returns None and the environment ends the game with the
    recorded result.
    """

    def __init__(self, game: chess.pgn.Game):
        self.game = game
        self.moves = list(game.mainline_moves())
        self.result = game.headers.get("Result", "*")

    def select_move(self, board: chess.Board) -> chess.Move | None:
        ply = len(board.move_stack)
        if [m for m in board.move_stack] != self.moves[:ply]:
            raise ReplayDivergedError(f"board left the recorded game at ply {ply}: {board.fen()}")
        if ply >= len(self.moves):
            return None
        return self.moves[ply]

    def game_over(self, board: chess.Board) -> bool:
        """True once every recorded move has been played."""
        return len(board.move_stack) >= len(self.moves)

    def recorded_move(self, ply: int) -> chess.Move | None:
        return self.moves[ply] if ply < len(self.moves) else None
