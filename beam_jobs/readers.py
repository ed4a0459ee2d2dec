"""tf.data readers of the trajectory format (``beam_jobs.schema``).

* ``trajectory_dataset``: parsed trajectories (dicts of ``schema.tf_parse``).
* ``window_dataset``: fixed-length windows for sequence models, one per
  trajectory visit with a uniformly sampled start step. Element keys, L = length:

  ============== ======== ========= =========================================
  key            dtype    shape     meaning
  ============== ======== ========= =========================================
  observation    uint8    [L, 72]   observation at step start+i; after the game
                                    the final (terminal) observation
  action         int32    [L]       action taken; uniformly random in
                                    [0, 4672) after the game ends
  legal_mask     bool     [L, 4672] legal actions (all True after the end)
                                    -- or ``legal_bits`` uint8 [L, 584]
                                    (np.packbits order) with ``packed=True``
  reward         float32  [L]       reward after the action (0 after the end)
  value_target   float32  [L]       Monte Carlo return; after the end it stays
                                    the final result (alternating sign in the
                                    two-player view)
  policy_mask    float32  [L]       1 for real actions, 0 for padding
  codes          int32    [L, M]    only with ``num_codebooks=M``: the labelled
                                    codes k_{t+1} of each step (0 after the end;
                                    records must come from the labelling job)
  ============== ======== ========= =========================================

* ``transition_dataset``: (s_t, a_t, s_{t+1}) for the state VQVAE. Keys:
  observation uint8 [72], action int32 [], next_observation uint8 [72],
  next_is_terminal bool []. In the single-player view s_{t+1} is the player's
  next observation, after the opponent's reply; at the last step it is the
  trajectory's ``final_observation`` (the game's final position framed for the
  player) and ``next_is_terminal`` is True.
"""

from __future__ import annotations

import numpy as np
import tensorflow as tf

from beam_jobs import schema, shard_records

NUM_ACTIONS = 4672
PACKED_ACTIONS = NUM_ACTIONS // 8  # 584
DEFAULT_WINDOW = 10


def matching_files(pattern: str | list[str], what: str = "TFRecord shards") -> list[str]:
    """Sorted paths matching one glob, a comma-separated string of globs or a list
    of globs (any tf.io.gfile filesystem); ``FileNotFoundError`` naming the
    patterns when nothing matches."""
    patterns = pattern.split(",") if isinstance(pattern, str) else list(pattern)
    paths = sorted(p for pat in patterns for p in tf.io.gfile.glob(pat))
    if not paths:
        raise FileNotFoundError(f"no {what} match {patterns}")
    return paths


def trajectory_dataset(
    pattern: str | list[str],
    shuffle_files: bool = False,
    seed: int | None = None,
    shard: tuple[int, int] | None = None,
    repeat: bool = False,
    corrupt: shard_records.CorruptShards | None = None,
) -> tf.data.Dataset:
    """Parsed trajectories from all shards matching ``pattern``.

    ``shard=(index, count)`` keeps every count-th record (by file when there are
    at least ``count`` files, else by record), for parallel feeders.
    ``corrupt``: None: a truncated or corrupt shard ends the dataset with
    ``tf.errors.DataLossError``; a ``shard_records.CorruptShards``: the rest of
    such a shard is skipped (logged with its path) and the other shards go on.
    """
    paths = matching_files(pattern)
    by_file = shard is not None and len(paths) >= shard[1]
    if by_file:
        paths = paths[shard[0] :: shard[1]]  # as Dataset.shard(count, index) keeps them
    files = tf.data.Dataset.from_tensor_slices(paths)
    if shuffle_files:
        files = files.shuffle(len(paths), seed=seed, reshuffle_each_iteration=True)
    if repeat:
        files = files.repeat()
    # Seeded reads are reproducible; unseeded shuffled ones take records as they come.
    deterministic = seed is not None or not shuffle_files
    cycle_length = min(4, len(paths))
    if corrupt is not None:
        records = shard_records.tolerant_records(
            files, paths, schema.COMPRESSION, corrupt, cycle_length, deterministic
        )
    else:
        records = files.interleave(
            lambda f: tf.data.TFRecordDataset(f, compression_type=schema.COMPRESSION),
            cycle_length=cycle_length,
            num_parallel_calls=tf.data.AUTOTUNE,
            deterministic=deterministic,
        )
    if shard is not None and not by_file:
        records = records.shard(shard[1], shard[0])
    return records.map(schema.tf_parse, num_parallel_calls=tf.data.AUTOTUNE)


def legal_coordinates(traj: dict, steps: tf.Tensor) -> tuple[tf.Tensor, tf.Tensor]:
    """(row int32 [N], action int32 [N]) of the legal actions at ``steps``.

    Uses the stored legal actions, or rebuilds them exactly from the
    observations of ``steps`` (``schema.rebuild_legal_actions``) when the job
    ran with ``--legal_actions omit``.
    """

    def stored():
        ragged = tf.RaggedTensor.from_row_lengths(traj["legal_actions"], traj["legal_counts"])
        rows = tf.gather(ragged, steps)
        return tf.cast(rows.value_rowids(), tf.int32), rows.flat_values

    def rebuilt():
        counts, indices = tf.numpy_function(
            schema.rebuild_legal_actions,
            [tf.gather(traj["observations"], steps)],
            [tf.uint8, tf.int16],
            stateful=False,
        )
        counts = tf.reshape(tf.cast(counts, tf.int32), [-1])
        rows = tf.repeat(tf.range(tf.shape(steps)[0], dtype=tf.int32), counts)
        return rows, tf.reshape(tf.cast(indices, tf.int32), [-1])

    return tf.cond(traj["legal_stored"], stored, rebuilt)


def dense_legal_mask(traj: dict, steps: tf.Tensor) -> tf.Tensor:
    """bool [len(steps), 4672] legal masks of ``steps`` (indices into the trajectory)."""
    rows, actions = legal_coordinates(traj, steps)
    coords = tf.stack([rows, actions], axis=1)
    updates = tf.ones_like(actions, dtype=tf.bool)
    return tf.scatter_nd(coords, updates, [tf.shape(steps)[0], NUM_ACTIONS])


def packed_legal_bits(traj: dict, steps: tf.Tensor) -> tf.Tensor:
    """uint8 [len(steps), 584] legal masks of ``steps``, bit order of ``np.packbits``."""
    rows, actions = legal_coordinates(traj, steps)
    coords = tf.stack([rows, actions // 8], axis=1)
    bits = tf.bitwise.left_shift(tf.ones_like(actions), 7 - actions % 8)
    packed = tf.scatter_nd(coords, bits, [tf.shape(steps)[0], PACKED_ACTIONS])
    return tf.cast(packed, tf.uint8)


def pack_mask(mask: tf.Tensor) -> tf.Tensor:
    """bool [..., 4672] -> uint8 [..., 584], bit order of ``np.packbits``."""
    bits = tf.reshape(
        tf.cast(mask, tf.uint8), tf.concat([tf.shape(mask)[:-1], [PACKED_ACTIONS, 8]], 0)
    )
    weights = tf.constant([128, 64, 32, 16, 8, 4, 2, 1], tf.uint8)
    return tf.reduce_sum(bits * weights, axis=-1)


def make_window(
    traj: dict,
    length: int,
    start: tf.Tensor,
    packed: bool = False,
    num_codebooks: int = 0,
    key: tf.Tensor | None = None,
) -> dict:
    """The window of ``length`` steps of one parsed trajectory from ``start``.

    ``key`` (int64 [2], optional): a stateless seed for the random padding actions
    after the game's end, so a seeded stream is reproducible.
    """
    num_steps = traj["num_steps"]
    t = start + tf.range(length, dtype=tf.int32)
    valid = t < num_steps
    last = num_steps - 1
    clipped = tf.minimum(t, last)
    obs_ext = tf.concat([traj["observations"], traj["final_observation"][None]], axis=0)
    observation = tf.gather(obs_ext, tf.minimum(t, num_steps))
    if key is None:
        random_actions = tf.random.uniform([length], 0, NUM_ACTIONS, dtype=tf.int32)
    else:
        random_actions = tf.random.stateless_uniform(
            [length], key, minval=0, maxval=NUM_ACTIONS, dtype=tf.int32
        )
    action = tf.where(valid, tf.gather(traj["actions"], clipped), random_actions)
    reward = tf.where(valid, tf.gather(traj["rewards"], clipped), 0.0)
    final_value = traj["value_targets"][last]
    beyond = tf.cast(t - last, tf.float32)
    alternating = tf.where(tf.equal(tf.math.floormod(beyond, 2.0), 0.0), 1.0, -1.0)
    pad_value = tf.where(traj["color"] < 0, final_value * alternating, final_value)
    value = tf.where(valid, tf.gather(traj["value_targets"], clipped), pad_value)
    window = {
        "observation": observation,
        "action": action,
        "reward": reward,
        "value_target": value,
        "policy_mask": tf.cast(valid, tf.float32),
    }
    padding = tf.logical_not(valid)[:, None]
    if num_codebooks:
        labelled = tf.debugging.assert_equal(
            traj["num_codebooks"],
            num_codebooks,
            message=f"records must be labelled with {num_codebooks} codebooks "
            "(run the code-labelling job: python -m pipeline.label_codes)",
        )
        with tf.control_dependencies([labelled]):  # check before gathering from the codes
            codes = tf.reshape(tf.gather(traj["codes"], clipped), [length, num_codebooks])
        window["codes"] = tf.where(padding, 0, codes)
    if packed:
        bits = packed_legal_bits(traj, clipped)
        window["legal_bits"] = tf.where(padding, tf.constant(255, tf.uint8), bits)
    else:
        window["legal_mask"] = tf.logical_or(dense_legal_mask(traj, clipped), padding)
    return window


def window_dataset(
    pattern: str | list[str],
    length: int = DEFAULT_WINDOW,
    seed: int | None = None,
    shuffle_buffer: int = 1024,
    repeat: bool = True,
    packed: bool = False,
    shard: tuple[int, int] | None = None,
    num_codebooks: int = 0,
    corrupt: shard_records.CorruptShards | None = None,
    end_fraction: float = 0.0,
    mix_weights: list[float] | tuple[float, ...] | None = None,
) -> tf.data.Dataset:
    """Windows (see module docstring), one per trajectory visit, start ~ U[0, T).

    With a ``seed`` the stream is reproducible: every call yields the same records
    in the same order, with the same window starts and padding actions.
    ``end_fraction`` in [0, 1]: the share of windows that hold the game's last
    step, start ~ U[max(0, T - length), T) (oversamples the ends of games, where
    the terminal rewards are); the rest start ~ U[0, T).
    ``corrupt``: see ``trajectory_dataset``.
    ``mix_weights``: one weight per glob of ``pattern`` (comma-separated or a
    list): each glob is its own endless stream and every trajectory comes from
    glob i with probability w_i / sum(w). Without it the globs' files are read
    together, so a small set (mate examples beside whole games) is used up early
    in each pass and then missing until the next.
    """
    if not 0.0 <= end_fraction <= 1.0:
        raise ValueError(f"end_fraction must be in [0, 1], got {end_fraction}")
    if mix_weights:
        trajectories = _mixed_trajectories(pattern, mix_weights, seed, shard, repeat, corrupt)
    else:
        trajectories = trajectory_dataset(
            pattern,
            shuffle_files=seed is not None or repeat,
            seed=seed,
            shard=shard,
            repeat=repeat,
            corrupt=corrupt,
        )
    if shuffle_buffer:
        trajectories = trajectories.shuffle(shuffle_buffer, seed=seed)

    def window_start(num_steps, uniform):
        """uniform float32 [2] in [0, 1) -> int32 start (see ``end_fraction``)."""
        lowest = tf.where(uniform[0] < end_fraction, tf.maximum(num_steps - length, 0), 0)
        span = tf.cast(num_steps - lowest, tf.float32)
        offset = tf.minimum(tf.cast(uniform[1] * span, tf.int32), num_steps - lowest - 1)
        return lowest + offset

    def to_window(index, traj):
        if seed is None:
            start = window_start(traj["num_steps"], tf.random.uniform([2]))
            return make_window(traj, length, start, packed, num_codebooks)
        # Stateless draws keyed by (seed, position in the stream): the start and the
        # padding actions do not depend on how the parallel map schedules.
        keys = tf.random.experimental.stateless_split(
            tf.stack([tf.constant(seed, tf.int64), index]), 2
        )
        start = window_start(traj["num_steps"], tf.random.stateless_uniform([2], keys[0]))
        return make_window(traj, length, start, packed, num_codebooks, key=keys[1])

    return trajectories.enumerate().map(to_window, num_parallel_calls=tf.data.AUTOTUNE)


def _mixed_trajectories(pattern, weights, seed, shard, repeat, corrupt) -> tf.data.Dataset:
    """Trajectories drawn from each glob of ``pattern`` with probability ~ ``weights``."""
    globs = pattern.split(",") if isinstance(pattern, str) else list(pattern)
    weights = [float(w) for w in weights]
    if len(weights) != len(globs):
        raise ValueError(
            f"mix_weights {weights} needs one weight per glob of {globs} ({len(globs)})"
        )
    if min(weights) < 0 or sum(weights) <= 0:
        raise ValueError(f"mix_weights {weights} must be >= 0 with a positive sum")
    if not repeat:
        raise ValueError("mix_weights needs repeat=True (each glob is an endless stream)")
    streams = [
        trajectory_dataset(
            glob,
            shuffle_files=True,
            seed=None if seed is None else seed + i,
            shard=shard,
            repeat=True,
            corrupt=corrupt,
        )
        for i, glob in enumerate(globs)
    ]
    total = sum(weights)
    return tf.data.Dataset.sample_from_datasets(streams, [w / total for w in weights], seed=seed)


def window_signature(
    length: int = DEFAULT_WINDOW,
    packed: bool = True,
    group: int | None = None,
    num_codebooks: int = 0,
) -> dict:
    """``tf.TensorSpec`` per key of ``window_dataset`` elements.

    With ``group=G`` every spec gets a leading dimension G (G windows per item).
    """
    spec = {
        "observation": tf.TensorSpec([length, schema.OBSERVATION_SIZE], tf.uint8),
        "action": tf.TensorSpec([length], tf.int32),
        "reward": tf.TensorSpec([length], tf.float32),
        "value_target": tf.TensorSpec([length], tf.float32),
        "policy_mask": tf.TensorSpec([length], tf.float32),
    }
    if packed:
        spec["legal_bits"] = tf.TensorSpec([length, PACKED_ACTIONS], tf.uint8)
    else:
        spec["legal_mask"] = tf.TensorSpec([length, NUM_ACTIONS], tf.bool)
    if num_codebooks:
        spec["codes"] = tf.TensorSpec([length, num_codebooks], tf.int32)
    if group is not None:
        spec = {k: tf.TensorSpec([group, *v.shape], v.dtype) for k, v in spec.items()}
    return spec


def transition_dataset(
    pattern: str | list[str],
    seed: int | None = None,
    shuffle_buffer: int = 10_000,
    repeat: bool = True,
    shard: tuple[int, int] | None = None,
) -> tf.data.Dataset:
    """(s_t, a_t, s_{t+1}, next_is_terminal) for every step (see module docstring)."""
    trajectories = trajectory_dataset(
        pattern, shuffle_files=seed is not None or repeat, seed=seed, shard=shard, repeat=repeat
    )

    def to_transitions(traj):
        obs = traj["observations"]
        next_obs = tf.concat([obs[1:], traj["final_observation"][None]], axis=0)
        terminal = tf.equal(tf.range(traj["num_steps"]), traj["num_steps"] - 1)
        return tf.data.Dataset.from_tensor_slices(
            {
                "observation": obs,
                "action": traj["actions"],
                "next_observation": next_obs,
                "next_is_terminal": terminal,
            }
        )

    transitions = trajectories.flat_map(to_transitions)
    if shuffle_buffer:
        transitions = transitions.shuffle(shuffle_buffer, seed=seed)
    return transitions


def unpack_windows(packed: dict) -> dict:
    """A numpy batch of packed windows (``packed=True``: ``legal_bits``, uint8
    observations) -> the batch dict learners use: observation int32 [B, L, 72],
    action int32, legal_mask bool [B, L, 4672], reward / value_target / policy_mask
    float32, and codes int32 [B, L, M] when present."""
    batch = {
        "observation": np.asarray(packed["observation"], np.int32),
        "action": np.asarray(packed["action"], np.int32),
        "legal_mask": np.unpackbits(packed["legal_bits"], axis=-1).view(bool),
        "reward": np.asarray(packed["reward"], np.float32),
        "value_target": np.asarray(packed["value_target"], np.float32),
        "policy_mask": np.asarray(packed["policy_mask"], np.float32),
    }
    if "codes" in packed:
        batch["codes"] = np.asarray(packed["codes"], np.int32)
    return batch
