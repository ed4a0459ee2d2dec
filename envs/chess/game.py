"""Chess game state with the rules that end a game, shared by every environment.

``ChessGame`` wraps a ``chess.Board`` and tracks repetition counts incrementally
(so observations are cheap), detects every terminal condition the project uses
and applies actions given as AlphaZero indices or as moves. Illegal actions raise
``IllegalActionError`` and leave the game untouched.
"""

from __future__ import annotations

import dataclasses
import enum
from collections import Counter

import chess
import numpy as np

from envs.chess import actions, observation


class Termination(enum.StrEnum):
    """Why a game ended."""

    CHECKMATE = "checkmate"
    STALEMATE = "stalemate"
    INSUFFICIENT_MATERIAL = "insufficient_material"
    FIFTY_MOVES = "fifty_moves"
    THREEFOLD_REPETITION = "threefold_repetition"
    PLY_CAP = "ply_cap"  # adjudicated as a draw
    GAME_RECORD_END = "game_record_end"  # a replayed PGN game ran out of moves
    RESIGNATION = "resignation"  # a player (agent or opponent) gave up
    FORFEIT = "forfeit"  # a player failed to produce a legal move


class IllegalActionError(ValueError):
    """An action that is not a legal move of the current position."""


@dataclasses.dataclass(frozen=True)
class GameOutcome:
    """How a finished game ended.

    Attributes:
      termination: the rule that ended it.
      winner: chess.WHITE, chess.BLACK or None for a draw.
    """

    termination: Termination
    winner: chess.Color | None

    @property
    def result(self) -> str:
        """PGN result string: '1-0', '0-1' or '1/2-1/2'."""
        if self.winner is None:
            return "1/2-1/2"
        return "1-0" if self.winner == chess.WHITE else "0-1"

    def score_for(self, color: chess.Color) -> float:
        """+1 win, 0 draw, -1 loss from the point of view of ``color``."""
        if self.winner is None:
            return 0.0
        return 1.0 if self.winner == color else -1.0


class ChessGame:
    """A game of standard chess with incremental repetition tracking.

    Args:
      fen: starting position (standard start when None).
      max_plies: plies after which the game is adjudicated a draw (None: no cap).
    """

    def __init__(self, fen: str | None = None, max_plies: int | None = 512):
        if max_plies is not None and max_plies < 1:
            raise ValueError(f"max_plies must be >= 1 or None, got {max_plies}")
        try:
            self.board = chess.Board(fen) if fen else chess.Board()
        except ValueError as e:
            raise ValueError(f"invalid FEN {fen!r}: {e}") from e
        status = self.board.status()
        if status != chess.STATUS_VALID:
            raise ValueError(f"FEN {fen!r} is not a legal position (status {status!r})")
        self.max_plies = max_plies
        self._start_ply = 0
        self._counts: Counter = Counter({self.board._transposition_key(): 1})
        self._forced_outcome: GameOutcome | None = None

    @property
    def plies(self) -> int:
        """Plies played since this game object started."""
        return len(self.board.move_stack)

    def repetitions(self) -> int:
        """Prior occurrences of the current position (capped at 2)."""
        return min(self._counts[self.board._transposition_key()] - 1, observation.MAX_REPETITION)

    def observation(self) -> np.ndarray:
        """int32 [72] observation from the side to move."""
        return observation.encode_observation(self.board, self.repetitions())

    def legal_mask(self) -> np.ndarray:
        """bool [4672] mask of legal actions (all False once the game is over)."""
        if self.outcome() is not None:
            return np.zeros(actions.NUM_ACTIONS, dtype=bool)
        return actions.legal_mask(self.board)

    def move_for_action(self, action: int) -> chess.Move:
        """Decodes an action index, raising IllegalActionError when it is illegal."""
        try:
            return actions.decode_move(self.board, action)
        except ValueError as e:
            raise IllegalActionError(str(e)) from None

    def push(self, move: chess.Move) -> None:
        """Plays ``move``; raises IllegalActionError (game unchanged) if illegal."""
        if self.outcome() is not None:
            raise IllegalActionError(
                f"move {move.uci()} played after the game ended ({self.outcome().termination.value})"
                f" in {self.board.fen()}"
            )
        if not self.board.is_legal(move):
            raise IllegalActionError(f"illegal move {move.uci()} in position {self.board.fen()}")
        self.board.push(move)
        self._counts[self.board._transposition_key()] += 1

    def push_action(self, action: int) -> chess.Move:
        """Plays the move an action index encodes and returns it."""
        if self.outcome() is not None:
            raise IllegalActionError(
                f"action {action} played after the game ended in {self.board.fen()}"
            )
        move = self.move_for_action(action)
        self.push(move)
        return move

    def resign(self, color: chess.Color) -> None:
        """Ends the game as a loss for ``color``."""
        self._forced_outcome = GameOutcome(Termination.RESIGNATION, not color)

    def forfeit(self, color: chess.Color) -> None:
        """Ends the game as a loss for ``color``, which failed to give a legal move."""
        self._forced_outcome = GameOutcome(Termination.FORFEIT, not color)

    def end(self, outcome: GameOutcome) -> None:
        """Ends the game with an externally decided outcome (e.g. a PGN record)."""
        self._forced_outcome = outcome

    def outcome(self) -> GameOutcome | None:
        """The outcome if the game is over, else None. Checkmate beats draw rules."""
        if self._forced_outcome is not None:
            return self._forced_outcome
        board = self.board
        if not any(board.generate_legal_moves()):
            if board.is_check():
                return GameOutcome(Termination.CHECKMATE, not board.turn)
            return GameOutcome(Termination.STALEMATE, None)
        if board.is_insufficient_material():
            return GameOutcome(Termination.INSUFFICIENT_MATERIAL, None)
        if board.halfmove_clock >= 100:
            return GameOutcome(Termination.FIFTY_MOVES, None)
        if self._counts[board._transposition_key()] >= 3:
            return GameOutcome(Termination.THREEFOLD_REPETITION, None)
        if self.max_plies is not None and self.plies >= self.max_plies:
            return GameOutcome(Termination.PLY_CAP, None)
        return None
