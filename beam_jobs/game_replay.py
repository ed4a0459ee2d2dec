"""Replays one PGN game with python-chess and builds its trajectories.

``replay_game`` resolves each SAN token against the legal-move list it needs
for the legal mask anyway (one move generation per ply, no ``parse_san``), and
records per ply: the uint8 observation, the action index and the sorted legal
indices. ``build_trajectories`` turns that into the single- or two-player view
(``beam_jobs.schema`` documents both).
"""

from __future__ import annotations

import dataclasses
import hashlib
import re
from array import array

import chess
import numpy as np

from beam_jobs import fast_encoding, schema

_SAN_RE = re.compile(r"^([NBKRQ])?([a-h])?([1-8])?[\-x:]?([a-h][1-8])(=?[nbrqNBRQ])?[+#]*$")
_PIECE_OF = {
    "N": chess.KNIGHT,
    "B": chess.BISHOP,
    "R": chess.ROOK,
    "Q": chess.QUEEN,
    "K": chess.KING,
}
_CASTLES = {
    "O-O": "K",
    "0-0": "K",
    "O-O-O": "Q",
    "0-0-0": "Q",
}
RESULT_VALUE = {"1-0": 1.0, "0-1": -1.0, "1/2-1/2": 0.0}


class IllegalMoveError(ValueError):
    """A SAN token that is not a (unique) legal move; ``ply`` is 0-based."""

    def __init__(self, reason: str, ply: int, san: str, fen: str):
        super().__init__(f"{reason} at ply {ply}: {san!r} in {fen}")
        self.reason = reason


@dataclasses.dataclass(frozen=True, eq=False)
class ReplayedGame:
    """Per-ply encodings of a whole game (P plies).

    observations: uint8 [P, 72] (side to move); actions: P ints;
    legal: P int16 byte strings (sorted legal indices); legal_counts: P ints;
    final_board: board after the last move; repetitions_final: prior occurrences
    of the final position; uci: P UCI strings; white_first: White made the
    first move (False for a game from a FEN with Black to move).
    """

    observations: np.ndarray
    actions: list[int]
    legal: list[bytes]
    legal_counts: list[int]
    uci: list[str]
    final_board: chess.Board
    repetitions_final: int
    white_first: bool = True


def _resolve(board: chess.Board, san: str, moves: list[chess.Move], ply: int) -> chess.Move:
    """The unique legal move among ``moves`` that ``san`` denotes."""
    token = san.rstrip("+#")
    side = _CASTLES.get(token)
    if side is not None:
        king = board.king(board.turn)
        target = (chess.G1 if side == "K" else chess.C1) ^ (0 if board.turn else 56)
        for m in moves:
            if m.from_square == king and m.to_square == target:
                return m
        raise IllegalMoveError("illegal_move", ply, san, board.fen())
    match = _SAN_RE.match(san)
    if not match:
        raise IllegalMoveError("parse_error", ply, san, board.fen())
    piece_letter, file_hint, rank_hint, to_name, promo = match.groups()
    to_square = chess.parse_square(to_name)
    piece_type = _PIECE_OF[piece_letter] if piece_letter else chess.PAWN
    promotion = chess.Piece.from_symbol(promo[-1].upper()).piece_type if promo else None
    found = None
    for m in moves:
        if m.to_square != to_square:
            continue
        if board.piece_type_at(m.from_square) != piece_type:
            continue
        if file_hint and chess.square_file(m.from_square) != ord(file_hint) - 97:
            continue
        if rank_hint and chess.square_rank(m.from_square) != ord(rank_hint) - 49:
            continue
        if m.promotion != promotion:
            continue
        if found is not None:
            raise IllegalMoveError("ambiguous_move", ply, san, board.fen())
        found = m
    if found is None:
        raise IllegalMoveError("illegal_move", ply, san, board.fen())
    return found


class LegalCache:
    """Bounded cache: transposition key -> (legal moves, sorted int16 index bytes)."""

    def __init__(self, max_entries: int = 200_000):
        self.max_entries = max_entries
        self._data: dict = {}

    def get(self, board: chess.Board, key) -> tuple[list[chess.Move], bytes, int]:
        hit = self._data.get(key)
        if hit is None:
            moves = list(board.generate_legal_moves())
            indices = fast_encoding.legal_indices(board, moves)
            hit = (moves, array("h", indices).tobytes(), len(indices))
            if len(self._data) >= self.max_entries:
                self._data.clear()
            self._data[key] = hit
        return hit


_DEFAULT_CACHE = LegalCache()


def _parse_san(board: chess.Board, san: str, ply: int) -> chess.Move:
    try:
        return board.parse_san(san)
    except chess.AmbiguousMoveError:
        raise IllegalMoveError("ambiguous_move", ply, san, board.fen()) from None
    except chess.IllegalMoveError:
        raise IllegalMoveError("illegal_move", ply, san, board.fen()) from None
    except (chess.InvalidMoveError, ValueError):
        raise IllegalMoveError("parse_error", ply, san, board.fen()) from None


def replay_game(
    sans: list[str],
    cache: LegalCache | None = None,
    store_legal: bool = True,
    start_fen: str | None = None,
) -> ReplayedGame:
    """Replays SAN tokens from the standard start (or ``start_fen``); raises
    IllegalMoveError (reason ``bad_fen`` for a FEN python-chess rejects).

    With ``store_legal=False`` no legal-move list is generated (moves are
    resolved with ``parse_san``) and ``legal``/``legal_counts`` stay empty.
    """
    cache = _DEFAULT_CACHE if cache is None else cache
    try:
        board = chess.Board(start_fen) if start_fen else chess.Board()
    except ValueError as e:
        raise IllegalMoveError("bad_fen", 0, "", f"{start_fen!r} ({e})") from None
    if start_fen and board.status() != chess.STATUS_VALID:
        raise IllegalMoveError("bad_fen", 0, "", f"{start_fen!r} ({board.status()!r})")
    white_first = board.turn == chess.WHITE
    seen: dict = {}
    observations, actions, legal, counts, uci = [], [], [], [], []
    index_by_turn = fast_encoding.INDEX_BY_TURN
    for ply, san in enumerate(sans):
        key = board._transposition_key()
        reps = seen.get(key, 0)
        seen[key] = reps + 1
        if store_legal:
            moves, legal_bytes, count = cache.get(board, key)
            move = _resolve(board, san, moves, ply)
            legal.append(legal_bytes)
            counts.append(count)
        else:
            move = _parse_san(board, san, ply)
        observations.append(fast_encoding.position_row(board, reps))
        if move.promotion is None or move.promotion == chess.QUEEN:
            action = index_by_turn[board.turn][move.from_square * 64 + move.to_square]
        else:
            action = fast_encoding.move_index(board, move)
        actions.append(action)
        uci.append(move.uci())
        board.push(move)
    final_reps = seen.get(board._transposition_key(), 0)
    obs_array = fast_encoding.observations_from_rows(observations)
    return ReplayedGame(obs_array, actions, legal, counts, uci, board, final_reps, white_first)


def derive_termination(board: chess.Board) -> str:
    """Termination read off the final board, or ``unknown``."""
    if board.is_checkmate():
        return "checkmate"
    if board.is_stalemate():
        return "stalemate"
    if board.is_insufficient_material():
        return "insufficient_material"
    if board.halfmove_clock >= 150:
        return "seventyfive_moves"
    return "unknown"


def game_id(tags: dict[str, str], uci: list[str]) -> str:
    """Stable 16-hex-digit id: SHA-256 of key tags (and the FEN of a game that
    starts from one) and the UCI mainline."""
    key = "|".join(
        [tags.get(t, "") for t in ("Event", "Site", "Date", "Round", "White", "Black", "Result")]
        + ([tags["FEN"].strip()] if tags.get("FEN", "").strip() else [])
        + [" ".join(uci)]
    )
    return hashlib.sha256(key.encode("utf-8")).hexdigest()[:16]


def _traj(
    game: ReplayedGame,
    plies: range,
    gid: str,
    view: str,
    color: int,
    rewards: np.ndarray,
    values: np.ndarray,
    final_obs: bytes,
    meta: schema.GameMeta,
) -> schema.Trajectory:
    obs = game.observations[plies.start : plies.stop : plies.step]
    return schema.Trajectory(
        game_id=gid,
        view=view,
        color=color,
        observations=obs,
        actions=np.array([game.actions[i] for i in plies], np.int16),
        stored_legal_counts=(
            np.array([game.legal_counts[i] for i in plies], np.uint8) if game.legal else None
        ),
        stored_legal_actions=(
            np.frombuffer(b"".join(game.legal[i] for i in plies), "<i2") if game.legal else None
        ),
        rewards=rewards,
        value_targets=values,
        final_observation=np.frombuffer(final_obs, np.uint8),
        meta=meta,
    )


TERMINAL_REWARDS = ("checkmate", "result")


def build_trajectories(
    game: ReplayedGame,
    gid: str,
    view: str,
    meta: schema.GameMeta,
    terminal_reward: str = "checkmate",
) -> list[schema.Trajectory]:
    """The trajectories of ``view`` ("single": white then black; "two": one).

    Value targets are the game's result at every step (the mover's view).
    ``terminal_reward``: "checkmate" rewards the last step with the result only
    when the game ends in checkmate (a resignation, agreed draw or time loss is
    not a transition the model can see, so its last step gets reward 0);
    "result" rewards every game's last step with its result.
    """
    if terminal_reward not in TERMINAL_REWARDS:
        raise ValueError(
            f"terminal_reward must be one of {TERMINAL_REWARDS}, got {terminal_reward!r}"
        )
    num_plies = len(game.actions)
    z_white = RESULT_VALUE[meta.result]
    rewarded = terminal_reward == "result" or game.final_board.is_checkmate()
    white_parity = 0 if game.white_first else 1  # the plies White moves on are even/odd
    if view == "two":
        white_moves = np.arange(num_plies) % 2 == white_parity
        signs = np.where(white_moves, 1.0, -1.0).astype(np.float32)
        values = (z_white * signs).astype(np.float32)
        rewards = np.zeros(num_plies, np.float32)
        rewards[-1] = values[-1] if rewarded else 0.0
        final = fast_encoding.observation_bytes(game.final_board, game.repetitions_final)
        return [_traj(game, range(num_plies), gid, view, -1, rewards, values, final, meta)]
    if view != "single":
        raise ValueError(f"unknown view {view!r}; expected one of {schema.VIEWS}")
    out = []
    for color in (0, 1):
        plies = range(color ^ white_parity, num_plies, 2)
        if len(plies) == 0:
            continue
        z = z_white if color == 0 else -z_white
        values = np.full(len(plies), z, np.float32)
        rewards = np.zeros(len(plies), np.float32)
        rewards[-1] = z if rewarded else 0.0
        perspective = chess.WHITE if color == 0 else chess.BLACK
        final = fast_encoding.observation_bytes(
            game.final_board, game.repetitions_final, perspective=perspective
        )
        out.append(_traj(game, plies, gid, view, color, rewards, values, final, meta))
    return out
