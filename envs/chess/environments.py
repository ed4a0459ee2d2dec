"""``dm_env`` chess environments: two-player (every ply) and single-player.

Observations are dicts:
  observation: int32 [72], the board from the side to move (``observation.py``).
  legal_actions: bool [4672], legal AlphaZero actions (all False at the end).
  to_play: int32 scalar, 0 White / 1 Black to move.

Actions are AlphaZero indices (``actions.py``). An illegal action raises
``IllegalActionError`` naming the move and the position, and the environment is
left exactly as it was.

Reward conventions
  TwoPlayerChess: the reward of a step is for the side that just moved: +1 if its
  move won (checkmate), 0 otherwise (draws and non-terminal plies). The value
  of an observation, from the side to move, therefore obeys the negamax
  recursion ``v(s_t) = r_{t+1} - v(s_{t+1})`` with ``v(terminal) = 0``: this is
  the MuZero two-player target with alternating signs.
  SinglePlayerChess: the reward is the final result from the agent's
  perspective (+1/0/-1) at the last step and 0 before it.

``environment.outcome`` tells how a finished game ended; a ply-cap
adjudication is a draw with ``Termination.PLY_CAP``.
"""

from __future__ import annotations

import chess
import dm_env
import numpy as np
from dm_env import specs

from envs.chess import actions, observation
from envs.chess.game import ChessGame, GameOutcome, IllegalActionError, Termination

__all__ = ["IllegalActionError", "SinglePlayerChess", "Termination", "TwoPlayerChess"]


def _observation_spec() -> dict:
    return {
        "observation": specs.BoundedArray(
            (observation.OBSERVATION_SIZE,), np.int32, 0, np.iinfo(np.int32).max, "observation"
        ),
        "legal_actions": specs.Array((actions.NUM_ACTIONS,), bool, "legal_actions"),
        "to_play": specs.BoundedArray((), np.int32, 0, 1, "to_play"),
    }


def _action_spec() -> specs.DiscreteArray:
    return specs.DiscreteArray(actions.NUM_ACTIONS, dtype=np.int32, name="action")


class _ChessEnvironment(dm_env.Environment):
    """Shared game bookkeeping."""

    def __init__(self, fen: str | None, max_plies: int | None):
        self._fen = fen
        self._max_plies = max_plies
        self._game: ChessGame | None = None

    @property
    def board(self) -> chess.Board:
        """The current board (a live object; do not mutate it)."""
        self._require_game()
        return self._game.board

    @property
    def game(self) -> ChessGame:
        self._require_game()
        return self._game

    @property
    def outcome(self) -> GameOutcome | None:
        return None if self._game is None else self._game.outcome()

    def _require_game(self):
        if self._game is None:
            raise RuntimeError("call reset() before using the environment")

    def _new_game(self) -> ChessGame:
        self._game = ChessGame(self._fen, self._max_plies)
        return self._game

    def _observe(self) -> dict:
        game = self._game
        return {
            "observation": game.observation(),
            "legal_actions": game.legal_mask(),
            "to_play": np.int32(0 if game.board.turn == chess.WHITE else 1),
        }

    def observation_spec(self):
        return _observation_spec()

    def action_spec(self):
        return _action_spec()

    def reward_spec(self):
        return specs.Array((), np.float32, "reward")


class TwoPlayerChess(_ChessEnvironment):
    """Every ply is a step; the observation is always from the side to move.

    Args:
      fen: start position (standard start when None).
      max_plies: ply cap adjudicated as a draw (None: no cap).
    """

    def __init__(self, fen: str | None = None, max_plies: int | None = 512):
        super().__init__(fen, max_plies)

    def reset(self) -> dm_env.TimeStep:
        game = self._new_game()
        if game.outcome() is not None:
            raise ValueError(f"start position {self._fen!r} is already terminal")
        return dm_env.restart(self._observe())

    def step(self, action) -> dm_env.TimeStep:
        self._require_game()
        if self._game.outcome() is not None:
            return self.reset()
        mover = self._game.board.turn
        self._game.push_action(int(np.asarray(action)))
        outcome = self._game.outcome()
        if outcome is None:
            return dm_env.transition(np.float32(0.0), self._observe())
        return dm_env.termination(np.float32(outcome.score_for(mover)), self._observe())


class SinglePlayerChess(_ChessEnvironment):
    """The agent plays one colour; the opponent moves inside ``step``/``reset``.

    Args:
      opponent: an ``envs.chess.opponents`` opponent (Stockfish, policy, random,
        PGN replay), anything with ``select_move(board)``.
      agent_color: chess.WHITE / chess.BLACK (or "white" / "black").
      fen, max_plies: as for TwoPlayerChess.
    """

    def __init__(
        self, opponent, agent_color=chess.WHITE, fen: str | None = None, max_plies: int | None = 512
    ):
        super().__init__(fen, max_plies)
        if isinstance(agent_color, str):
            if agent_color.lower() not in ("white", "black"):
                raise ValueError(f"agent_color must be 'white' or 'black', got {agent_color!r}")
            agent_color = agent_color.lower() == "white"
        self.opponent = opponent
        self.agent_color = bool(agent_color)

    def _end_by_record(self) -> None:
        result = getattr(self.opponent, "result", "*")
        winner = {"1-0": chess.WHITE, "0-1": chess.BLACK}.get(result)
        self._game.end(GameOutcome(Termination.GAME_RECORD_END, winner))

    def _opponent_moves(self) -> None:
        game = self._game
        while game.outcome() is None and game.board.turn != self.agent_color:
            move = self.opponent.select_move(game.board)
            if move is None:  # the opponent ends the game (e.g. a record ran out)
                self._end_by_record()
                return
            game.push(move)
        game_over = getattr(self.opponent, "game_over", None)
        if game.outcome() is None and game_over is not None and game_over(game.board):
            self._end_by_record()

    def _final(self) -> dm_env.TimeStep:
        reward = np.float32(self._game.outcome().score_for(self.agent_color))
        return dm_env.termination(reward, self._observe())

    def reset(self) -> dm_env.TimeStep:
        if hasattr(self.opponent, "new_game"):
            self.opponent.new_game()
        game = self._new_game()
        self._opponent_moves()
        if game.outcome() is not None:
            raise ValueError("the game ended before the agent's first move")
        return dm_env.restart(self._observe())

    def step(self, action) -> dm_env.TimeStep:
        self._require_game()
        if self._game.outcome() is not None:
            return self.reset()
        self._game.push_action(int(np.asarray(action)))
        self._opponent_moves()
        if self._game.outcome() is not None:
            return self._final()
        return dm_env.transition(np.float32(0.0), self._observe())

    def close(self) -> None:
        if hasattr(self.opponent, "close"):
            self.opponent.close()
