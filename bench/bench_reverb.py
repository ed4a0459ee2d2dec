"""Batches/s of the Reverb-fed iterator versus the in-memory iterator (same windows).

  python bench/bench_reverb.py --records 'data/chess/single/train/*.tfrecord.gz' \
      [--windows 4096] [--batch 256] [--length 10] [--batches 200] [--rounds 3] \
      [--windows_per_item 32] [--item_format columns raw]

Both iterators sample uniformly from the same N packed windows and expand them
to the documented batch dict on their prefetch thread; the timed loop only
pulls batches (what a learner sees). One table per item format
(``pipeline.replay.item_format``), all filled with the same windows; rounds
alternate between the in-memory iterator and each table. Also reports the
insert rate and each table's server memory per window (resident-set growth of
this process while filling it).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from bench.machine import describe  # noqa: E402


def _rate(iterator, batches: int, warmup: int = 10) -> float:
    for _ in range(warmup):
        next(iterator)
    start = time.perf_counter()
    for _ in range(batches):
        next(iterator)
    return batches / (time.perf_counter() - start)


def _resident_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def main() -> None:
    import numpy as np

    from bench import reverb_fixture
    from pipeline.replay import iterators

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    reverb_fixture.add_window_arguments(parser, batches=200, rounds=3)
    parser.add_argument("--windows_per_item", type=int, default=32)
    parser.add_argument("--item_format", nargs="+", default=["columns", "raw"])
    args = parser.parse_args()

    start = time.perf_counter()
    windows = reverb_fixture.collect(args.records, args.length, args.windows)
    window_seconds = time.perf_counter() - start
    servers, insert_rates, memory = {}, {}, {}
    for item_format in args.item_format:
        before = _resident_mb()
        server, table, insert_rates[item_format] = reverb_fixture.fill_table(
            windows, args.windows_per_item, args.length, item_format
        )
        memory[item_format] = (_resident_mb() - before) * 1e3 / args.windows
        servers[item_format] = (server, table)

    rates = {"in_memory": [], **{f"reverb_{f}": [] for f in args.item_format}}
    for round_index in range(args.rounds):  # alternate to even out load swings
        with iterators.InMemoryBatchIterator(windows, args.batch, seed=round_index) as it:
            rates["in_memory"].append(_rate(it, args.batches))
        for item_format, (server, table) in servers.items():
            address = f"localhost:{server.port}"
            with iterators.ReverbBatchIterator(address, table, args.batch) as it:
                rates[f"reverb_{item_format}"].append(_rate(it, args.batches))
    for server, _ in servers.values():
        server.stop()
    results = {
        f"{name}_batches_per_s": [round(r, 2) for r in values] for name, values in rates.items()
    }
    medians = {name: float(np.median(values)) for name, values in rates.items()}
    for name, median in medians.items():
        results[f"median_{name}"] = round(median, 2)
    for item_format in args.item_format:
        ratio = medians[f"reverb_{item_format}"] / medians["in_memory"]
        results[f"reverb_{item_format}_over_in_memory"] = round(ratio, 3)
        results[f"reverb_{item_format}_kb_per_window"] = round(memory[item_format], 2)
        results[f"reverb_{item_format}_insert_windows_per_s"] = round(insert_rates[item_format], 1)
    results.update(
        batch=args.batch,
        length=args.length,
        windows=args.windows,
        windows_per_item=args.windows_per_item,
        window_build_per_s=round(args.windows / window_seconds, 1),
        in_memory_kb_per_window=round(sum(v[0].nbytes for v in windows.values()) / 1e3, 2),
        load_1m=round(os.getloadavg()[0], 2),
        machine=describe(),
    )
    print(json.dumps(results))


if __name__ == "__main__":
    main()
