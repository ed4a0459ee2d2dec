"""Table-driven, byte-level equivalents of ``envs.chess`` encoders for bulk replay.

The Beam job encodes tens of millions of positions, so it avoids numpy per
position: observations are built as ``bytes`` (uint8 [72]) straight from
python-chess bitboards, and move indices come from flat lookup lists derived
from ``envs.chess.actions.PLANE_OF``. Tests check these agree exactly with
``envs.chess.observation.encode_observation`` and ``envs.chess.actions``.

uint8 caveat: the halfmove clock (index 69) is clipped to 255.
"""

from __future__ import annotations

import chess
import numpy as np

from envs.chess import actions
from envs.chess.observation import MAX_REPETITION, OBSERVATION_SIZE

_NUM_PLANES = actions.NUM_PLANES
_PIECE_TYPES = (chess.PAWN, chess.KNIGHT, chess.BISHOP, chess.ROOK, chess.QUEEN, chess.KING)


def _build_index_lists() -> tuple[list[int], list[int]]:
    """Per colour: flat list ``[from_abs * 64 + to_abs] -> action index`` (-1: none)."""
    tables = []
    for flip in (56, 0):  # index by chess.Color: False (black) -> 56, True (white) -> 0
        table = [-1] * 4096
        for frm in range(64):
            for to in range(64):
                plane = int(actions.PLANE_OF[frm ^ flip, to ^ flip])
                if plane >= 0:
                    table[frm * 64 + to] = (frm ^ flip) * _NUM_PLANES + plane
        tables.append(table)
    return tables[0], tables[1]


_INDEX_BLACK, _INDEX_WHITE = _build_index_lists()
INDEX_BY_TURN = (_INDEX_BLACK, _INDEX_WHITE)


def move_index(board: chess.Board, move: chess.Move) -> int:
    """Same as ``actions.encode_move`` (fast path for non-under-promotions)."""
    if move.promotion is None or move.promotion == chess.QUEEN:
        index = INDEX_BY_TURN[board.turn][move.from_square * 64 + move.to_square]
        if index >= 0:
            return index
    return actions.encode_move(board, move)


def legal_indices(board: chess.Board, moves: list[chess.Move]) -> list[int]:
    """Sorted action indices of ``moves`` (the legal moves of ``board``)."""
    table = INDEX_BY_TURN[board.turn]
    out = []
    for m in moves:
        if m.promotion is None or m.promotion == chess.QUEEN:
            out.append(table[m.from_square * 64 + m.to_square])
        else:
            out.append(actions.encode_move(board, m))
    out.sort()
    return out


def observation_bytes(
    board: chess.Board, repetitions: int, perspective: chess.Color | None = None
) -> bytes:
    """uint8 [72] observation of ``board`` (layout of ``envs.chess.observation``).

    ``perspective`` defaults to the side to move. When it is the other colour
    (used for a player's terminal position after their own last move), the board
    is framed for ``perspective``, the en-passant file is 0 and index 71 holds
    ``perspective``; everything else is as for the side to move.
    """
    us = board.turn if perspective is None else perspective
    out = bytearray(OBSERVATION_SIZE)
    flip = 0 if us == chess.WHITE else 56
    occupied_us = board.occupied_co[us]
    for piece_type, bb in zip(
        _PIECE_TYPES,
        (board.pawns, board.knights, board.bishops, board.rooks, board.queens, board.kings),
        strict=True,
    ):
        own = bb & occupied_us
        opp = bb & ~occupied_us
        while own:
            sq = (own & -own).bit_length() - 1
            out[sq ^ flip] = piece_type
            own &= own - 1
        while opp:
            sq = (opp & -opp).bit_length() - 1
            out[sq ^ flip] = piece_type + 6
            opp &= opp - 1
    rights = board.clean_castling_rights()
    if us == chess.WHITE:
        out[64] = 1 if rights & chess.BB_H1 else 0
        out[65] = 1 if rights & chess.BB_A1 else 0
        out[66] = 1 if rights & chess.BB_H8 else 0
        out[67] = 1 if rights & chess.BB_A8 else 0
    else:
        out[64] = 1 if rights & chess.BB_H8 else 0
        out[65] = 1 if rights & chess.BB_A8 else 0
        out[66] = 1 if rights & chess.BB_H1 else 0
        out[67] = 1 if rights & chess.BB_A1 else 0
    if us == board.turn and board.ep_square is not None and board.has_legal_en_passant():
        out[68] = chess.square_file(board.ep_square) + 1
    out[69] = min(board.halfmove_clock, 255)
    out[70] = min(repetitions, MAX_REPETITION)
    out[71] = 0 if us == chess.WHITE else 1
    return bytes(out)


_SQUARES_LITTLE = "<u8"
_PIECE_IDS = np.arange(1, 13, dtype=np.uint8)[None, :, None]


def position_row(board: chess.Board, repetitions: int) -> tuple[int, ...]:
    """The 12 ints ``observations_from_rows`` needs for one position (cheap)."""
    ep = 0
    if board.ep_square is not None and board.has_legal_en_passant():
        ep = chess.square_file(board.ep_square) + 1
    return (
        board.pawns,
        board.knights,
        board.bishops,
        board.rooks,
        board.queens,
        board.kings,
        board.occupied_co[chess.WHITE],
        board.clean_castling_rights(),
        ep,
        min(board.halfmove_clock, 255),
        min(repetitions, MAX_REPETITION),
        int(board.turn),
    )


def observations_from_rows(rows: list[tuple[int, ...]]) -> np.ndarray:
    """uint8 [P, 72] observations (side to move) of P ``position_row`` tuples.

    Vectorised over a whole game: equal to stacking ``observation_bytes``.
    """
    raw = np.array(rows, dtype=np.uint64).reshape(-1, 12)
    num = raw.shape[0]
    white_to_move = raw[:, 11] == 1
    white = raw[:, 6]
    own_occ = np.where(white_to_move, white, ~white)
    pieces = raw[:, :6]
    boards = np.concatenate([pieces & own_occ[:, None], pieces & ~own_occ[:, None]], axis=1)
    bits = np.unpackbits(
        boards.astype(_SQUARES_LITTLE).view(np.uint8).reshape(num, 12, 8),
        axis=-1,
        bitorder="little",
    )
    squares = (bits * _PIECE_IDS).sum(axis=1, dtype=np.uint8).reshape(num, 8, 8)
    squares = np.where(white_to_move[:, None, None], squares, squares[:, ::-1, :])
    out = np.empty((num, OBSERVATION_SIZE), np.uint8)
    out[:, :64] = squares.reshape(num, 64)
    rights = raw[:, 7]
    wk, wq = (rights >> 7) & 1, rights & 1
    bk, bq = (rights >> 63) & 1, (rights >> 56) & 1
    out[:, 64] = np.where(white_to_move, wk, bk)
    out[:, 65] = np.where(white_to_move, wq, bq)
    out[:, 66] = np.where(white_to_move, bk, wk)
    out[:, 67] = np.where(white_to_move, bq, wq)
    out[:, 68] = raw[:, 8]
    out[:, 69] = raw[:, 9]
    out[:, 70] = raw[:, 10]
    out[:, 71] = np.where(white_to_move, 0, 1)
    return out
