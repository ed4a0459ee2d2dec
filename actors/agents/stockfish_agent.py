"""Stockfish as an agent: a pass-through to the supervised engine process."""

from __future__ import annotations

import threading

import chess
import chess.engine

from actors.agents.base import BaseAgent, SearchLimit
from envs.chess.stockfish import StockfishConfig, StockfishEngine


class StockfishAgent(BaseAgent):
    """Stockfish at a skill level; a ``SearchLimit`` overrides the config's limit."""

    def __init__(self, config: StockfishConfig | None = None):
        self.config = config = config or StockfishConfig()
        self.name = f"stockfish:{config.skill_level}"
        self.engine = StockfishEngine(config)

    @property
    def incidents(self) -> int:
        return self.engine.incidents

    def _engine_limit(self, limit: SearchLimit | None) -> chess.engine.Limit | None:
        if limit is None:
            return None
        if not any(
            (limit.movetime, limit.nodes, limit.depth, limit.white_clock, limit.black_clock)
        ):
            return None
        return chess.engine.Limit(
            time=limit.movetime,
            nodes=limit.nodes,
            depth=limit.depth,
            white_clock=limit.white_clock,
            black_clock=limit.black_clock,
            white_inc=limit.white_inc,
            black_inc=limit.black_inc,
            remaining_moves=limit.moves_to_go,
        )

    def select_move(
        self,
        board: chess.Board,
        limit: SearchLimit | None = None,
        stop: threading.Event | None = None,
    ) -> chess.Move:
        if limit is not None and limit.infinite and stop is not None:
            return self._search_until_stopped(board, stop)
        return self.engine.play(board, self._engine_limit(limit))

    def _search_until_stopped(self, board: chess.Board, stop: threading.Event) -> chess.Move:
        with self.engine.analysis(board) as analysis:
            stop.wait()
            analysis.stop()
            best = analysis.wait()
        if best.move is None or not board.is_legal(best.move):
            return self.engine.play(board)
        return best.move

    def close(self) -> None:
        self.engine.close()
