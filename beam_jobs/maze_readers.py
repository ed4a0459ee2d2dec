"""tf.data readers of maze episode shards (``beam_jobs.maze_schema``).

* ``episode_dataset``: whole decoded episodes (dicts of ``maze_schema.tf_parse``).
* ``window_dataset``: fixed-length windows of L consecutive steps, start ~
  uniform over [0, T - L] (episodes with T < L are skipped). Element keys:

  ============= ======== ============== ========================================
  key           dtype    shape          meaning
  ============= ======== ============== ========================================
  frames        uint8    [L+1, H, W, C] frames[i] is the observation before
                                        actions[i]; frames[L] the one after the
                                        last action (source frames start..start+L)
  actions       int32    [L]            source actions start..start+L-1
  rewards       float32  [L]            reward after each action
  start         int32    []             first step of the window in its episode
  seed,
  episode_index int64    []             which episode the window comes from
  ============= ======== ============== ========================================

* ``frame_dataset``: batches uint8 [B, H, W, C] of single frames (every frame
  of every episode, reset frames included), shuffled, for a frame autoencoder.

With a ``seed`` every reader is deterministic (file order, shuffles and window
starts); without one it is not.
"""

from __future__ import annotations

import tensorflow as tf

from beam_jobs import maze_schema, readers


def episode_dataset(
    pattern: str | list[str],
    shuffle_files: bool = False,
    seed: int | None = None,
    repeat: bool = False,
) -> tf.data.Dataset:
    """Decoded episodes from all shards matching ``pattern`` (keys and shapes as
    ``maze_schema.tf_parse``: frames uint8 [T+1, H, W, C], actions int32 [T], ...)."""
    paths = readers.matching_files(pattern, "maze TFRecord shards")
    files = tf.data.Dataset.from_tensor_slices(paths)
    if shuffle_files:
        files = files.shuffle(len(paths), seed=seed, reshuffle_each_iteration=True)
    if repeat:
        files = files.repeat()
    records = files.interleave(
        lambda f: tf.data.TFRecordDataset(f, compression_type=maze_schema.COMPRESSION),
        cycle_length=min(4, len(paths)),
        num_parallel_calls=tf.data.AUTOTUNE,
        deterministic=seed is not None or not shuffle_files,
    )
    return records.map(maze_schema.tf_parse, num_parallel_calls=tf.data.AUTOTUNE)


def window_dataset(
    pattern: str | list[str],
    length: int,
    seed: int | None = None,
    shuffle_buffer: int = 256,
    repeat: bool = True,
    windows_per_episode: int = 1,
) -> tf.data.Dataset:
    """Windows of ``length`` steps (see the module docstring), ``windows_per_episode``
    independent starts per episode visit, shuffled over ``shuffle_buffer`` windows."""
    if length < 1 or windows_per_episode < 1:
        raise ValueError(
            f"length and windows_per_episode must be >= 1, got {length}, {windows_per_episode}"
        )
    episodes = episode_dataset(
        pattern, shuffle_files=repeat or seed is not None, seed=seed, repeat=repeat
    )
    episodes = episodes.filter(lambda e: e["num_steps"] >= length)
    op_seed = 0 if seed is None else seed

    def to_windows(index, episode):
        if seed is None:
            starts = tf.random.uniform(
                [windows_per_episode], 0, episode["num_steps"] - length + 1, tf.int32
            )
        else:
            starts = tf.random.stateless_uniform(
                [windows_per_episode],
                tf.stack([tf.constant(op_seed, tf.int64), index]),
                0,
                episode["num_steps"] - length + 1,
                tf.int32,
            )
        steps = starts[:, None] + tf.range(length, dtype=tf.int32)[None]  # [K, L]
        frame_steps = starts[:, None] + tf.range(length + 1, dtype=tf.int32)[None]
        return tf.data.Dataset.from_tensor_slices(
            {
                "frames": tf.gather(episode["frames"], frame_steps),
                "actions": tf.gather(episode["actions"], steps),
                "rewards": tf.gather(episode["rewards"], steps),
                "start": starts,
                "seed": tf.fill([windows_per_episode], episode["seed"]),
                "episode_index": tf.fill([windows_per_episode], episode["episode_index"]),
            }
        )

    windows = episodes.enumerate().flat_map(to_windows)
    if shuffle_buffer:
        windows = windows.shuffle(shuffle_buffer, seed=seed)
    return windows


def frame_dataset(
    pattern: str | list[str],
    batch: int,
    seed: int | None = None,
    shuffle_buffer: int = 4096,
    repeat: bool = True,
    drop_remainder: bool = True,
) -> tf.data.Dataset:
    """Batches uint8 [batch, H, W, C] of single frames, shuffled over
    ``shuffle_buffer`` frames (the last partial batch is dropped by default)."""
    episodes = episode_dataset(
        pattern, shuffle_files=repeat or seed is not None, seed=seed, repeat=repeat
    )
    frames = episodes.flat_map(lambda e: tf.data.Dataset.from_tensor_slices(e["frames"]))
    if shuffle_buffer:
        frames = frames.shuffle(shuffle_buffer, seed=seed)
    return frames.batch(batch, drop_remainder=drop_remainder)
