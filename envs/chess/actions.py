"""AlphaZero's 8x8x73 chess action encoding, in the frame of the player to move.

An action index is ``from_square * 73 + plane`` where ``from_square`` is
``rank * 8 + file`` in the mover's frame (ranks mirrored when Black moves), i.e.
the row-major flattening of an [8, 8, 73] policy plane. Planes:

* 0..55  queen-type moves: ``direction * 7 + (distance - 1)``, directions
  N, NE, E, SE, S, SW, W, NW (in the mover's frame), distance 1..7. Queen
  promotions and castling (king two squares) are queen-type moves.
* 56..63 knight moves, offsets (file, rank): (+1,+2) (+2,+1) (+2,-1) (+1,-2)
  (-1,-2) (-2,-1) (-2,+1) (-1,+2).
* 64..72 under-promotions: ``64 + 3 * piece + direction`` with piece knight,
  bishop, rook (0..2) and direction capture-left, straight, capture-right
  (file delta -1, 0, +1).

Every legal move has exactly one index and ``decode_move`` inverts
``encode_move`` on legal moves (tested on perft trees and real games).
"""

from __future__ import annotations

import chess
import numpy as np

NUM_SQUARES = 64
NUM_PLANES = 73
NUM_ACTIONS = NUM_SQUARES * NUM_PLANES  # 4672

QUEEN_DIRECTIONS = ((0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (-1, 1))
KNIGHT_OFFSETS = ((1, 2), (2, 1), (2, -1), (1, -2), (-1, -2), (-2, -1), (-2, 1), (-1, 2))
UNDERPROMOTION_PIECES = (chess.KNIGHT, chess.BISHOP, chess.ROOK)
_UNDERPROMOTION_BASE = 56 + 8


def _build_tables() -> tuple[np.ndarray, np.ndarray]:
    """Tables between (from, to) relative squares and planes.

    Returns:
      plane_of: int16 [64, 64], plane of the non-under-promotion move from -> to
        (-1 where no queen or knight move connects them).
      target_of: int16 [64, 73], relative to-square of (from, plane), -1 off-board.
    """
    plane_of = np.full((NUM_SQUARES, NUM_SQUARES), -1, dtype=np.int16)
    target_of = np.full((NUM_SQUARES, NUM_PLANES), -1, dtype=np.int16)
    for frm in range(NUM_SQUARES):
        f, r = frm % 8, frm // 8
        for d, (df, dr) in enumerate(QUEEN_DIRECTIONS):
            for dist in range(1, 8):
                tf, tr = f + df * dist, r + dr * dist
                if 0 <= tf < 8 and 0 <= tr < 8:
                    plane = d * 7 + dist - 1
                    plane_of[frm, tr * 8 + tf] = plane
                    target_of[frm, plane] = tr * 8 + tf
        for k, (df, dr) in enumerate(KNIGHT_OFFSETS):
            tf, tr = f + df, r + dr
            if 0 <= tf < 8 and 0 <= tr < 8:
                plane_of[frm, tr * 8 + tf] = 56 + k
                target_of[frm, 56 + k] = tr * 8 + tf
        for p in range(3):
            for d, df in enumerate((-1, 0, 1)):
                tf, tr = f + df, r + 1
                if 0 <= tf < 8 and tr < 8:
                    target_of[frm, _UNDERPROMOTION_BASE + 3 * p + d] = tr * 8 + tf
    return plane_of, target_of


PLANE_OF, TARGET_OF = _build_tables()


def _build_flat_index() -> tuple[list[int], list[int]]:
    """Per colour, a flat list ``from_sq * 64 + to_sq -> action index`` (absolute squares).

    Covers every queen-type and knight move (queen promotions included); -1 elsewhere.
    A plain Python list makes the per-move lookup in ``legal_action_indices`` cheap.
    """
    tables = []
    for flip in (0, 56):  # White, Black
        flat = [-1] * (NUM_SQUARES * NUM_SQUARES)
        for frm in range(NUM_SQUARES):
            for to in range(NUM_SQUARES):
                plane = int(PLANE_OF[frm ^ flip, to ^ flip])
                if plane >= 0:
                    flat[frm * 64 + to] = (frm ^ flip) * NUM_PLANES + plane
        tables.append(flat)
    return tables[0], tables[1]


_FLAT_WHITE, _FLAT_BLACK = _build_flat_index()


def _encode_relative(from_rel: int, to_rel: int, promotion: int | None) -> int:
    if promotion is not None and promotion != chess.QUEEN:
        piece = UNDERPROMOTION_PIECES.index(promotion)
        direction = (to_rel % 8) - (from_rel % 8) + 1
        return from_rel * NUM_PLANES + _UNDERPROMOTION_BASE + 3 * piece + direction
    return from_rel * NUM_PLANES + int(PLANE_OF[from_rel, to_rel])


def encode_move(board: chess.Board, move: chess.Move) -> int:
    """Index in [0, 4672) of ``move`` in the frame of ``board.turn``.

    The move is not checked for legality here (see ``encode_legal_move``); a
    move no plane can express (e.g. a null move) raises ValueError.
    """
    flip = 0 if board.turn == chess.WHITE else 56
    from_rel, to_rel = move.from_square ^ flip, move.to_square ^ flip
    if move.promotion is None or move.promotion == chess.QUEEN:
        if PLANE_OF[from_rel, to_rel] < 0:
            raise ValueError(f"move {move.uci()} has no AlphaZero encoding in {board.fen()}")
    elif abs((to_rel % 8) - (from_rel % 8)) > 1 or to_rel // 8 != 7:
        raise ValueError(f"move {move.uci()} is not a valid promotion in {board.fen()}")
    return _encode_relative(from_rel, to_rel, move.promotion)


def encode_legal_move(board: chess.Board, move: chess.Move) -> int:
    """Like ``encode_move`` but raises ValueError when ``move`` is illegal."""
    if not board.is_legal(move):
        raise ValueError(f"illegal move {move.uci()} in position {board.fen()}")
    return encode_move(board, move)


def decode_move(board: chess.Board, index: int) -> chess.Move:
    """The legal move of ``board`` that ``index`` encodes.

    Raises ValueError naming the index and the FEN if the index is out of range
    or does not encode a legal move of this position.
    """
    index = int(index)
    if not 0 <= index < NUM_ACTIONS:
        raise ValueError(f"action index {index} outside [0, {NUM_ACTIONS}) in {board.fen()}")
    from_rel, plane = divmod(index, NUM_PLANES)
    to_rel = int(TARGET_OF[from_rel, plane])
    if to_rel < 0:
        raise ValueError(f"action index {index} points off the board in {board.fen()}")
    flip = 0 if board.turn == chess.WHITE else 56
    from_sq, to_sq = from_rel ^ flip, to_rel ^ flip
    promotion = None
    if plane >= _UNDERPROMOTION_BASE:
        promotion = UNDERPROMOTION_PIECES[(plane - _UNDERPROMOTION_BASE) // 3]
    elif to_rel // 8 == 7 and board.piece_type_at(from_sq) == chess.PAWN and plane < 56:
        promotion = chess.QUEEN
    move = chess.Move(from_sq, to_sq, promotion)
    if not board.is_legal(move):
        raise ValueError(
            f"action index {index} ({move.uci()}) is not a legal move in {board.fen()}"
        )
    return move


def legal_action_indices(board: chess.Board) -> np.ndarray:
    """Sorted int32 [num_legal] action indices of the legal moves of ``board``."""
    white = board.turn == chess.WHITE
    flat = _FLAT_WHITE if white else _FLAT_BLACK
    flip = 0 if white else 56
    out = [
        flat[m.from_square * 64 + m.to_square]
        if m.promotion is None or m.promotion == chess.QUEEN
        else _encode_relative(m.from_square ^ flip, m.to_square ^ flip, m.promotion)
        for m in board.generate_legal_moves()
    ]
    out.sort()
    return np.asarray(out, dtype=np.int32)


def legal_mask(board: chess.Board) -> np.ndarray:
    """bool [4672], True exactly at the indices of the legal moves of ``board``."""
    mask = np.zeros(NUM_ACTIONS, dtype=bool)
    mask[legal_action_indices(board)] = True
    return mask


def legal_moves_by_index(board: chess.Board) -> dict[int, chess.Move]:
    """Map from action index to legal move (one python-chess move generation)."""
    flip = 0 if board.turn == chess.WHITE else 56
    return {
        _encode_relative(m.from_square ^ flip, m.to_square ^ flip, m.promotion): m
        for m in board.legal_moves
    }
