"""Batched acting: one process plays many games at once.

``play_games`` advances G games in lock-step. At each round, all games where the
agent is to move are answered by ONE ``agent.select_moves(boards)`` call (one
network call / one batched search over those positions); the opponent's moves
are batched the same way when the opponent has ``select_moves``, else asked one
game at a time (e.g. Stockfish). Evaluators and rollout samplers use this.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import chess

from envs.chess.game import ChessGame, GameOutcome


@dataclasses.dataclass
class BatchedGame:
    """One game of a batch: its game state and the agent's colour."""

    game: ChessGame
    agent_color: chess.Color

    @property
    def outcome(self) -> GameOutcome | None:
        return self.game.outcome()


def _moves(player, boards: Sequence[chess.Board]) -> list[chess.Move]:
    if hasattr(player, "select_moves"):
        return player.select_moves([b.copy() for b in boards])
    return [player.select_move(b.copy()) for b in boards]


def play_games(
    agent,
    opponent,
    num_games: int,
    agent_colors: Sequence[bool] | None = None,
    max_plies: int | None = 512,
    fens: Sequence[str | None] | None = None,
) -> list[BatchedGame]:
    """Plays ``num_games`` games of ``agent`` against ``opponent`` in lock-step.

    ``agent_colors`` defaults to alternating White / Black; ``fens`` gives each
    game's start position (None: the standard start). A player that answers an
    illegal move forfeits that game.
    """
    if num_games < 1:
        raise ValueError(f"num_games must be >= 1, got {num_games}")
    colors = (
        list(agent_colors)
        if agent_colors is not None
        else [chess.WHITE if i % 2 == 0 else chess.BLACK for i in range(num_games)]
    )
    if len(colors) != num_games:
        raise ValueError(f"agent_colors has {len(colors)} entries for {num_games} games")
    starts = list(fens) if fens is not None else [None] * num_games
    if len(starts) != num_games:
        raise ValueError(f"fens has {len(starts)} entries for {num_games} games")
    games = [
        BatchedGame(ChessGame(fen=f, max_plies=max_plies), c)
        for c, f in zip(colors, starts, strict=True)
    ]
    for player in (agent, opponent):
        player.new_game()
    while True:
        active = [g for g in games if g.outcome is None]
        if not active:
            return games
        for player, is_agent in ((agent, True), (opponent, False)):
            to_move = [
                g
                for g in active
                if g.outcome is None and (g.game.board.turn == g.agent_color) == is_agent
            ]
            if not to_move:
                continue
            moves = _moves(player, [g.game.board for g in to_move])
            for g, move in zip(to_move, moves, strict=True):
                if not g.game.board.is_legal(move):
                    g.game.forfeit(g.game.board.turn)
                else:
                    g.game.push(move)
