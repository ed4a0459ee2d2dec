"""Window items in both Reverb formats: the sampled batches are the inserted windows."""

import numpy as np
import pytest
import reverb
import tensorflow as tf

from beam_jobs import readers
from configs import data
from pipeline.replay import item_format, iterators, tables

LENGTH, GROUP, CODEBOOKS, WINDOWS = 10, 4, 2, 32


def _windows(seed: int = 0) -> dict:
    """WINDOWS distinct packed windows; ``action[:, 0]`` is the window's index."""
    rng = np.random.default_rng(seed)
    action = rng.integers(0, 4672, (WINDOWS, LENGTH)).astype(np.int32)
    action[:, 0] = np.arange(WINDOWS)
    return {
        "observation": rng.integers(0, 256, (WINDOWS, LENGTH, 72)).astype(np.uint8),
        "action": action,
        "legal_bits": rng.integers(0, 256, (WINDOWS, LENGTH, readers.PACKED_ACTIONS)).astype(
            np.uint8
        ),
        "reward": rng.normal(size=(WINDOWS, LENGTH)).astype(np.float32),
        "value_target": rng.normal(size=(WINDOWS, LENGTH)).astype(np.float32),
        "policy_mask": rng.integers(0, 2, (WINDOWS, LENGTH)).astype(np.float32),
        "codes": rng.integers(0, 64, (WINDOWS, LENGTH, CODEBOOKS)).astype(np.int32),
    }


def _config(fmt: str):
    cfg = data.get_config()
    cfg.windows.length = LENGTH
    cfg.windows.num_codebooks = CODEBOOKS
    cfg.replay.max_size = WINDOWS // GROUP
    cfg.replay.windows_per_item = GROUP
    cfg.replay.item_format = fmt
    cfg.replay.rate_limiter.min_size_to_sample = WINDOWS // GROUP
    return cfg


@pytest.mark.parametrize("fmt", item_format.FORMATS)
def test_sampled_batches_hold_the_inserted_windows(fmt):
    windows = _windows()
    cfg = _config(fmt)
    server = tables.start_server(cfg)
    address = f"localhost:{server.port}"
    try:
        signature = tables.signature(address, cfg.replay.table)
        assert tables.windows_per_item(address, cfg.replay.table) == GROUP
        assert tables.num_codebooks(address, cfg.replay.table) == CODEBOOKS
        with reverb.Client(address).trajectory_writer(num_keep_alive_refs=1) as writer:
            for start in range(0, WINDOWS, GROUP):
                group = {k: v[start : start + GROUP] for k, v in windows.items()}
                step = item_format.encode_item(group, signature)
                writer.append(step)
                writer.create_item(cfg.replay.table, 1.0, {k: writer.history[k][-1] for k in step})
        seen = set()
        with iterators.ReverbBatchIterator(address, cfg.replay.table, batch_size=8) as it:
            for _ in range(12):
                batch = next(it)
                assert batch["legal_mask"].shape == (8, LENGTH, readers.NUM_ACTIONS)
                for row in range(8):
                    index = int(batch["action"][row, 0])
                    seen.add(index)
                    expected = readers.unpack_windows({k: v[index] for k, v in windows.items()})
                    for key, value in expected.items():
                        np.testing.assert_array_equal(batch[key][row], value, err_msg=key)
                # an item's G windows arrive together, in order
                starts = batch["action"][::GROUP, 0]
                np.testing.assert_array_equal(
                    batch["action"][:, 0], np.repeat(starts, GROUP) + np.tile(np.arange(GROUP), 2)
                )
    finally:
        server.stop()
    assert len(seen) > GROUP  # several items, not one sampled again and again


def test_raw_signature_keeps_the_column_layout():
    columns_signature = readers.window_signature(LENGTH, group=GROUP, num_codebooks=CODEBOOKS)
    raw = item_format.table_signature(columns_signature, "raw")
    assert all(spec.dtype == tf.string and spec.shape == () for spec in raw.values())
    from_raw = item_format.layout(raw)
    from_columns = item_format.layout(columns_signature)
    assert [c.key for c in from_raw] == sorted(columns_signature)
    for a, b in zip(from_raw, from_columns, strict=True):
        assert (a.key, a.dtype, a.shape) == (b.key, b.dtype, b.shape)
        assert a.raw and not b.raw
    shapes = {c.key: c.shape for c in from_raw}
    assert shapes["legal_bits"] == (GROUP, LENGTH, readers.PACKED_ACTIONS)


def test_bad_formats_and_items_are_named():
    columns_signature = readers.window_signature(LENGTH, group=GROUP)
    with pytest.raises(ValueError, match="'zip'"):
        item_format.table_signature(columns_signature, "zip")
    with pytest.raises(ValueError, match="'observation'.*raw layout"):
        item_format.layout({"observation": tf.TensorSpec([], tf.string)})
    raw = item_format.table_signature(columns_signature, "raw")
    windows = {k: v[:GROUP] for k, v in _windows().items() if k != "codes"}
    with pytest.raises(ValueError, match="'action' has shape"):
        item_format.encode_item({**windows, "action": windows["action"][:2]}, raw)
    step = item_format.encode_item(windows, raw)
    step["reward"] = np.array(b"\0" * 8, dtype=object)
    columns = item_format.layout(raw)
    item = [step[c.key] for c in columns]
    with pytest.raises(ValueError, match="raw column 'reward'"):
        item_format.decode_batch([item], columns)


def test_missing_table_is_named():
    cfg = _config("columns")
    server = tables.start_server(cfg)
    try:
        with pytest.raises(ValueError, match="'nope' is not on the Reverb server"):
            tables.windows_per_item(f"localhost:{server.port}", "nope")
        it = iterators.ReverbBatchIterator(f"localhost:{server.port}", "nope", batch_size=8)
        with pytest.raises(ValueError, match="'nope' is not on the Reverb server"):
            next(it)
    finally:
        server.stop()
