"""Batches/s of the Reverb-fed iterator versus the in-memory iterator (same windows).

  python bench/bench_reverb.py --records '/work/data/chess/single/train/*.tfrecord.gz' \
      [--windows 4096] [--batch 256] [--length 10] [--batches 200] [--rounds 3] [--windows_per_item 32]

Both iterators sample uniformly from the same N packed windows and expand them
to the documented batch dict on their prefetch thread; the timed loop only
pulls batches (what a learner sees). Also reports the feeder insert rate.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))


def _rate(iterator, batches: int, warmup: int = 10) -> float:
    for _ in range(warmup):
        next(iterator)
    start = time.perf_counter()
    for _ in range(batches):
        next(iterator)
    return batches / (time.perf_counter() - start)


def main() -> None:
    import numpy as np

    from bench import reverb_fixture
    from pipeline.replay import iterators

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    reverb_fixture.add_window_arguments(parser, batches=200, rounds=3)
    parser.add_argument("--windows_per_item", type=int, default=32)
    args = parser.parse_args()

    start = time.perf_counter()
    windows = reverb_fixture.collect(args.records, args.length, args.windows)
    window_seconds = time.perf_counter() - start
    server, table, insert_rate = reverb_fixture.fill_table(
        windows, args.windows_per_item, args.length
    )

    address = f"localhost:{server.port}"
    rates = {"in_memory": [], "reverb": []}
    for round_index in range(args.rounds):  # alternate to even out load swings
        with iterators.InMemoryBatchIterator(windows, args.batch, seed=round_index) as it:
            rates["in_memory"].append(_rate(it, args.batches))
        with iterators.ReverbBatchIterator(address, table, args.batch) as it:
            rates["reverb"].append(_rate(it, args.batches))
    server.stop()
    results = {
        f"{name}_batches_per_s": [round(r, 2) for r in values] for name, values in rates.items()
    }
    medians = {name: float(np.median(values)) for name, values in rates.items()}
    results["median_in_memory"] = round(medians["in_memory"], 2)
    results["median_reverb"] = round(medians["reverb"], 2)
    results["reverb_over_in_memory"] = round(medians["reverb"] / medians["in_memory"], 3)
    results.update(
        batch=args.batch,
        length=args.length,
        windows=args.windows,
        windows_per_item=args.windows_per_item,
        window_build_per_s=round(args.windows / window_seconds, 1),
        reverb_insert_per_s=round(insert_rate, 1),
        load_1m=round(os.getloadavg()[0], 2),
    )
    print(json.dumps(results))


if __name__ == "__main__":
    main()
