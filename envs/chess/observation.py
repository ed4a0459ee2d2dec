"""Symbolic chess observation from the perspective of the player to move.

The observation is one fixed-size ``int32`` vector of length ``OBSERVATION_SIZE``
(72). Layout:

====== ===================================================================
index  meaning
====== ===================================================================
0..63  piece id per square, square = rank * 8 + file in the mover's frame
       (the board is mirrored vertically when Black is to move, so the
       mover's pieces always start on ranks 0-1). 0 empty, 1..6 own
       pawn, knight, bishop, rook, queen, king; 7..12 opponent pawn..king.
64     mover may castle king-side (0/1)
65     mover may castle queen-side (0/1)
66     opponent may castle king-side (0/1)
67     opponent may castle queen-side (0/1)
68     en-passant file: 0 none, 1..8 file a..h of a legal en-passant capture
69     halfmove clock (plies since the last capture or pawn move)
70     repetition count: prior occurrences of this position (0, 1 or 2+)
71     side to move: 0 White, 1 Black (needed only to decode back to a FEN)
====== ===================================================================

``decode_observation`` inverts ``encode_observation`` exactly, up to the
fullmove number (which the observation does not carry).
"""

from __future__ import annotations

import chess
import numpy as np

NUM_SQUARES = 64
NUM_PIECE_CLASSES = 13  # empty + 6 own + 6 opponent
OWN_KINGSIDE = 64
OWN_QUEENSIDE = 65
OPP_KINGSIDE = 66
OPP_QUEENSIDE = 67
EN_PASSANT_FILE = 68
HALFMOVE_CLOCK = 69
REPETITION = 70
SIDE_TO_MOVE = 71
OBSERVATION_SIZE = 72
MAX_REPETITION = 2

_FIELD_NAMES = (
    "own_kingside",
    "own_queenside",
    "opp_kingside",
    "opp_queenside",
    "en_passant_file",
    "halfmove_clock",
    "repetition",
    "side_to_move",
)


def field_names() -> tuple[str, ...]:
    """Names of the 8 non-square fields, in layout order (indices 64..71)."""
    return _FIELD_NAMES


def mirror_square(square: int) -> int:
    """Flips a square vertically (a1 <-> a8); the frame change for Black."""
    return square ^ 56


def relative_square(square: int, color: chess.Color) -> int:
    """Absolute square -> square in the frame of ``color``."""
    return square if color == chess.WHITE else square ^ 56


def repetition_count(board: chess.Board) -> int:
    """Prior occurrences of the current position (0, 1 or 2 meaning 2+).

    Only positions since the last irreversible move can repeat, so the walk back
    through the move stack is bounded by the halfmove clock.
    """
    if not board.move_stack:
        return 0
    key = board._transposition_key()
    probe = board.copy(stack=True)
    count = 0
    steps = min(len(probe.move_stack), board.halfmove_clock)
    for _ in range(steps):
        probe.pop()
        if probe._transposition_key() == key:
            count += 1
            if count >= MAX_REPETITION:
                break
    return count


_PIECE_ID_WEIGHTS = np.arange(1, 13, dtype=np.int32)[:, None]


def _piece_ids(board: chess.Board, us: chess.Color) -> np.ndarray:
    """int32 [64] piece ids in the frame of ``us``, from the 12 bitboards at once."""
    them = not us
    masks = [board.pieces_mask(pt, us) for pt in chess.PIECE_TYPES]
    masks += [board.pieces_mask(pt, them) for pt in chess.PIECE_TYPES]
    if us == chess.BLACK:  # mirror ranks: reversing the byte order of each bitboard
        masks = [chess.flip_vertical(m) for m in masks]
    bits = np.unpackbits(np.array(masks, dtype="<u8").view(np.uint8), bitorder="little")
    return (bits.reshape(12, 64).astype(np.int32) * _PIECE_ID_WEIGHTS).sum(axis=0)


def encode_observation(board: chess.Board, repetitions: int | None = None) -> np.ndarray:
    """Encodes ``board`` from the side to move.

    Args:
      board: any legal standard-chess position.
      repetitions: prior occurrences of the position if the caller tracks them
        (environments do, cheaply); computed from the move stack when None.

    Returns:
      int32 array of shape [72] laid out as in the module docstring.
    """
    us = board.turn
    them = not us
    obs = np.zeros(OBSERVATION_SIZE, dtype=np.int32)
    obs[:NUM_SQUARES] = _piece_ids(board, us)
    obs[OWN_KINGSIDE] = board.has_kingside_castling_rights(us)
    obs[OWN_QUEENSIDE] = board.has_queenside_castling_rights(us)
    obs[OPP_KINGSIDE] = board.has_kingside_castling_rights(them)
    obs[OPP_QUEENSIDE] = board.has_queenside_castling_rights(them)
    ep = board.ep_square if board.has_legal_en_passant() else None
    obs[EN_PASSANT_FILE] = 0 if ep is None else chess.square_file(ep) + 1
    obs[HALFMOVE_CLOCK] = board.halfmove_clock
    if repetitions is None:
        repetitions = repetition_count(board)
    obs[REPETITION] = min(int(repetitions), MAX_REPETITION)
    obs[SIDE_TO_MOVE] = 0 if us == chess.WHITE else 1
    return obs


def _check_observation(obs: np.ndarray) -> np.ndarray:
    arr = np.asarray(obs)
    if arr.shape != (OBSERVATION_SIZE,):
        raise ValueError(f"observation must have shape ({OBSERVATION_SIZE},), got {arr.shape}")
    squares = arr[:NUM_SQUARES]
    if squares.min() < 0 or squares.max() >= NUM_PIECE_CLASSES:
        raise ValueError(f"observation squares must hold piece ids 0..12, got {squares.tolist()}")
    if arr[SIDE_TO_MOVE] not in (0, 1):
        raise ValueError(f"observation side_to_move must be 0 or 1, got {arr[SIDE_TO_MOVE]}")
    if not 0 <= arr[EN_PASSANT_FILE] <= 8:
        raise ValueError(f"observation en_passant_file must be 0..8, got {arr[EN_PASSANT_FILE]}")
    return arr


def decode_board(obs: np.ndarray) -> chess.Board:
    """Rebuilds the ``chess.Board`` an observation describes (no move history).

    The halfmove clock is restored; the fullmove number is set to 1.
    Raises ValueError naming the offending field for malformed input.
    """
    arr = _check_observation(obs)
    us = chess.WHITE if arr[SIDE_TO_MOVE] == 0 else chess.BLACK
    board = chess.Board(None)
    board.turn = us
    for rel in range(NUM_SQUARES):
        pid = int(arr[rel])
        if pid == 0:
            continue
        square = rel if us == chess.WHITE else rel ^ 56
        color = us if pid <= 6 else not us
        board.set_piece_at(square, chess.Piece((pid - 1) % 6 + 1, color))
    rights = ""
    white_k, white_q, black_k, black_q = (
        (arr[OWN_KINGSIDE], arr[OWN_QUEENSIDE], arr[OPP_KINGSIDE], arr[OPP_QUEENSIDE])
        if us == chess.WHITE
        else (arr[OPP_KINGSIDE], arr[OPP_QUEENSIDE], arr[OWN_KINGSIDE], arr[OWN_QUEENSIDE])
    )
    rights += "K" if white_k else ""
    rights += "Q" if white_q else ""
    rights += "k" if black_k else ""
    rights += "q" if black_q else ""
    board.set_castling_fen(rights or "-")
    ep_file = int(arr[EN_PASSANT_FILE])
    if ep_file:
        rank = 5 if us == chess.WHITE else 2
        board.ep_square = chess.square(ep_file - 1, rank)
    board.halfmove_clock = int(arr[HALFMOVE_CLOCK])
    board.fullmove_number = 1
    return board


def decode_observation(obs: np.ndarray) -> str:
    """Observation -> FEN (fullmove number 1; en passant only when capturable)."""
    return decode_board(obs).fen(en_passant="legal")


def canonical_fen(board: chess.Board) -> str:
    """FEN of ``board`` normalised the way ``decode_observation`` writes it."""
    b = board.copy(stack=False)
    b.fullmove_number = 1
    return b.fen(en_passant="legal")
