"""Replay benchmarks: the Reverb-fed batch iterator against the in-memory one.

    python -m bench.replay iterator [--records GLOB] [--windows 1024] [--batches 100] \
        [--rounds 3] [--windows_per_item 32] [--item_format columns raw]      # headline
    python -m bench.replay sampling [--records GLOB] [--windows_per_item 32 64 128]

Without ``--records`` the fixture games (``fixtures/chess/games.pgn``) are written to
single-view records in a temporary directory first (the Beam job, ~15 s); the
figures in BENCHMARKS.md use shards of the corpus dataset (``data/chess/single``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

from bench import machine

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIXTURE = os.path.join(REPO_ROOT, "fixtures", "chess", "games.pgn")


def _window_args(p, windows: int, batches: int, rounds: int) -> None:
    p.add_argument("--records", default=None, help="TFRecord glob (default: the fixture games)")
    p.add_argument("--windows", type=int, default=windows)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--length", type=int, default=10)
    p.add_argument("--batches", type=int, default=batches)
    p.add_argument("--rounds", type=int, default=rounds)


def _records(args, tmp: str) -> str:
    if args.records:
        return args.records
    out = os.path.join(tmp, "records")
    subprocess.run(
        [sys.executable, "-m", "beam_jobs.pgn_to_tfrecord", "--input", FIXTURE]
        + ["--output_dir", out, "--view", "single", "--validation", "none"],
        cwd=REPO_ROOT,
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    return os.path.join(out, "train", "*.tfrecord.gz")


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


def _iterator_args(p):
    _window_args(p, windows=1024, batches=100, rounds=3)
    p.add_argument("--windows_per_item", type=int, default=32)
    p.add_argument("--item_format", nargs="+", default=["columns", "raw"])


def iterator(args) -> dict:
    """Batches/s of ReverbBatchIterator against InMemoryBatchIterator, same windows.

    Both sample uniformly from the same N packed windows and expand them to the
    documented batch dict on their own threads; the timed loop only pulls batches
    (what a learner sees). One table per item format (``pipeline.replay.item_format``),
    all filled with the same windows; rounds alternate between the in-memory iterator
    and each table. Also the insert rate and each table's server memory per window
    (resident-set growth of this process while filling it)."""
    import numpy as np

    from pipeline.replay import iterators

    with tempfile.TemporaryDirectory() as tmp:
        records = _records(args, tmp)
        machine.header(
            "replay iterator",
            f"batch {args.batch}, L {args.length}, {args.windows} windows of {records}, "
            f"G {args.windows_per_item}, item formats {' '.join(args.item_format)}, "
            f"{args.rounds} rounds of {args.batches} batches",
        )
        start = time.perf_counter()
        windows = collect(records, args.length, args.windows)
    window_seconds = time.perf_counter() - start
    servers, insert_rates, memory = {}, {}, {}
    for item_format in args.item_format:
        before = _resident_mb()
        server, table, insert_rates[item_format] = fill_table(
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
    results = {f"{name}_batches_per_s": [round(r, 1) for r in v] for name, v in rates.items()}
    medians = {name: float(np.median(values)) for name, values in rates.items()}
    for name, median in medians.items():
        results[f"median_{name}"] = round(median, 1)
    for item_format in args.item_format:
        ratio = medians[f"reverb_{item_format}"] / medians["in_memory"]
        results[f"reverb_{item_format}_over_in_memory"] = round(ratio, 3)
        results[f"reverb_{item_format}_kb_per_window"] = round(memory[item_format], 2)
        results[f"reverb_{item_format}_insert_windows_per_s"] = round(insert_rates[item_format], 1)
    results.update(
        window_build_per_s=round(args.windows / window_seconds, 1),
        in_memory_kb_per_window=round(sum(v[0].nbytes for v in windows.values()) / 1e3, 2),
        load1_after=machine.load1(),
    )
    print(json.dumps(results), flush=True)
    return results


def _sampler_batches(address: str, table: str, batch: int, group: int):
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


def _pipelines(address: str, table: str, batch: int, group: int, raw_address: str) -> dict:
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
        "sampler": lambda: _sampler_batches(address, table, batch, group),
        "sampler_raw": lambda: _sampler_batches(raw_address, table, batch, group),
        "tf_data": tf_data,
        "one_map": one_map,
        "numpy_merge": numpy_merge,
        "numpy_merge_no_autotune": lambda: numpy_merge(autotune=False),
    }


def _sampling_args(p):
    _window_args(p, windows=1024, batches=100, rounds=3)
    p.add_argument("--windows_per_item", type=int, nargs="+", default=[32, 64, 128])


def sampling(args) -> list[dict]:
    """Where the Reverb path's CPU goes: sampling alone (no expansion), by client and format.

    For each G (windows per item) fresh in-process servers are filled with the same
    packed windows (one ``columns`` and one ``raw`` table), then these ways of turning
    samples into packed numpy batches are timed in alternating rounds, by batches/s and
    by CPU ms of the whole process per batch (server threads included): ``sampler`` /
    ``sampler_raw`` (what each ``ReverbBatchIterator`` sampler thread does before the
    expansion, one thread here), and tf.data graphs over the ``columns`` table
    (``tf_data``, ``one_map``, ``numpy_merge``, ``numpy_merge_no_autotune``)."""
    import numpy as np

    for group in args.windows_per_item:
        if args.batch % group:
            raise SystemExit(f"--batch {args.batch} is not a multiple of G={group}")
    with tempfile.TemporaryDirectory() as tmp:
        records = _records(args, tmp)
        machine.header(
            "replay sampling",
            f"batch {args.batch}, L {args.length}, {args.windows} windows of {records}, "
            f"G {args.windows_per_item}, no expansion",
        )
        windows = collect(records, args.length, args.windows)
    window_bytes = sum(v[0].nbytes for v in windows.values())
    rows = []
    for group in args.windows_per_item:
        server, table, _ = fill_table(windows, group, args.length)
        raw_server, _, _ = fill_table(windows, group, args.length, "raw")
        makers = _pipelines(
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
        rows.append(
            {
                "windows_per_item": group,
                "items_per_batch": args.batch // group,
                "window_bytes": int(window_bytes),
                "median_batches_per_s": {k: float(np.median(v)) for k, v in rates.items()},
                "median_cpu_ms_per_batch": {k: float(np.median(v)) for k, v in cpu_ms.items()},
                "batches_per_s": rates,
                "cpu_ms_per_batch": cpu_ms,
                "load1": machine.load1(),
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    return rows


COMMANDS = {"iterator": (_iterator_args, iterator), "sampling": (_sampling_args, sampling)}


def main(argv=None):
    return machine.cli(
        "python -m bench.replay", __doc__.split("\n\n")[0], COMMANDS, "iterator", argv
    )


if __name__ == "__main__":
    main()
