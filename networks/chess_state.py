"""Chess observation / action featurisation and reconstruction targets.

Pure ``jax.numpy`` functions turning the 72-int observation of
``envs.chess.observation`` and AlphaZero action indices of
``envs.chess.actions`` into network inputs (8x8 planes, one-hot field vectors)
and into classification targets for the state decoder.

Reconstruction classes of the non-square fields (``FIELD_SPECS``):

* castling rights (4 fields): 2 classes each;
* en-passant file: 9 classes (0 none, 1..8);
* halfmove clock: 101 classes, the clock clipped to ``[0, 100]`` (100 means
  "100 or more": the 50-move rule is claimable from 100 plies on, so larger
  values carry no extra meaning for play);
* repetition count: 3 classes (0, 1, 2+);
* side to move: 2 classes.

"Exact match" everywhere in the project compares the 64 squares and these
clipped field values.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from envs.chess import actions as chess_actions
from envs.chess import observation as chess_obs

BOARD_SIZE = 8
NUM_SQUARES = chess_obs.NUM_SQUARES  # 64
NUM_PIECE_CLASSES = chess_obs.NUM_PIECE_CLASSES  # 13
OBSERVATION_SIZE = chess_obs.OBSERVATION_SIZE  # 72
NUM_ACTION_PLANES = chess_actions.NUM_PLANES  # 73
NUM_ACTIONS = chess_actions.NUM_ACTIONS  # 4672
MAX_HALFMOVE_CLOCK = 100


@dataclasses.dataclass(frozen=True)
class FieldSpec:
    """One non-square observation field treated as a classification target.

    Attributes:
      name: field name (``envs.chess.observation.field_names()``).
      index: position in the 72-int observation.
      num_classes: number of classes; raw values are clipped to
        ``[0, num_classes - 1]``.
    """

    name: str
    index: int
    num_classes: int


FIELD_SPECS: tuple[FieldSpec, ...] = (
    FieldSpec("own_kingside", chess_obs.OWN_KINGSIDE, 2),
    FieldSpec("own_queenside", chess_obs.OWN_QUEENSIDE, 2),
    FieldSpec("opp_kingside", chess_obs.OPP_KINGSIDE, 2),
    FieldSpec("opp_queenside", chess_obs.OPP_QUEENSIDE, 2),
    FieldSpec("en_passant_file", chess_obs.EN_PASSANT_FILE, 9),
    FieldSpec("halfmove_clock", chess_obs.HALFMOVE_CLOCK, MAX_HALFMOVE_CLOCK + 1),
    FieldSpec("repetition", chess_obs.REPETITION, chess_obs.MAX_REPETITION + 1),
    FieldSpec("side_to_move", chess_obs.SIDE_TO_MOVE, 2),
)
NUM_FIELDS = len(FIELD_SPECS)
FIELD_LOGITS_SIZE = sum(s.num_classes for s in FIELD_SPECS)  # 123
_FIELD_INDICES = np.array([s.index for s in FIELD_SPECS], dtype=np.int32)
_FIELD_MAX = np.array([s.num_classes - 1 for s in FIELD_SPECS], dtype=np.int32)
# Offsets of each field's block of logits inside the concatenated field logits.
FIELD_OFFSETS = tuple(int(x) for x in np.cumsum([0] + [s.num_classes for s in FIELD_SPECS]))

# [64, 73] relative to-square of (from-square, plane); -1 off the board.
_TARGET_OF = np.asarray(chess_actions.TARGET_OF, dtype=np.int32)


def square_targets(obs: jax.Array) -> jax.Array:
    """int32 [B, 72] observations -> int32 [B, 64] piece classes."""
    return obs[..., :NUM_SQUARES].astype(jnp.int32)


def field_targets(obs: jax.Array) -> jax.Array:
    """int32 [B, 72] observations -> int32 [B, 8] clipped field classes."""
    fields = obs[..., _FIELD_INDICES].astype(jnp.int32)
    return jnp.clip(fields, 0, _FIELD_MAX)


def board_planes(obs: jax.Array) -> jax.Array:
    """int32 [B, 72] -> float32 [B, 8, 8, 13] one-hot piece planes (rank, file)."""
    squares = square_targets(obs).reshape(obs.shape[:-1] + (BOARD_SIZE, BOARD_SIZE))
    return jax.nn.one_hot(squares, NUM_PIECE_CLASSES, dtype=jnp.float32)


def field_features(obs: jax.Array) -> jax.Array:
    """int32 [B, 72] -> float32 [B, 123]: concatenated one-hots of the fields."""
    fields = field_targets(obs)
    parts = [
        jax.nn.one_hot(fields[..., i], spec.num_classes, dtype=jnp.float32)
        for i, spec in enumerate(FIELD_SPECS)
    ]
    return jnp.concatenate(parts, axis=-1)


def action_planes(action: jax.Array) -> jax.Array:
    """int32 [B] action indices -> float32 [B, 8, 8, 75].

    Channels 0..72: the AlphaZero one-hot 8x8x73 plane (a one at the from-square,
    in the channel of the move type). Channel 73: indicator of the to-square.
    Channel 74: indicator of the from-square.
    """
    action = action.astype(jnp.int32)
    from_sq, plane = action // NUM_ACTION_PLANES, action % NUM_ACTION_PLANES
    to_sq = jnp.asarray(_TARGET_OF)[from_sq, plane]
    az = jax.nn.one_hot(action, NUM_ACTIONS, dtype=jnp.float32)
    az = az.reshape(action.shape + (BOARD_SIZE, BOARD_SIZE, NUM_ACTION_PLANES))
    to_plane = jax.nn.one_hot(to_sq, NUM_SQUARES, dtype=jnp.float32)  # -1 -> zeros
    from_plane = jax.nn.one_hot(from_sq, NUM_SQUARES, dtype=jnp.float32)
    extra = jnp.stack([to_plane, from_plane], axis=-1)
    extra = extra.reshape(action.shape + (BOARD_SIZE, BOARD_SIZE, 2))
    return jnp.concatenate([az, extra], axis=-1)


def action_squares(action: jax.Array) -> tuple[jax.Array, jax.Array]:
    """int [B] action indices -> (from-square int32 [B], to-square int32 [B]).

    Squares in the mover's frame (``rank * 8 + file``); the to-square is -1 for
    an index that points off the board.
    """
    action = action.astype(jnp.int32)
    from_sq, plane = action // NUM_ACTION_PLANES, action % NUM_ACTION_PLANES
    return from_sq, jnp.asarray(_TARGET_OF)[from_sq, plane]


def split_field_logits(field_logits: jax.Array) -> list[jax.Array]:
    """[B, 123] concatenated logits -> list of 8 arrays [B, num_classes_i]."""
    return [field_logits[..., FIELD_OFFSETS[i] : FIELD_OFFSETS[i + 1]] for i in range(NUM_FIELDS)]


def predicted_fields(field_logits: jax.Array) -> jax.Array:
    """[B, 123] logits -> int32 [B, 8] arg-max field classes."""
    return jnp.stack([jnp.argmax(x, axis=-1) for x in split_field_logits(field_logits)], -1)


def assemble_observation(square_logits: jax.Array, field_logits: jax.Array) -> jax.Array:
    """Arg-max decode to an int32 [B, 72] observation (fields clipped as targets)."""
    squares = jnp.argmax(square_logits, axis=-1).astype(jnp.int32)
    fields = predicted_fields(field_logits).astype(jnp.int32)
    obs = jnp.zeros(squares.shape[:-1] + (OBSERVATION_SIZE,), jnp.int32)
    obs = obs.at[..., :NUM_SQUARES].set(squares)
    return obs.at[..., _FIELD_INDICES].set(fields)


def afterstate_squares(squares: jax.Array, action: jax.Array) -> jax.Array:
    """Board after the mover's own move (before the reply), in the mover's frame.

    Applies the AlphaZero action to the 64 piece ids, with promotions, castling
    (the rook moves too) and en passant (the passed pawn is removed). The action
    must be legal for the position; the side to move is not flipped.

    Args:
      squares: int [B, 64] piece ids of s_t (``obs[:, :64]``).
      action: int [B] action indices.

    Returns:
      int32 [B, 64] piece ids after the move.
    """

    def one(sq, a):
        sq = sq.astype(jnp.int32)
        frm, plane = a // NUM_ACTION_PLANES, a % NUM_ACTION_PLANES
        to = jnp.asarray(_TARGET_OF)[frm, plane]
        to = jnp.where(to < 0, frm, to)
        piece = sq[frm]
        is_pawn, is_king = piece == 1, piece == 6
        promo = jnp.where(plane >= 64, 2 + (plane - 64) // 3, 5)
        moved = jnp.where(is_pawn & (to // 8 == 7), promo, piece)
        ep = is_pawn & (to % 8 != frm % 8) & (sq[to] == 0)
        out = sq.at[frm].set(0).at[to].set(moved)
        out = jnp.where(ep, out.at[to - 8].set(0), out)
        king_side = is_king & (to - frm == 2)
        queen_side = is_king & (frm - to == 2)
        out = jnp.where(king_side, out.at[frm + 3].set(0).at[frm + 1].set(4), out)
        out = jnp.where(queen_side, out.at[frm - 4].set(0).at[frm - 1].set(4), out)
        return out

    return jax.vmap(one)(squares, action.astype(jnp.int32))


def square_planes(squares: jax.Array) -> jax.Array:
    """int [B, 64] piece ids -> float32 [B, 8, 8, 13] one-hot planes."""
    sq = squares.reshape(squares.shape[:-1] + (BOARD_SIZE, BOARD_SIZE))
    return jax.nn.one_hot(sq, NUM_PIECE_CLASSES, dtype=jnp.float32)
