"""Where the Reverb path's CPU goes: sampling alone (no expansion), by client and item format.

  python bench/bench_reverb_sampling.py --records 'data/chess/single/train/*.tfrecord.gz' \
      [--windows 4096] [--batch 256] [--length 10] [--batches 300] [--rounds 4] \
      [--windows_per_item 32 64 128]

For each G (windows per Reverb item) fresh in-process servers are filled with the
same packed windows (one table per item format, ``pipeline.replay.item_format``),
then these ways of turning Reverb samples into packed numpy batches are timed in
alternating rounds, by batches/s and by CPU milliseconds of the whole process per
batch (server threads included: an in-process client reads the table directly,
without gRPC):

* ``sampler`` / ``sampler_raw``: what ``ReverbBatchIterator`` does in each of its
  sampler threads before the expansion (Reverb's C++ sampler,
  ``item_format.decode_batch``), one thread here, on the ``columns`` and the
  ``raw`` table;
* tf.data graphs over the ``columns`` table (the iterator's path until session 8):
  ``tf_data`` (map to data, batch items, map to merge, prefetch), ``one_map``
  (batch first, one map that merges), ``numpy_merge`` (batch, prefetch, the merge
  as numpy reshapes) and ``numpy_merge_no_autotune`` (the same, autotuner off).

Prints one JSON line per G with the medians. The expansion to the learners' batch
dict (``readers.unpack_windows``) is not included: it is the same on both paths.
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


def sampler_batches(address: str, table: str, batch: int, group: int):
    """Packed batches as one ``ReverbBatchIterator`` sampler thread makes them."""
    import reverb
    from reverb import pybind

    from pipeline.replay import item_format, tables

    items = batch // group
    columns = item_format.layout(tables.signature(address, table))
    sampler = reverb.Client(address)._client.NewSampler(table, -1, max(4, 2 * items))
    skip = pybind.Sampler.NUM_INFO_TENSORS
    while True:
        parts = [sampler.GetNextTrajectory()[skip:] for _ in range(items)]
        yield item_format.decode_batch(parts, columns)


def pipelines(address: str, table: str, batch: int, group: int, raw_address: str) -> dict:
    """name -> function returning an iterator of packed numpy batches [batch, ...]."""
    import reverb
    import tensorflow as tf

    items = batch // group

    def base():
        return reverb.TrajectoryDataset.from_table_signature(
            address, table, max_in_flight_samples_per_worker=max(4, 2 * items)
        )

    def merge(data):
        return {k: tf.reshape(v, [batch, *v.shape[2:]]) for k, v in data.items()}

    def tf_data():
        ds = (
            base()
            .map(lambda s: s.data, num_parallel_calls=tf.data.AUTOTUNE)
            .batch(items, drop_remainder=True)
            .map(merge, num_parallel_calls=tf.data.AUTOTUNE)
            .prefetch(4)
        )
        return ds.as_numpy_iterator()

    def one_map():
        ds = base().batch(items, drop_remainder=True).map(lambda s: merge(s.data)).prefetch(4)
        return ds.as_numpy_iterator()

    def numpy_merge(autotune: bool = True):
        ds = base().batch(items, drop_remainder=True).prefetch(4)
        if not autotune:
            options = tf.data.Options()
            options.autotune.enabled = False
            ds = ds.with_options(options)
        for sample in ds.as_numpy_iterator():
            yield {k: v.reshape(batch, *v.shape[2:]) for k, v in sample.data.items()}

    return {
        "sampler": lambda: sampler_batches(address, table, batch, group),
        "sampler_raw": lambda: sampler_batches(raw_address, table, batch, group),
        "tf_data": tf_data,
        "one_map": one_map,
        "numpy_merge": numpy_merge,
        "numpy_merge_no_autotune": lambda: numpy_merge(autotune=False),
    }


def main() -> None:
    import numpy as np

    from bench import reverb_fixture

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    reverb_fixture.add_window_arguments(p, batches=300, rounds=4)
    p.add_argument("--windows_per_item", type=int, nargs="+", default=[32, 64, 128])
    args = p.parse_args()
    for group in args.windows_per_item:
        if args.batch % group:
            raise ValueError(f"--batch {args.batch} is not a multiple of G={group}")
    windows = reverb_fixture.collect(args.records, args.length, args.windows)
    window_bytes = sum(v[0].nbytes for v in windows.values())
    for group in args.windows_per_item:
        server, table, _ = reverb_fixture.fill_table(windows, group, args.length)
        raw_server, _, _ = reverb_fixture.fill_table(windows, group, args.length, "raw")
        makers = pipelines(
            f"localhost:{server.port}", table, args.batch, group, f"localhost:{raw_server.port}"
        )
        rates = {name: [] for name in makers}
        cpu_ms = {name: [] for name in makers}
        for _ in range(args.rounds):
            for name, make in makers.items():
                it = make()
                for _ in range(10):
                    next(it)
                c0, t0 = time.process_time(), time.perf_counter()
                for _ in range(args.batches):
                    next(it)
                c1, t1 = time.process_time(), time.perf_counter()
                rates[name].append(round(args.batches / (t1 - t0), 1))
                cpu_ms[name].append(round((c1 - c0) / args.batches * 1e3, 3))
                del it
        server.stop()
        raw_server.stop()
        print(
            json.dumps(
                {
                    "windows_per_item": group,
                    "items_per_batch": args.batch // group,
                    "window_bytes": int(window_bytes),
                    "median_batches_per_s": {k: float(np.median(v)) for k, v in rates.items()},
                    "median_cpu_ms_per_batch": {k: float(np.median(v)) for k, v in cpu_ms.items()},
                    "batches_per_s": rates,
                    "cpu_ms_per_batch": cpu_ms,
                    "machine": describe(),
                    "load_1m": round(os.getloadavg()[0], 2),
                }
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
