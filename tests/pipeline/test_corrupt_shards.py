"""Truncated and corrupt TFRecord shards: named, skipped from the bad record on, the rest read.

The shards are copies of a real shard of the fixture job: one cut in the middle
of its gzip stream (so the last record is cut short), one with garbage bytes
written over its middle, one that is not gzip at all. The records before the
damage count as read (``tf.data.TFRecordDataset`` reads them too before it
fails); the feeder goes on with the intact shard.
"""

from __future__ import annotations

import logging
import random
import re
import shutil
import threading

import pytest
import tensorflow as tf

from beam_jobs import readers, schema, shard_records
from pipeline import nodes
from pipeline.replay import feeder, tables

LENGTH = 2


def _strict_count(path: str) -> tuple[int, bool]:
    """(records tf.data reads from ``path`` before it fails or ends, whether it failed)."""
    count = 0
    try:
        for _ in tf.data.TFRecordDataset(path, compression_type=schema.COMPRESSION):
            count += 1
    except tf.errors.DataLossError:
        return count, True
    return count, False


@pytest.fixture(scope="module")
def shards(single_dataset, tmp_path_factory):
    """{"good", "truncated", "garbage", "junk"}: paths of the copies of one real shard."""
    out, _ = single_dataset
    (source,) = readers.matching_files(schema.shard_pattern(str(out), "train"))
    root = tmp_path_factory.mktemp("corrupt")
    with open(source, "rb") as f:
        data = f.read()
    paths = {name: str(root / f"{name}{schema.RECORD_SUFFIX}") for name in ("good", "truncated", "garbage", "junk")}  # fmt: skip
    shutil.copy(source, paths["good"])
    with open(paths["truncated"], "wb") as f:
        f.write(data[: len(data) // 2])
    garbage = bytearray(data)
    middle = len(data) // 2
    garbage[middle : middle + 512] = random.Random(0).randbytes(512)
    with open(paths["garbage"], "wb") as f:
        f.write(bytes(garbage))
    with open(paths["junk"], "wb") as f:
        f.write(random.Random(1).randbytes(4096))
    return paths


def test_the_damaged_copies_fail_mid_file(shards):
    total, failed = _strict_count(shards["good"])
    assert not failed and total > 50
    for name in ("truncated", "garbage"):
        count, failed = _strict_count(shards[name])
        assert failed and 0 < count < total, (name, count, total)
    assert _strict_count(shards["junk"]) == (0, True)


def test_reader_skips_the_rest_of_each_damaged_shard_and_names_it(shards, caplog):
    caplog.set_level(logging.WARNING)
    order = ["truncated", "good", "garbage", "junk"]
    corrupt = shard_records.CorruptShards("reader under test")
    dataset = readers.trajectory_dataset([shards[n] for n in order], corrupt=corrupt)
    read = sum(1 for _ in dataset.as_numpy_iterator())
    expected = {n: _strict_count(shards[n])[0] for n in order}
    assert read == sum(expected.values())
    assert {p: c for p, (c, _) in corrupt.shards.items()} == {
        shards[n]: expected[n] for n in ("truncated", "garbage", "junk")
    }
    for name in ("truncated", "garbage", "junk"):
        assert re.search(
            rf"reader under test: TFRecord shard {re.escape(shards[name])} is truncated or "
            rf"corrupt after {expected[name]} records \(.+\); skipping the rest of it",
            caplog.text,
        ), caplog.text
    assert "truncated record" in corrupt.shards[shards["truncated"]][1]
    with pytest.raises(tf.errors.DataLossError):  # without ``corrupt``: the error as before
        sum(1 for _ in readers.trajectory_dataset([shards[n] for n in order]))


def test_repeated_reader_warns_once_and_rereads_the_good_prefix(shards, caplog):
    caplog.set_level(logging.WARNING)
    corrupt = shard_records.CorruptShards()
    prefix = _strict_count(shards["truncated"])[0]
    dataset = readers.trajectory_dataset([shards["truncated"]], repeat=True, corrupt=corrupt)
    assert sum(1 for _ in dataset.take(3 * prefix)) == 3 * prefix  # three passes over it
    assert caplog.text.count(shards["truncated"]) == 1


def test_reader_of_only_unreadable_shards_fails_naming_them(shards):
    corrupt = shard_records.CorruptShards("feeder 3")
    dataset = readers.window_dataset([shards["junk"]], LENGTH, seed=0, packed=True, corrupt=corrupt)
    result = {}

    def take():  # repeated: without the check this would spin without yielding
        try:
            next(dataset.as_numpy_iterator())
        except Exception as e:  # noqa: BLE001 - checked below
            result["error"] = e

    thread = threading.Thread(target=take, daemon=True)
    thread.start()
    thread.join(60.0)
    assert "error" in result, "no error within 60 s"
    message = str(result["error"])
    assert "feeder 3: none of the 1 TFRecord shards can be read" in message
    assert shards["junk"] in message


def test_feeder_skips_damaged_shards_and_fills_the_table_from_the_others(shards, caplog):
    caplog.set_level(logging.INFO)
    data = {
        "windows": {"length": LENGTH},
        "replay": {"max_size": 256, "windows_per_item": 1, "rate_limiter": {"min_size_to_sample": 1}},
    }  # fmt: skip
    config = nodes.data_config(data)
    server = tables.start_server(config)
    address = f"localhost:{server.port}"
    pattern = [shards[n] for n in ("truncated", "garbage", "junk", "good")]
    items = 200  # more than the damaged shards hold before their damage
    assert items > max(_strict_count(shards[n])[0] for n in ("truncated", "garbage"))
    try:
        inserted = feeder.feed_windows(
            address, config.replay.table, pattern, LENGTH, seed=0, max_items=items,
            node="feeder_0", connect_timeout_s=30.0,
        )  # fmt: skip
        size = server.localhost_client().server_info(timeout=5)[config.replay.table].current_size
    finally:
        server.stop()
    assert inserted == size == items
    for name in ("truncated", "garbage", "junk"):
        count = _strict_count(shards[name])[0]
        assert re.search(
            rf"node feeder_0 \(feeder 0\): TFRecord shard {re.escape(shards[name])} is "
            rf"truncated or corrupt after {count} records",
            caplog.text,
        ), caplog.text
    assert shards["good"] not in caplog.text
