"""The one on-disk schema of maze episodes (TFRecord of ``tf.train.Example``).

Every writer and reader of the format goes through this module. One record is
one episode of ``envs.maze`` with ``T = num_steps >= 1`` agent steps, frames of
H x W x C pixels. Arrays are raw little-endian bytes (``np.frombuffer`` /
``tf.io.decode_raw``):

============== ======= ====================== ====================================
key            kind    dtype / shape          meaning
============== ======= ====================== ====================================
schema_version int64   scalar                 ``SCHEMA_VERSION``
num_steps      int64   scalar                 T >= 1
height, width,
channels       int64   scalar                 frame shape H, W, C (C = 3, RGB)
frames         bytes   uint8 [T+1, H, W, C]   reset frame, then the frame after
                                              each step
actions        bytes   int64 [T]              action index (``envs.maze.actions``)
rewards        bytes   float32 [T]            reward after each action
positions      bytes   float64 [T+1, 2]       walker (x, y) in metres, per frame
seed           int64   scalar                 env seed (the split is by seed)
episode_index  int64   scalar                 episode number within the actor
learner_step   int64   scalar                 learner step of the acting policy
policy         bytes   scalar                 policy name, e.g. ``random``
split          bytes   scalar                 ``train``, ``test`` or ``""``
source         bytes   scalar                 episode file path (``""`` unknown)
============== ======= ====================== ====================================

``encode_episode`` / ``decode_episode`` are pure numpy (tools, tests, the Beam
job); ``tf_parse`` is the graph-mode parser of ``beam_jobs.maze_readers``.
"""

from __future__ import annotations

import numpy as np

from beam_jobs import schema

SCHEMA_VERSION = 1
SPLITS = ("train", "test")
RECORD_SUFFIX = schema.RECORD_SUFFIX  # ".tfrecord.gz"
COMPRESSION = schema.COMPRESSION  # "GZIP"
SHARD_PREFIX = "episodes"
ARRAY_KEYS = ("frames", "actions", "rewards", "positions")
SCALAR_KEYS = ("seed", "episode_index", "learner_step", "policy")
EPISODE_KEYS = ARRAY_KEYS + SCALAR_KEYS  # the keys of an episode file (npz)
_DTYPES = {"frames": "u1", "actions": "<i8", "rewards": "<f4", "positions": "<f8"}


class EpisodeFormatError(ValueError):
    """An episode (dict or record) that breaks the schema; the message says how."""


class MissingKeyError(EpisodeFormatError):
    """An episode dict or file lacks some of ``EPISODE_KEYS``."""


def check_episode(episode: dict) -> dict:
    """Validates and normalises an episode dict (keys ``EPISODE_KEYS``, optional
    ``split`` and ``source``); returns a new dict with the schema's dtypes.

    Raises ``EpisodeFormatError`` on missing keys, wrong ranks or lengths that
    disagree (frames [T+1, H, W, C], actions / rewards [T], positions [T+1, 2]).
    """
    missing = [k for k in EPISODE_KEYS if k not in episode]
    if missing:
        raise MissingKeyError(f"missing key(s) {missing}")
    frames = np.asarray(episode["frames"])
    actions = np.asarray(episode["actions"])
    rewards = np.asarray(episode["rewards"])
    positions = np.asarray(episode["positions"])
    if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[0] < 2:
        raise EpisodeFormatError(
            f"frames must be uint8 [T+1>=2, H, W, C], got {frames.dtype} {frames.shape}"
        )
    steps = frames.shape[0] - 1
    for name, array in (("actions", actions), ("rewards", rewards)):
        if array.shape != (steps,):
            raise EpisodeFormatError(
                f"{name} must be [T={steps}] (frames {frames.shape}), got {array.shape}"
            )
    if positions.shape != (steps + 1, 2):
        raise EpisodeFormatError(f"positions must be [T+1={steps + 1}, 2], got {positions.shape}")
    if not np.issubdtype(actions.dtype, np.integer):
        raise EpisodeFormatError(f"actions must be integers, got {actions.dtype}")
    split = str(episode.get("split", ""))
    if split not in SPLITS + ("",):
        raise EpisodeFormatError(f"split must be one of {SPLITS} or '', got {split!r}")
    return {
        "frames": np.ascontiguousarray(frames),
        "actions": actions.astype(_DTYPES["actions"]),
        "rewards": rewards.astype(_DTYPES["rewards"]),
        "positions": positions.astype(_DTYPES["positions"]),
        "seed": int(episode["seed"]),
        "episode_index": int(episode["episode_index"]),
        "learner_step": int(episode["learner_step"]),
        "policy": str(episode["policy"]),
        "split": split,
        "source": str(episode.get("source", "")),
    }


def _bytes(value: bytes | str):
    import tensorflow as tf

    if isinstance(value, str):
        value = value.encode("utf-8")
    return tf.train.Feature(bytes_list=tf.train.BytesList(value=[value]))


def _int(value: int):
    import tensorflow as tf

    return tf.train.Feature(int64_list=tf.train.Int64List(value=[int(value)]))


def encode_episode(episode: dict) -> bytes:
    """Episode dict (see ``check_episode``) -> serialized ``tf.train.Example``."""
    import tensorflow as tf

    e = check_episode(episode)
    frames = e["frames"]
    feature = {
        "schema_version": _int(SCHEMA_VERSION),
        "num_steps": _int(frames.shape[0] - 1),
        "height": _int(frames.shape[1]),
        "width": _int(frames.shape[2]),
        "channels": _int(frames.shape[3]),
        **{key: _bytes(e[key].tobytes()) for key in ARRAY_KEYS},
        "seed": _int(e["seed"]),
        "episode_index": _int(e["episode_index"]),
        "learner_step": _int(e["learner_step"]),
        "policy": _bytes(e["policy"]),
        "split": _bytes(e["split"]),
        "source": _bytes(e["source"]),
    }
    return tf.train.Example(features=tf.train.Features(feature=feature)).SerializeToString()


def decode_episode(record: bytes) -> dict:
    """Serialized record -> episode dict of numpy arrays (dtypes as in the table)
    plus ``num_steps``; raises ``EpisodeFormatError`` on a wrong schema version,
    a missing key or byte lengths that disagree with the shape fields."""
    import tensorflow as tf

    f = tf.train.Example.FromString(record).features.feature

    def value(key: str, kind: str):
        if key not in f or not getattr(f[key], kind).value:
            raise EpisodeFormatError(f"record lacks {key!r}")
        return getattr(f[key], kind).value[0]

    version = int(value("schema_version", "int64_list"))
    if version != SCHEMA_VERSION:
        raise EpisodeFormatError(
            f"record has maze schema_version {version}, expected {SCHEMA_VERSION}"
        )
    steps, height, width, channels = (
        int(value(k, "int64_list")) for k in ("num_steps", "height", "width", "channels")
    )
    shapes = {
        "frames": (steps + 1, height, width, channels),
        "actions": (steps,),
        "rewards": (steps,),
        "positions": (steps + 1, 2),
    }
    out = {"num_steps": steps}
    for key, shape in shapes.items():
        raw = value(key, "bytes_list")
        dtype = np.dtype(_DTYPES[key])
        if steps < 1 or len(raw) != int(np.prod(shape)) * dtype.itemsize:
            raise EpisodeFormatError(
                f"{key}: {len(raw)} bytes do not hold {dtype} {list(shape)} "
                f"(num_steps={steps}, frame {height}x{width}x{channels})"
            )
        out[key] = np.frombuffer(raw, dtype).reshape(shape)
    for key in ("seed", "episode_index", "learner_step"):
        out[key] = int(value(key, "int64_list"))
    for key in ("policy", "split", "source"):
        out[key] = value(key, "bytes_list").decode("utf-8")
    return out


def tf_feature_spec() -> dict:
    """``tf.io.parse_single_example`` spec of every key."""
    import tensorflow as tf

    spec = {
        k: tf.io.FixedLenFeature([], tf.int64)
        for k in ("schema_version", "num_steps", "height", "width", "channels")
    }
    spec.update({k: tf.io.FixedLenFeature([], tf.string) for k in ARRAY_KEYS})
    spec.update(
        {k: tf.io.FixedLenFeature([], tf.int64) for k in ("seed", "episode_index", "learner_step")}
    )
    spec.update({k: tf.io.FixedLenFeature([], tf.string) for k in ("policy", "split", "source")})
    return spec


def tf_parse(record) -> dict:
    """One serialized record -> dict of tensors (graph mode).

    num_steps int32 [], frames uint8 [T+1, H, W, C], actions int32 [T], rewards
    float32 [T], positions float32 [T+1, 2] (metres), seed / episode_index /
    learner_step int64 [], policy / split / source string []. Fails with an
    ``InvalidArgumentError`` naming the problem on a wrong schema version or
    inconsistent shapes.
    """
    import tensorflow as tf

    raw = tf.io.parse_single_example(record, tf_feature_spec())
    version_ok = tf.debugging.assert_equal(
        raw["schema_version"],
        tf.constant(SCHEMA_VERSION, tf.int64),
        message=f"maze record has the wrong schema_version (expected {SCHEMA_VERSION})",
    )
    with tf.control_dependencies([version_ok]):
        steps = tf.cast(raw["num_steps"], tf.int32)
    shape = tf.cast(tf.stack([raw["height"], raw["width"], raw["channels"]]), tf.int32)
    frames = tf.io.decode_raw(raw["frames"], tf.uint8)
    actions = tf.io.decode_raw(raw["actions"], tf.int64)
    rewards = tf.io.decode_raw(raw["rewards"], tf.float32)
    positions = tf.io.decode_raw(raw["positions"], tf.float64)
    checks = [
        tf.debugging.assert_equal(
            tf.size(frames), (steps + 1) * tf.reduce_prod(shape), message="maze frames size"
        ),
        tf.debugging.assert_equal(tf.size(actions), steps, message="maze actions size"),
        tf.debugging.assert_equal(tf.size(rewards), steps, message="maze rewards size"),
        tf.debugging.assert_equal(tf.size(positions), 2 * (steps + 1), message="positions size"),
    ]
    with tf.control_dependencies(checks):
        frames = tf.reshape(frames, tf.concat([[steps + 1], shape], 0))
    return {
        "num_steps": steps,
        "frames": frames,
        "actions": tf.cast(actions, tf.int32),
        "rewards": rewards,
        "positions": tf.cast(tf.reshape(positions, [-1, 2]), tf.float32),
        "seed": raw["seed"],
        "episode_index": raw["episode_index"],
        "learner_step": raw["learner_step"],
        "policy": raw["policy"],
        "split": raw["split"],
        "source": raw["source"],
    }


def shard_name(output_dir: str, split: str, index: int, total: int) -> str:
    """``DIR/SPLIT/episodes-SSSSS-of-NNNNN.tfrecord.gz``."""
    return (
        f"{output_dir.rstrip('/')}/{split}/{SHARD_PREFIX}-{index:05d}-of-{total:05d}{RECORD_SUFFIX}"
    )


def shard_pattern(output_dir: str, split: str) -> str:
    """Glob of the shards of ``split`` under a job's ``output_dir``."""
    return f"{output_dir.rstrip('/')}/{split}/{SHARD_PREFIX}-*{RECORD_SUFFIX}"
