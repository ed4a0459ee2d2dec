"""Maze episodes through a Reverb queue: sinks (two actors), drain, full table, errors.

In-process Reverb servers, 8x8 frames, <= 5 steps.
"""

from __future__ import annotations

import dataclasses
import os
import time

import ml_collections
import numpy as np
import pytest

from actors.maze_collection import DirectorySink, sink_from_config
from actors.maze_reverb_sink import IndexLedger, ReverbEpisodeSink, item_to_record, record_to_item
from configs import maze_a2c as maze_a2c_configs
from envs.maze import episode_files as ef
from pipeline.replay import maze_episodes as me


def _record(seed, index, steps=5, learner_step=0, policy="a2c"):
    rng = np.random.default_rng(seed * 100 + index)
    return ef.EpisodeRecord(
        frames=rng.integers(0, 256, (steps + 1, 8, 8, 3), dtype=np.uint8),
        actions=rng.integers(0, 8, steps).astype(np.int64),
        rewards=rng.normal(size=steps).astype(np.float32),
        positions=rng.normal(size=(steps + 1, 2)),
        seed=seed,
        episode_index=index,
        learner_step=learner_step,
        policy=policy,
    )


def _assert_same(loaded, record):
    arrays = record.arrays()
    for key in ef.KEYS:
        if key == "policy":
            assert loaded[key] == record.policy
        else:
            assert np.asarray(loaded[key]).dtype == arrays[key].dtype, key
            np.testing.assert_array_equal(loaded[key], arrays[key], err_msg=key)


@pytest.fixture
def server():
    def start(max_size=8):
        cfg = ml_collections.ConfigDict({"table": "eps", "max_size": max_size, "port": 0})
        servers.append(me.start_server(cfg))
        return f"localhost:{servers[-1].port}"

    servers = []
    yield start
    for s in servers:
        s.stop()


def test_item_round_trip_is_exact():
    record = _record(7, 3, steps=4, learner_step=12, policy="rändom")
    item = record_to_item(record)
    assert item["policy"].item() == "rändom".encode()
    rebuilt = item_to_record(item)
    for key in ("seed", "episode_index", "learner_step", "policy"):
        assert getattr(rebuilt, key) == getattr(record, key)
    for key in ("frames", "actions", "rewards", "positions"):
        np.testing.assert_array_equal(getattr(rebuilt, key), getattr(record, key))
        assert getattr(rebuilt, key).dtype == getattr(record, key).dtype
    bad = dataclasses.replace(record, frames=np.zeros((5, 8, 8), np.uint8))
    with pytest.raises(ValueError, match="frames"):
        record_to_item(bad)


def test_two_actors_drain_to_identical_files(server, tmp_path):
    address = server()
    out_dir = str(tmp_path / "episodes")
    records = [_record(3, 0, steps=5), _record(3, 1, steps=4, learner_step=2), _record(4, 0)]
    actor_a = ReverbEpisodeSink(address, "eps", out_dir, index_dir=str(tmp_path / "a"))
    actor_b = ReverbEpisodeSink(address, "eps", out_dir, index_dir=str(tmp_path / "b"))
    assert (actor_a.next_index(3), actor_b.next_index(4)) == (0, 0)
    names = [actor_a.write(records[0]), actor_b.write(records[2]), actor_a.write(records[1])]
    actor_a.close()
    actor_b.close()
    assert actor_a.written == 2 and actor_b.written == 1
    paths = me.drain_episodes(address, "eps", out_dir, timeout_s=0.3)
    assert len(paths) == 3
    assert sorted(os.listdir(out_dir)) == sorted(names) == sorted(set(names))
    for record in records:
        path = os.path.join(out_dir, ef.episode_filename(record.seed, record.episode_index))
        _assert_same(ef.load_episode(path), record)
    # The table is empty: a second drain finds nothing and stops at its timeout.
    assert me.drain_episodes(address, "eps", out_dir, timeout_s=0.1) == []
    # A restarted actor continues after its ledger, and after the drained files.
    assert ReverbEpisodeSink(address, "eps", index_dir=str(tmp_path / "a")).next_index(3) == 2
    assert ReverbEpisodeSink(address, "eps", out_dir).next_index(4) == 1
    assert DirectorySink(out_dir).next_index(3) == 2  # same numbering as the file sink


def test_full_table_blocks_and_loses_nothing(server, tmp_path):
    address = server(max_size=2)
    out_dir = str(tmp_path / "episodes")
    sink = ReverbEpisodeSink(address, "eps", timeout_s=0.3, index_dir=str(tmp_path / "idx"))
    sink.write(_record(5, 0))
    sink.write(_record(5, 1))
    start = time.monotonic()
    with pytest.raises(TimeoutError, match="'eps'.*stayed full"):
        sink.write(_record(5, 2))
    assert time.monotonic() - start >= 0.3
    assert sink.pending == [ef.episode_filename(5, 2)]
    with pytest.raises(ValueError, match="already used"):
        sink.write(_record(5, 2))  # its index is taken even though it is not in yet
    # The drain makes room; the blocked episode goes in and is drained too.
    paths = me.drain_episodes(address, "eps", out_dir, max_episodes=2, timeout_s=1.0)
    assert len(paths) == 2
    sink.flush(timeout_s=5.0)
    assert sink.pending == [] and sink.written == 3
    paths += me.drain_episodes(address, "eps", out_dir, timeout_s=0.3)
    assert sorted(os.path.basename(p) for p in paths) == [
        ef.episode_filename(5, i) for i in range(3)
    ]
    for i in range(3):
        _assert_same(
            ef.load_episode(os.path.join(out_dir, ef.episode_filename(5, i))), _record(5, i)
        )
    sink.close()


def test_drain_skips_identical_duplicate_and_refuses_clash(server, tmp_path):
    address = server()
    out_dir = str(tmp_path / "episodes")
    ef.write_episode(out_dir, _record(6, 0))
    with ReverbEpisodeSink(address, "eps") as sink:  # no ledger, no view of out_dir
        sink.write(_record(6, 0))
    assert me.drain_episodes(address, "eps", out_dir, timeout_s=0.2) == []
    with ReverbEpisodeSink(address, "eps") as sink:
        sink.write(_record(6, 0, learner_step=9))
    with pytest.raises(FileExistsError, match="two actors play seed 6"):
        me.drain_episodes(address, "eps", out_dir, timeout_s=0.2)


def test_bad_address_and_table_errors(server):
    with pytest.raises(ConnectionError, match="localhost:1"):
        ReverbEpisodeSink("localhost:1", "eps", connect_timeout_s=1)
    with pytest.raises(ConnectionError, match="localhost:1"):
        me.drain_episodes("localhost:1", "eps", "/nonexistent", connect_timeout_s=1)
    address = server()
    with pytest.raises(ValueError, match="no table 'nope'"):
        ReverbEpisodeSink(address, "nope")


def test_index_ledger(tmp_path):
    ledger = IndexLedger(str(tmp_path))
    assert ledger.next_index(3) == 0
    ledger.reserve(3, 4)
    ledger.reserve(3, 1)  # never goes back
    assert IndexLedger(str(tmp_path)).next_index(3) == 5
    assert [n for n in os.listdir(tmp_path) if n.startswith(".tmp")] == []


def test_sink_from_config(server, tmp_path):
    config = maze_a2c_configs.get_config("cpu_small")
    assert config.sink == "directory"
    assert isinstance(sink_from_config(config, str(tmp_path)), DirectorySink)
    config.sink = "reverb"
    config.reverb_address = server()
    config.reverb_table = "eps"
    config.reverb_timeout_s = 2.0
    sink = sink_from_config(config, str(tmp_path), index_dir=str(tmp_path / "idx"))
    assert isinstance(sink, ReverbEpisodeSink) and sink.timeout_s == 2.0
    config.sink = "kafka"
    with pytest.raises(ValueError, match="kafka"):
        sink_from_config(config, str(tmp_path))


def test_collector_into_reverb_matches_directory_sink(server, tmp_path):
    """A real MazeCollector (1 env, 3-step episodes): Reverb + drain == file sink."""
    import jax

    from actors.maze_collection import MazeCollector
    from envs.maze import MazeConfig

    env_config = MazeConfig.from_dict({"image_size": 16, "episode_steps": 3})

    def policy_fn(params, pixels, key):
        return np.full(pixels.shape[0], 1, np.int32)

    def collect(sink):
        collector = MazeCollector(env_config, 1, 11, 3, policy_fn, sink)
        collector.rollout(None, 0, jax.random.PRNGKey(0))
        collector.close()

    address = server()
    direct, drained = str(tmp_path / "direct"), str(tmp_path / "drained")
    collect(DirectorySink(direct))
    collect(ReverbEpisodeSink(address, "eps", drained, index_dir=str(tmp_path / "idx")))
    assert me.drain_episodes(address, "eps", drained, timeout_s=0.2) == [
        os.path.join(drained, ef.episode_filename(11, 0))
    ]
    a = ef.load_episode(os.path.join(direct, ef.episode_filename(11, 0)))
    b = ef.load_episode(os.path.join(drained, ef.episode_filename(11, 0)))
    for key in ef.KEYS:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
