"""The one on-disk schema of chess trajectories (TFRecord of ``tf.train.Example``).

Every writer and reader of the format goes through this module.
``deserialize`` is cheap: omitted legal actions are rebuilt only when
``Trajectory.legal_counts`` / ``legal_actions`` are first read.

One record is one trajectory with ``T = num_steps`` agent steps. Per-step arrays
are stored as raw little-endian bytes (``tf.io.decode_raw`` / ``np.frombuffer``):

==================== ======= ================ =====================================
key                  kind    dtype / shape    meaning
==================== ======= ================ =====================================
schema_version       int64   scalar           ``SCHEMA_VERSION``
game_id              bytes   scalar           stable 16-hex-digit hash of the game
view                 bytes   scalar           ``single`` or ``two``
color                int64   scalar           0 white, 1 black, -1 two-player view
num_steps            int64   scalar           T >= 1
observations         bytes   uint8 [T, 72]    ``envs.chess.observation`` layout, side
                                              to move (halfmove clock clipped to 255)
actions              bytes   int16 [T]        AlphaZero index (``envs.chess.actions``)
legal_stored         int64   scalar           1: legal_* hold the legal actions; 0: the
                                              job ran with ``--legal_actions omit``,
                                              legal_* are empty and readers rebuild
                                              them exactly from the observations
legal_counts         bytes   uint8 [T]        number of legal moves at each step
legal_actions        bytes   int16 [sum(c)]   sorted legal indices, step after step
rewards              bytes   float32 [T]      0 except the last step (the result)
value_targets        bytes   float32 [T]      Monte Carlo return, discount 1
final_observation    bytes   uint8 [72]       position after the last action, see below
meta/source          bytes   scalar           input file path
meta/offset          int64   scalar           byte offset of the game in the
                                              (decompressed) file
meta/white, black    bytes   scalar           player names
meta/white_elo,
meta/black_elo       int64   scalar           -1 when absent
meta/date            bytes   scalar           PGN Date tag, e.g. ``2019.03.??``
meta/event           bytes   scalar           PGN Event tag
meta/result          bytes   scalar           ``1-0``, ``0-1`` or ``1/2-1/2``
meta/termination     bytes   scalar           Termination tag, else derived from the
                                              final board (checkmate, stalemate, ...)
                                              else ``unknown``
meta/plies           int64   scalar           plies in the whole game
meta/split           bytes   scalar           ``train`` or ``validation``
num_codebooks        int64   scalar           M, optional (0 / absent: unlabelled)
codes                bytes   int16 [T, M]     optional: k_{t+1} = f_enc(s_t, a_t,
                                              s_{t+1}) per step, written by the
                                              code-labelling job (s_{T} is
                                              ``final_observation``)
codes_source         bytes   scalar           optional: the checkpoint that labelled
==================== ======= ================ =====================================

Views. ``single``: one trajectory per colour; step t is the t-th position with
that player to move, its action is that player's move; reward and value are
from that player's perspective (value = final result at every step).
``final_observation`` is the game's final position framed for the player (index
71 = the player's colour; en-passant file 0 when it is really the opponent's
turn). ``two``: one trajectory with every ply, each observation from the side
to move; value_targets[t] = result from the mover's perspective (MuZero's
alternating sign); rewards[T-1] = result for the player who made the last move;
``final_observation`` is the final position from its side to move.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

SCHEMA_VERSION = 1
OBSERVATION_SIZE = 72
VIEWS = ("single", "two")
SPLITS = ("train", "validation")
COLOR_NAMES = {0: "white", 1: "black", -1: None}
RECORD_SUFFIX = ".tfrecord.gz"
COMPRESSION = "GZIP"  # tf.data / Beam compression of every shard


@dataclasses.dataclass(frozen=True)
class GameMeta:
    """Per-game metadata carried by every trajectory of the game."""

    source: str
    offset: int
    white: str
    black: str
    white_elo: int  # -1 when absent
    black_elo: int
    date: str
    event: str
    result: str
    termination: str
    plies: int
    split: str

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True, eq=False)
class Trajectory:
    """One trajectory in memory (numpy); shapes as in the module table."""

    game_id: str
    view: str
    color: int
    observations: np.ndarray  # uint8 [T, 72]
    actions: np.ndarray  # int16 [T]
    stored_legal_counts: np.ndarray | None  # uint8 [T]; None when omitted
    stored_legal_actions: np.ndarray | None  # int16 [sum(counts)]; None when omitted
    rewards: np.ndarray  # float32 [T]
    value_targets: np.ndarray  # float32 [T]
    final_observation: np.ndarray  # uint8 [72]
    meta: GameMeta
    codes: np.ndarray | None = None  # int16 [T, M]; None when unlabelled
    codes_source: str = ""

    @functools.cached_property
    def _legal(self) -> tuple[np.ndarray, np.ndarray]:
        if self.stored_legal_counts is not None:
            return self.stored_legal_counts, self.stored_legal_actions
        return rebuild_legal_actions(self.observations)

    @property
    def legal_counts(self) -> np.ndarray:
        """uint8 [T] legal moves per step (rebuilt on first use when omitted)."""
        return self._legal[0]

    @property
    def legal_actions(self) -> np.ndarray:
        """int16 [sum(legal_counts)] sorted legal indices, step after step."""
        return self._legal[1]

    @property
    def num_steps(self) -> int:
        return int(self.actions.shape[0])

    def legal_indices(self, step: int) -> np.ndarray:
        """int16 [legal_counts[step]] sorted legal action indices at ``step``."""
        ends = np.cumsum(self.legal_counts, dtype=np.int64)
        start = 0 if step == 0 else int(ends[step - 1])
        return self.legal_actions[start : int(ends[step])]


def _bytes(value: bytes | str):
    import tensorflow as tf

    if isinstance(value, str):
        value = value.encode("utf-8")
    return tf.train.Feature(bytes_list=tf.train.BytesList(value=[value]))


def _int(value: int):
    import tensorflow as tf

    return tf.train.Feature(int64_list=tf.train.Int64List(value=[int(value)]))


def serialize(traj: Trajectory) -> bytes:
    """Trajectory -> serialized ``tf.train.Example``."""
    import tensorflow as tf

    m = traj.meta
    stored = traj.stored_legal_counts is not None
    counts = traj.stored_legal_counts if stored else np.zeros(0, np.uint8)
    indices = traj.stored_legal_actions if stored else np.zeros(0, "<i2")
    feature = {
        "schema_version": _int(SCHEMA_VERSION),
        "game_id": _bytes(traj.game_id),
        "view": _bytes(traj.view),
        "color": _int(traj.color),
        "num_steps": _int(traj.num_steps),
        "observations": _bytes(np.ascontiguousarray(traj.observations, np.uint8).tobytes()),
        "actions": _bytes(np.asarray(traj.actions, "<i2").tobytes()),
        "legal_stored": _int(stored),
        "legal_counts": _bytes(np.asarray(counts, np.uint8).tobytes()),
        "legal_actions": _bytes(np.asarray(indices, "<i2").tobytes()),
        "rewards": _bytes(np.asarray(traj.rewards, "<f4").tobytes()),
        "value_targets": _bytes(np.asarray(traj.value_targets, "<f4").tobytes()),
        "final_observation": _bytes(np.asarray(traj.final_observation, np.uint8).tobytes()),
        "meta/source": _bytes(m.source),
        "meta/offset": _int(m.offset),
        "meta/white": _bytes(m.white),
        "meta/black": _bytes(m.black),
        "meta/white_elo": _int(m.white_elo),
        "meta/black_elo": _int(m.black_elo),
        "meta/date": _bytes(m.date),
        "meta/event": _bytes(m.event),
        "meta/result": _bytes(m.result),
        "meta/termination": _bytes(m.termination),
        "meta/plies": _int(m.plies),
        "meta/split": _bytes(m.split),
    }
    if traj.codes is not None:
        codes = np.asarray(traj.codes)
        if codes.ndim != 2 or codes.shape[0] != traj.num_steps:
            raise ValueError(f"codes must be [T={traj.num_steps}, M], got {codes.shape}")
        feature["num_codebooks"] = _int(codes.shape[1])
        feature["codes"] = _bytes(np.ascontiguousarray(codes, "<i2").tobytes())
        feature["codes_source"] = _bytes(traj.codes_source)
    return tf.train.Example(features=tf.train.Features(feature=feature)).SerializeToString()


def deserialize(record: bytes) -> Trajectory:
    """Serialized ``tf.train.Example`` -> Trajectory (pure numpy, for tools/tests)."""
    import tensorflow as tf

    f = tf.train.Example.FromString(record).features.feature

    def b(key: str) -> bytes:
        return f[key].bytes_list.value[0]

    def s(key: str) -> str:
        return b(key).decode("utf-8")

    def i(key: str) -> int:
        return int(f[key].int64_list.value[0])

    version = i("schema_version")
    if version != SCHEMA_VERSION:
        raise ValueError(f"record has schema_version {version}, expected {SCHEMA_VERSION}")
    meta = GameMeta(
        source=s("meta/source"),
        offset=i("meta/offset"),
        white=s("meta/white"),
        black=s("meta/black"),
        white_elo=i("meta/white_elo"),
        black_elo=i("meta/black_elo"),
        date=s("meta/date"),
        event=s("meta/event"),
        result=s("meta/result"),
        termination=s("meta/termination"),
        plies=i("meta/plies"),
        split=s("meta/split"),
    )
    observations = np.frombuffer(b("observations"), np.uint8).reshape(-1, OBSERVATION_SIZE)
    legal_counts = legal_actions = None
    codes, codes_source = None, ""
    if "codes" in f:
        codes = np.frombuffer(b("codes"), "<i2").reshape(-1, i("num_codebooks"))
        codes_source = s("codes_source")
    if i("legal_stored"):
        legal_counts = np.frombuffer(b("legal_counts"), np.uint8)
        legal_actions = np.frombuffer(b("legal_actions"), "<i2")
    return Trajectory(
        game_id=s("game_id"),
        view=s("view"),
        color=i("color"),
        observations=observations,
        actions=np.frombuffer(b("actions"), "<i2"),
        stored_legal_counts=legal_counts,
        stored_legal_actions=legal_actions,
        rewards=np.frombuffer(b("rewards"), "<f4"),
        value_targets=np.frombuffer(b("value_targets"), "<f4"),
        final_observation=np.frombuffer(b("final_observation"), np.uint8),
        meta=meta,
        codes=codes,
        codes_source=codes_source,
    )


def rebuild_legal_actions(observations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact legal actions from observations: (uint8 [T] counts, int16 [sum] indices)."""
    from envs.chess import actions, observation

    counts, chunks = [], []
    for obs in np.asarray(observations):
        legal = actions.legal_action_indices(observation.decode_board(obs.astype(np.int32)))
        counts.append(len(legal))
        chunks.append(legal.astype("<i2"))
    indices = np.concatenate(chunks) if chunks else np.zeros(0, "<i2")
    return np.asarray(counts, np.uint8), indices.astype("<i2")


def tf_feature_spec() -> dict:
    """``tf.io.parse_single_example`` spec of the step arrays and scalars."""
    import tensorflow as tf

    spec = {
        key: tf.io.FixedLenFeature([], tf.string)
        for key in (
            "game_id",
            "view",
            "observations",
            "actions",
            "legal_counts",
            "legal_actions",
            "rewards",
            "value_targets",
            "final_observation",
        )
    }
    spec["color"] = tf.io.FixedLenFeature([], tf.int64)
    spec["num_steps"] = tf.io.FixedLenFeature([], tf.int64)
    spec["legal_stored"] = tf.io.FixedLenFeature([], tf.int64)
    spec["codes"] = tf.io.FixedLenFeature([], tf.string, default_value=b"")
    spec["num_codebooks"] = tf.io.FixedLenFeature([], tf.int64, default_value=0)
    return spec


def tf_parse(record):
    """Parses one serialized record into decoded tensors (graph mode friendly).

    Returns dict: game_id string [], view string [], color int64 [], num_steps
    int32 [], observations uint8 [T, 72], actions int32 [T], legal_stored bool
    [], legal_counts int32 [T], legal_actions int32 [sum] (both empty when not
    stored: ``beam_jobs.readers`` rebuilds the steps it needs), rewards float32
    [T], value_targets float32 [T], final_observation uint8 [72], num_codebooks
    int32 [] (0 when unlabelled) and codes int32 [T, M] (empty when unlabelled).
    """
    import tensorflow as tf

    raw = tf.io.parse_single_example(record, tf_feature_spec())
    observations = tf.reshape(
        tf.io.decode_raw(raw["observations"], tf.uint8), [-1, OBSERVATION_SIZE]
    )
    num_codebooks = tf.cast(raw["num_codebooks"], tf.int32)

    return {
        "game_id": raw["game_id"],
        "view": raw["view"],
        "color": raw["color"],
        "num_steps": tf.cast(raw["num_steps"], tf.int32),
        "observations": observations,
        "actions": tf.cast(tf.io.decode_raw(raw["actions"], tf.int16), tf.int32),
        "legal_stored": raw["legal_stored"] > 0,
        "legal_counts": tf.cast(tf.io.decode_raw(raw["legal_counts"], tf.uint8), tf.int32),
        "legal_actions": tf.cast(tf.io.decode_raw(raw["legal_actions"], tf.int16), tf.int32),
        "rewards": tf.io.decode_raw(raw["rewards"], tf.float32),
        "value_targets": tf.io.decode_raw(raw["value_targets"], tf.float32),
        "final_observation": tf.reshape(
            tf.io.decode_raw(raw["final_observation"], tf.uint8), [OBSERVATION_SIZE]
        ),
        "num_codebooks": num_codebooks,
        "codes": tf.reshape(
            tf.cast(tf.io.decode_raw(raw["codes"], tf.int16), tf.int32),
            [-1, tf.maximum(num_codebooks, 1)],
        ),
    }


def shard_pattern(output_dir: str, split: str) -> str:
    """Glob of the shards of ``split`` under a job's ``output_dir``."""
    return f"{output_dir.rstrip('/')}/{split}/trajectories-*{RECORD_SUFFIX}"
