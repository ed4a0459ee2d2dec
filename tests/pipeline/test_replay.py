import numpy as np
import pytest

from beam_jobs import readers, schema
from configs import data
from pipeline.replay import feeder, item_format, iterators, tables

SHAPES = {
    "observation": ((8, 10, 72), np.int32),
    "action": ((8, 10), np.int32),
    "legal_mask": ((8, 10, 4672), np.bool_),
    "reward": ((8, 10), np.float32),
    "value_target": ((8, 10), np.float32),
    "policy_mask": ((8, 10), np.float32),
}


def _check_batch(batch):
    assert set(batch) == set(iterators.BATCH_KEYS) == set(SHAPES)
    for key, (shape, dtype) in SHAPES.items():
        assert batch[key].shape == shape and batch[key].dtype == dtype, key
    real = batch["policy_mask"] > 0
    b, t = np.nonzero(real)
    assert batch["legal_mask"][b, t, batch["action"][b, t]].all()


@pytest.fixture()
def config():
    cfg = data.get_config()
    cfg.replay.max_size = 500
    cfg.replay.windows_per_item = 4
    cfg.replay.rate_limiter.min_size_to_sample = 40
    return cfg


@pytest.mark.parametrize("fmt", item_format.FORMATS)
def test_reverb_and_in_memory_iterators_share_the_interface(single_dataset, config, fmt):
    config.replay.item_format = fmt
    out, _ = single_dataset
    pattern = schema.shard_pattern(str(out), "train")
    server = tables.start_server(config)
    address = f"localhost:{server.port}"
    pool = feeder.FeederPool(address, config.replay.table, pattern, num_workers=2, seed=0).start()
    try:
        with iterators.ReverbBatchIterator(address, config.replay.table, batch_size=8) as it:
            for _ in range(3):
                _check_batch(next(it))
    finally:
        pool.stop()
        server.stop()
    assert sum(pool.inserted) >= 10  # items of 4 windows
    windows = iterators.collect_windows(
        readers.window_dataset(pattern, 10, seed=0, packed=True), 64
    )
    with iterators.InMemoryBatchIterator(windows, batch_size=8, seed=0) as it:
        for _ in range(3):
            _check_batch(next(it))


def test_table_from_config_variants(config):
    config.replay.sampler = "prioritized"
    config.replay.rate_limiter.kind = "sample_to_insert"
    table = tables.make_window_table(config)
    assert table.name == config.replay.table
    with pytest.raises(ValueError):
        tables.make_selector("nope")
