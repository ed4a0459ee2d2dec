"""Shared set-up of the Reverb benchmarks: the packed windows and a filled window table."""

from __future__ import annotations

import argparse
import time


def add_window_arguments(parser: argparse.ArgumentParser, batches: int, rounds: int) -> None:
    """--records, --windows, --batch, --length, --batches, --rounds."""
    parser.add_argument("--records", required=True)
    parser.add_argument("--windows", type=int, default=4096)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--length", type=int, default=10)
    parser.add_argument("--batches", type=int, default=batches)
    parser.add_argument("--rounds", type=int, default=rounds)


def collect(records: str, length: int, count: int) -> dict:
    """``count`` packed windows (seed 0) of ``records``: key -> array [count, ...]."""
    from beam_jobs import readers
    from pipeline.replay import iterators

    return iterators.collect_windows(
        readers.window_dataset(records, length, seed=0, packed=True), count
    )


def fill_table(windows: dict, group: int, length: int, item_format: str = "columns"):
    """An in-process server whose window table holds ``windows``, G = ``group`` per item.

    Returns ``(server, table name, windows inserted per second)``.
    """
    import reverb

    from configs import data
    from pipeline.replay import item_format as formats
    from pipeline.replay import tables

    count = len(next(iter(windows.values())))
    config = data.get_config()
    config.windows.length = length
    config.replay.max_size = count
    config.replay.windows_per_item = group
    config.replay.rate_limiter.min_size_to_sample = 1
    config.replay.item_format = item_format
    server = tables.start_server(config)
    address = f"localhost:{server.port}"
    client = reverb.Client(address)
    signature = tables.signature(address, config.replay.table)
    start = time.perf_counter()
    with client.trajectory_writer(num_keep_alive_refs=1) as writer:
        for i in range(0, count - group + 1, group):
            step = formats.encode_item({k: v[i : i + group] for k, v in windows.items()}, signature)
            writer.append(step)
            writer.create_item(config.replay.table, 1.0, {k: writer.history[k][-1] for k in step})
            if (i // group) % 32 == 31:
                writer.flush(block_until_num_items=8)
        writer.flush()
    return server, config.replay.table, count / (time.perf_counter() - start)
