"""The maze episode queue: Reverb table/server and the drain to episode files.

Actors (``actors.maze_reverb_sink.ReverbEpisodeSink``, e.g. the A2C learner with
``--config.sink=reverb``) put one item per finished episode into a queue table;
``drain_episodes`` (ONE process) takes them out in FIFO order and writes them
with ``envs.maze.episode_files.write_episode`` (atomic, never overwriting,
``episode-{seed:010d}-{idx:06d}.npz``), the files ``beam_jobs/maze_to_tfrecord.py``
reads unchanged.

Config block (``default_config``): ``table`` (name), ``max_size`` (episodes the
queue holds before writers block; ~1.6 MB each at 64x64, 128 steps), ``port``
(0: any free port).

Server + drain in one process (the actors then point at ``localhost:8000``):

    python -m pipeline.replay.maze_episodes --out_dir D --port 8000 [--max_size 64]

or drain a server that runs elsewhere: ``--server_address host:port``. Stop with
Ctrl-C / SIGTERM (the episode being written is finished first). The server is in
memory: episodes still queued when it stops are lost (their indices stay
reserved in the actors' ledgers, so they leave gaps, never duplicates).
"""

from __future__ import annotations

import argparse
import os
import signal
import threading
import time
from collections.abc import Callable

import ml_collections
import numpy as np
import reverb
import tensorflow as tf

from actors.maze_reverb_sink import ITEM_SPEC, item_to_record, table_info
from envs.maze import episode_files as ef

DEFAULT_TABLE = "maze_episodes"


def default_config() -> ml_collections.ConfigDict:
    return ml_collections.ConfigDict({"table": DEFAULT_TABLE, "max_size": 64, "port": 8000})


def episode_signature() -> dict[str, tf.TensorSpec]:
    """Table signature of one episode item (``actors.maze_reverb_sink.ITEM_SPEC``)."""
    return {
        k: tf.TensorSpec(shape, tf.string if dtype is object else tf.as_dtype(dtype), name=k)
        for k, (dtype, shape) in ITEM_SPEC.items()
    }


def make_episode_table(cfg) -> reverb.Table:
    """Queue table (FIFO sampler and remover, each item sampled once, ``Queue``
    rate limiter: inserts block at ``cfg.max_size``, nothing is evicted)."""
    return reverb.Table.queue(
        name=cfg.table,
        max_size=int(cfg.max_size),
        signature=episode_signature(),
    )


def start_server(cfg, port: int | None = None) -> reverb.Server:
    """A Reverb server holding the episode table, on ``port`` (default
    ``cfg.port``; 0 or None: a free port, see ``server.port``)."""
    port = port if port is not None else cfg.port
    return reverb.Server([make_episode_table(cfg)], port=port or None)


def _check_queue(info, server_address: str, table: str) -> None:
    if info.max_times_sampled != 1:
        raise ValueError(
            f"table {table!r} at {server_address!r} keeps items for {info.max_times_sampled} "
            "samples; the drain needs a queue table (make_episode_table)"
        )
    keys = set(info.signature or {})
    if keys != set(ITEM_SPEC):
        raise ValueError(
            f"table {table!r} at {server_address!r} has signature keys {sorted(keys)}, "
            f"expected the episode item {sorted(ITEM_SPEC)}"
        )


def _same(existing: dict, record: ef.EpisodeRecord) -> bool:
    arrays = record.arrays()
    return all(
        str(existing[k]) == str(arrays[k])
        if k == "policy"
        else np.array_equal(np.asarray(existing[k]), arrays[k])
        for k in ef.KEYS
    )


def write_record(out_dir: str, record: ef.EpisodeRecord) -> str | None:
    """Writes ``record`` (``ef.write_episode``); None if an identical file exists.

    Raises ``FileExistsError`` if a different episode holds its name.
    """
    try:
        return ef.write_episode(out_dir, record)
    except FileExistsError:
        path = os.path.join(out_dir, ef.episode_filename(record.seed, record.episode_index))
        if _same(ef.load_episode(path), record):
            return None
        raise FileExistsError(
            f"episode file {path} exists with other contents: two actors play seed "
            f"{record.seed}, or an actor restarted without its index ledger and without "
            f"seeing {out_dir} (see actors.maze_reverb_sink); the new episode is dropped"
        ) from None


def drain_episodes(
    server_address: str,
    table: str,
    out_dir: str,
    max_episodes: int | None = None,
    timeout_s: float | None = 60.0,
    stop: threading.Event | None = None,
    poll_s: float = 0.05,
    connect_timeout_s: float = 10.0,
    log_fn: Callable[[str], None] | None = None,
) -> list[str]:
    """Moves episodes from ``table`` into npz files under ``out_dir``.

    Stops after ``max_episodes`` items, when ``stop`` is set, or when no episode
    arrived for ``timeout_s`` seconds (None: never); returns the paths written
    (an item identical to an existing file is skipped). Only one drain may run
    per table: it samples only when the table reports items, so it never waits
    inside Reverb and never takes an item it does not write. An item is removed
    from the table when sampled, so one dies with the drain if it is killed
    between that and the file's ``os.replace`` (SIGTERM/Ctrl-C in ``main`` stop
    between episodes).

    Raises ``ConnectionError`` naming the address if the server does not answer,
    ``ValueError`` for a missing or non-queue table, ``FileExistsError`` (see
    ``write_record``).
    """
    client = reverb.Client(server_address)
    _check_queue(
        table_info(client, server_address, table, connect_timeout_s), server_address, table
    )
    written: list[str] = []
    taken = 0
    last_item = time.monotonic()
    while max_episodes is None or taken < max_episodes:
        if stop is not None and stop.is_set():
            break
        size = table_info(client, server_address, table, connect_timeout_s).current_size
        if size == 0:
            if timeout_s is not None and time.monotonic() - last_item >= timeout_s:
                break
            if stop is not None:
                stop.wait(poll_s)
            else:
                time.sleep(poll_s)
            continue
        for _ in range(size if max_episodes is None else min(size, max_episodes - taken)):
            if stop is not None and stop.is_set():
                break
            sample = next(
                client.sample(table, 1, emit_timesteps=False, unpack_as_table_signature=True)
            )
            taken += 1
            path = write_record(out_dir, item_to_record(sample.data))
            if path is not None:
                written.append(path)
                if log_fn:
                    log_fn(f"wrote {path} ({len(written)} so far)")
        last_item = time.monotonic()
    return written


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out_dir", required=True, help="where the episode .npz files go")
    parser.add_argument("--server_address", default=None, help="drain this server (host:port)")
    parser.add_argument("--port", type=int, default=8000, help="port of the server started here")
    parser.add_argument("--table", default=DEFAULT_TABLE)
    parser.add_argument("--max_size", type=int, default=64, help="episodes before writers block")
    parser.add_argument("--max_episodes", type=int, default=None)
    parser.add_argument(
        "--idle_timeout_s", type=float, default=0.0, help="stop after so long without episodes"
    )
    args = parser.parse_args(argv)
    server = None
    address = args.server_address
    if address is None:
        cfg = ml_collections.ConfigDict(
            {"table": args.table, "max_size": args.max_size, "port": args.port}
        )
        server = start_server(cfg)
        address = f"localhost:{server.port}"
        print(f"Reverb episode queue {args.table!r} (max_size {args.max_size}) at {address}")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    written = drain_episodes(
        address,
        args.table,
        args.out_dir,
        max_episodes=args.max_episodes,
        timeout_s=args.idle_timeout_s or None,
        stop=stop,
        log_fn=lambda msg: print(msg, flush=True),
    )
    print(f"drained {len(written)} episodes into {args.out_dir}", flush=True)
    if server is not None:
        left = reverb.Client(address).server_info()[args.table].current_size
        if left:
            print(f"WARNING: {left} episodes left in the table are lost with the server")
        server.stop()


if __name__ == "__main__":
    main()
