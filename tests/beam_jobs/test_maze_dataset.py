"""Maze episode dataset: schema round trip, the Beam job (split by seed, stats,
bad files, output-dir guard) and the tf.data readers, on a few tiny episodes."""

from __future__ import annotations

import glob
import json
import os
import shutil

import numpy as np
import pytest
import tensorflow as tf

from beam_jobs import maze_readers, maze_schema, maze_to_tfrecord

SIZE = 16  # frame side in pixels
SEEDS = range(8)  # synthetic seeds, two episodes each; seed 100 is a real recording
TEST_FRACTION = "0.3"


def _synthetic(seed: int, index: int) -> dict:
    rng = np.random.default_rng(1000 * seed + index)
    steps = int(rng.integers(5, 10))
    return {
        "frames": rng.integers(0, 256, (steps + 1, SIZE, SIZE, 3), dtype=np.uint8),
        "actions": rng.integers(0, 8, steps).astype(np.int64),
        "rewards": rng.choice([0.0, 1.0, 10.0], steps).astype(np.float32),
        "positions": rng.normal(size=(steps + 1, 2)),
        "seed": np.int64(seed),
        "episode_index": np.int64(index),
        "learner_step": np.int64(10 * seed + index),
        "policy": np.str_("random"),
    }


def _file(folder, seed: int, index: int) -> str:
    return os.path.join(folder, f"episode-{seed:010d}-{index:06d}.npz")


@pytest.fixture(scope="module")
def episode_dir(tmp_path_factory):
    """Valid episode files plus a truncated file, one without ``rewards`` and
    one whose name disagrees with its seed;
    returns (folder, {(seed, index): episode dict}, {bad path: reason})."""
    from envs.maze.config import MazeConfig
    from envs.maze.recording import record_random_episode

    folder = str(tmp_path_factory.mktemp("maze_episodes"))
    episodes = {(s, i): _synthetic(s, i) for s in SEEDS for i in range(2)}
    real = record_random_episode(100, 6, MazeConfig(image_size=SIZE, episode_steps=6))
    episodes[(100, 0)] = {
        "frames": real.frames,
        "actions": real.actions,
        "rewards": real.rewards,
        "positions": real.positions,
        "seed": np.int64(100),
        "episode_index": np.int64(0),
        "learner_step": np.int64(0),
        "policy": np.str_("random"),
    }
    for (seed, index), episode in episodes.items():
        np.savez_compressed(_file(folder, seed, index), **episode)
    corrupt = _file(folder, 200, 0)
    np.savez_compressed(corrupt, **_synthetic(200, 0))
    with open(corrupt, "r+b") as f:
        f.truncate(os.path.getsize(corrupt) // 2)
    missing = _file(folder, 201, 0)
    np.savez_compressed(missing, **{k: v for k, v in _synthetic(201, 0).items() if k != "rewards"})
    misnamed = _file(folder, 300, 0)  # holds seed 0's episode 0
    np.savez_compressed(misnamed, **episodes[(0, 0)])
    with open(os.path.join(folder, ".tmp-episode-123.npz"), "wb") as f:
        f.write(b"collector's file being written")  # hidden: ignored, not read
    bad = {corrupt: "unreadable", missing: "missing_key", misnamed: "bad_episode"}
    return folder, episodes, bad


def _run(inputs: str | list[str], out, *extra) -> dict:
    inputs = [inputs] if isinstance(inputs, str) else inputs
    argv = [a for p in inputs for a in ("--input", p)]
    argv += ["--output_dir", str(out), "--num_shards", "2", *extra]
    maze_to_tfrecord.run(argv)
    with open(os.path.join(out, "stats.json")) as f:
        return json.load(f)


def _records(out, split: str) -> list[dict]:
    paths = sorted(glob.glob(maze_schema.shard_pattern(str(out), split)))
    return [
        maze_schema.decode_episode(r.numpy())
        for p in paths
        for r in tf.data.TFRecordDataset(p, compression_type="GZIP")
    ]


@pytest.fixture(scope="module")
def dataset(episode_dir, tmp_path_factory):
    folder, _, _ = episode_dir
    out = tmp_path_factory.mktemp("maze_tfrecord")
    stats = _run(os.path.join(folder, "*.npz"), out, "--test_fraction", TEST_FRACTION)
    return out, stats


def test_encode_decode_round_trip_and_refusals():
    episode = {**_synthetic(3, 1), "split": "test", "source": "x.npz"}
    decoded = maze_schema.decode_episode(maze_schema.encode_episode(episode))
    for key in maze_schema.ARRAY_KEYS:
        np.testing.assert_array_equal(decoded[key], episode[key])
        assert decoded[key].dtype == np.asarray(episode[key]).dtype
    assert decoded["num_steps"] == len(episode["actions"])
    for key in ("seed", "episode_index", "learner_step", "policy", "split", "source"):
        assert decoded[key] == episode[key]

    example = tf.train.Example.FromString(maze_schema.encode_episode(episode))
    example.features.feature["schema_version"].int64_list.value[0] = 99
    with pytest.raises(maze_schema.EpisodeFormatError, match="schema_version 99"):
        maze_schema.decode_episode(example.SerializeToString())
    example.features.feature["schema_version"].int64_list.value[0] = 1
    example.features.feature["num_steps"].int64_list.value[0] += 1
    with pytest.raises(maze_schema.EpisodeFormatError, match="frames: .* bytes do not hold"):
        maze_schema.decode_episode(example.SerializeToString())
    with pytest.raises(tf.errors.InvalidArgumentError):
        maze_schema.tf_parse(tf.constant(example.SerializeToString()))
    with pytest.raises(maze_schema.EpisodeFormatError, match="rewards must be"):
        maze_schema.encode_episode({**episode, "rewards": episode["rewards"][:-1]})
    with pytest.raises(maze_schema.MissingKeyError, match="policy"):
        maze_schema.encode_episode({k: v for k, v in episode.items() if k != "policy"})


def test_job_splits_by_seed_deterministically(dataset, episode_dir, tmp_path):
    out, stats = dataset
    folder, episodes, _ = episode_dir
    train, test = _records(out, "train"), _records(out, "test")
    assert train and test
    train_seeds, test_seeds = {r["seed"] for r in train}, {r["seed"] for r in test}
    assert not train_seeds & test_seeds
    assert {(r["seed"], r["episode_index"]) for r in train + test} == set(episodes)
    rule = maze_to_tfrecord.SeedSplit(float(TEST_FRACTION))
    for split, records in (("train", train), ("test", test)):
        assert all(r["split"] == split == rule.split_of(r["seed"]) for r in records)
    again = _run(os.path.join(folder, "*.npz"), tmp_path / "again", "--test_fraction", "0.3")
    assert {r["source"] for r in _records(tmp_path / "again", "test")} == {
        r["source"] for r in test
    }
    assert again["splits"] == stats["splits"]


def test_stats_match_what_was_written(dataset, episode_dir):
    out, stats = dataset
    _, episodes, bad = episode_dir
    assert stats["files_read"] == len(episodes) + len(bad)
    assert stats["hidden_files_ignored"] == 1
    assert stats["episodes"] == len(episodes)
    for split in maze_schema.SPLITS:
        records = _records(out, split)
        entry = stats["splits"][split]
        assert entry["episodes"] == len(records)
        assert entry["steps"] == sum(r["num_steps"] for r in records)
        assert entry["seeds"] == sorted({r["seed"] for r in records})
        shards = stats["shards"][split]
        assert [os.path.basename(s["path"]) for s in shards] == [
            f"episodes-0000{i}-of-00002.tfrecord.gz" for i in range(2)
        ]
        assert sum(s["records"] for s in shards) == len(records)
    returns = [float(np.sum(e["rewards"], dtype=np.float64)) for e in episodes.values()]
    assert stats["episode_return"]["mean"] == pytest.approx(np.mean(returns))
    assert stats["episode_return"]["max"] == pytest.approx(max(returns))
    assert stats["learner_step"] == {"min": 0, "max": 71}
    assert stats["files_skipped"] == 3
    assert stats["skipped"] == {"bad_episode": 1, "missing_key": 1, "unreadable": 1}
    assert {s["path"]: s["reason"] for s in stats["skipped_files"]} == bad
    assert not glob.glob(os.path.join(out, "*", ".tmp-*"))


def test_non_empty_output_dir_is_refused_then_overwritten(dataset, episode_dir, tmp_path):
    out, _ = dataset
    folder, _, _ = episode_dir
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    before = {p: os.path.getsize(p) for p in glob.glob(f"{copy}/**", recursive=True)}
    with pytest.raises(FileExistsError, match="--overwrite"):
        _run(os.path.join(folder, "*.npz"), copy)
    assert {p: os.path.getsize(p) for p in glob.glob(f"{copy}/**", recursive=True)} == before
    inputs = [os.path.join(folder, f"episode-{s:010d}-*.npz") for s in (1, 2)]
    stats = _run(inputs, copy, "--test_seeds", "1", "--overwrite")
    assert stats["splits"]["test"]["seeds"] == [1] and stats["splits"]["train"]["seeds"] == [2]
    assert {r["seed"] for r in _records(copy, "test")} == {1}
    assert {r["seed"] for r in _records(copy, "train")} == {2}


def test_readers_shapes_and_window_offsets(dataset, episode_dir):
    out, _ = dataset
    _, episodes, _ = episode_dir
    pattern = maze_schema.shard_pattern(str(out), "train")
    parsed = list(maze_readers.episode_dataset(pattern).as_numpy_iterator())
    first = parsed[0]
    steps = first["num_steps"]
    assert first["frames"].dtype == np.uint8 and first["frames"].shape == (steps + 1, SIZE, SIZE, 3)
    assert first["actions"].dtype == np.int32 and first["actions"].shape == (steps,)
    assert first["rewards"].dtype == np.float32 and first["positions"].shape == (steps + 1, 2)

    length = 4

    def windows():
        return list(
            maze_readers.window_dataset(
                pattern, length, seed=7, repeat=False, windows_per_episode=3
            ).as_numpy_iterator()
        )

    got = windows()
    assert len(got) == 3 * len(parsed)  # every episode has T >= 5 > L
    for w in got:
        assert w["frames"].shape == (length + 1, SIZE, SIZE, 3) and w["frames"].dtype == np.uint8
        assert w["actions"].shape == (length,) and w["actions"].dtype == np.int32
        assert w["rewards"].shape == (length,) and w["rewards"].dtype == np.float32
        source = episodes[(int(w["seed"]), int(w["episode_index"]))]
        s = int(w["start"])
        assert 0 <= s <= len(source["actions"]) - length
        np.testing.assert_array_equal(w["frames"], source["frames"][s : s + length + 1])
        np.testing.assert_array_equal(w["actions"], source["actions"][s : s + length])
        np.testing.assert_array_equal(w["rewards"], source["rewards"][s : s + length])
    again = windows()
    assert [(int(w["seed"]), int(w["episode_index"]), int(w["start"])) for w in again] == [
        (int(w["seed"]), int(w["episode_index"]), int(w["start"])) for w in got
    ]

    batches = list(maze_readers.frame_dataset(pattern, 5, seed=0, repeat=False).as_numpy_iterator())
    total = sum(int(e["num_steps"]) + 1 for e in parsed)
    assert len(batches) == total // 5
    assert all(b.shape == (5, SIZE, SIZE, 3) and b.dtype == np.uint8 for b in batches)
