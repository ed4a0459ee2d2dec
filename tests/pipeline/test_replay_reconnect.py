"""Replay clients follow their server: a SIGKILLed replay node comes back on a new port.

The replay server runs as the launcher runs it: a ``spawn`` process calling
``pipeline.nodes:replay_server_node`` with a ``NodeContext`` on a file registry
(the node publishes ``localhost:PORT``, so every client stays on the loopback).
It is killed with SIGKILL and its restart (attempt 1, the same kwargs: it
restores its checkpoint and takes a new port) publishes its new address in the
registry the clients look it up in. Both server processes are spawned at the
start (the restart one waits for its go signal) so the imports overlap.

Every ``next()`` and wait is bounded: on code whose clients do not follow the
server they fail within their timeouts instead of hanging.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import re
import threading
import time

import numpy as np
import reverb

from beam_jobs import schema
from pipeline import nodes
from pipeline.program import FileRegistry, NodeContext, NodeSpec
from pipeline.replay import feeder, item_format, tables

REPLAY = "replay"
KEY = nodes.replay_key(REPLAY)
LENGTH = 2
DATA = {
    "windows": {"length": LENGTH},
    "replay": {
        "max_size": 64,
        "windows_per_item": 1,
        "rate_limiter": {"min_size_to_sample": 4},
        "sample_timeout_s": 3.0,
        "wait_log_s": 0.5,
    },
    "batches": {"prefetch": 2, "sampler_threads": 2},
}
TABLE = nodes.data_config(DATA).replay.table


def _serve(spec: NodeSpec, workdir: str, attempt: int, go, stop, log_path: str) -> None:
    """A server process: waits for ``go``, then runs the node as the launcher would."""
    import socket

    logging.basicConfig(level=logging.INFO, filename=log_path, force=True)
    socket.gethostname = lambda: "localhost"  # the node publishes localhost:PORT
    spec.resolve()  # imports reverb and the node before the go signal
    go.wait()
    ctx = NodeContext(spec.name, workdir, FileRegistry(workdir), stop.is_set, attempt)
    spec.resolve()(ctx, **dict(spec.kwargs))


class _Servers:
    """The replay node's first run and its restart, as two pre-spawned processes."""

    def __init__(self, tmp_path, data: dict = DATA, **node_kwargs):
        self.workdir = str(tmp_path / "run")
        self.registry = FileRegistry(self.workdir)
        self.registry.clear()
        self.log_path = str(tmp_path / "replay.log")
        spec = NodeSpec(
            REPLAY,
            "pipeline.nodes:replay_server_node",
            {"checkpoint_dir": str(tmp_path / "replay_ckpt"), "data": data, **node_kwargs},
        )
        self.checkpoint_dir = spec.kwargs["checkpoint_dir"]
        mp = multiprocessing.get_context("spawn")
        self.stop = mp.Event()
        self.go = [mp.Event(), mp.Event()]
        self.procs = [
            mp.Process(
                target=_serve, args=(spec, self.workdir, i, self.go[i], self.stop, self.log_path)
            )
            for i in range(2)
        ]
        for proc in self.procs:
            proc.start()

    def start(self, attempt: int, timeout_s: float = 60.0) -> str:
        """Lets run ``attempt`` start; returns the address it publishes."""
        before = self.registry.get(KEY)
        self.go[attempt].set()
        deadline = time.time() + timeout_s
        while time.time() < deadline:
            value = self.registry.get(KEY)
            if value is not None and value != before:
                return value
            assert self.procs[attempt].is_alive(), f"replay run {attempt} exited:\n{self.log()}"
            time.sleep(0.05)
        raise TimeoutError(f"run {attempt} published no address within {timeout_s}s")

    def kill(self, attempt: int) -> None:
        self.procs[attempt].kill()  # SIGKILL: no final checkpoint
        self.procs[attempt].join(10)
        assert self.procs[attempt].exitcode == -9

    def log(self) -> str:
        if not os.path.exists(self.log_path):
            return ""
        with open(self.log_path) as f:
            return f.read()[-3000:]

    def close(self) -> None:
        self.stop.set()
        for event in self.go:
            event.set()
        for proc in self.procs:
            proc.join(20)
            if proc.is_alive():
                proc.kill()
                proc.join()


def _insert(address: str, markers) -> None:
    """One item per marker, every column of its window filled with the marker."""
    signature = tables.signature(address, TABLE)
    client = reverb.Client(address)
    with client.trajectory_writer(num_keep_alive_refs=1) as writer:
        for marker in markers:
            window = {
                c.key: np.full(c.shape, marker, c.dtype) for c in item_format.layout(signature)
            }
            step = item_format.encode_item(window, signature)
            writer.append(step)
            writer.create_item(TABLE, 1.0, {k: writer.history[k][-1] for k in step})
        writer.flush()


def _size(address: str) -> int:
    return reverb.Client(address).server_info(timeout=5)[TABLE].current_size


def _next(it, timeout_s: float):
    """``next(it)`` within ``timeout_s`` (a daemon thread), else an assertion error."""
    result = {}

    def take():
        try:
            result["batch"] = next(it)
        except BaseException as e:  # noqa: BLE001 - re-raised below
            result["error"] = e

    thread = threading.Thread(target=take, daemon=True)
    thread.start()
    thread.join(timeout_s)
    assert result, f"no batch within {timeout_s}s"
    if "error" in result:
        raise result["error"]
    return result["batch"]


def _markers(batch) -> set[int]:
    return {int(m) for m in batch["action"][:, 0]}


def _learner_context(workdir: str) -> NodeContext:
    return NodeContext("learner", workdir, FileRegistry(workdir), lambda: False)


def _checkpoints(checkpoint_dir: str) -> set[str]:
    return set(os.listdir(checkpoint_dir)) if os.path.isdir(checkpoint_dir) else set()


def _wait_for_checkpoint(checkpoint_dir: str, before: set[str], timeout_s: float = 8.0) -> None:
    """Waits for a complete checkpoint folder not in ``before`` (one begun after it)."""
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        new = _checkpoints(checkpoint_dir) - before
        if any(os.path.exists(os.path.join(checkpoint_dir, d, "DONE")) for d in new):
            return
        time.sleep(0.05)
    raise TimeoutError(f"no complete checkpoint in {checkpoint_dir} within {timeout_s}s")


def test_learner_iterator_follows_a_restarted_server_to_its_new_port(tmp_path, caplog):
    caplog.set_level(logging.INFO)
    servers = _Servers(tmp_path, first_checkpoint_s=0.2, checkpoint_every_s=0.5)
    it = None
    try:
        first = servers.start(0)
        _insert(first, range(1, 9))
        _wait_for_checkpoint(servers.checkpoint_dir, _checkpoints(servers.checkpoint_dir))
        it = nodes.reverb_iterator(_learner_context(servers.workdir), REPLAY, 4, DATA)
        for _ in range(3):
            assert _markers(_next(it, 20.0)) <= set(range(1, 9))

        seen: list[int] = []
        sampling = threading.Event()

        def consume():  # the learner goes on asking for batches through the restart
            while sampling.is_set():
                seen.extend(sorted(_markers(next(it))))

        sampling.set()
        consumer = threading.Thread(target=consume, daemon=True)
        servers.kill(0)
        killed = time.monotonic()
        consumer.start()
        time.sleep(1.0)  # the restart is not instant: nothing answers meanwhile
        second = servers.start(1)
        assert second != first, "the restarted server took the same port"
        assert _size(second) == 8  # restored from the checkpoint
        _insert(second, range(101, 109))
        while not set(seen) & set(range(101, 109)):
            assert time.monotonic() - killed < 25.0, f"no batch from {second}; seen {seen}"
            time.sleep(0.05)
        sampling.clear()
        consumer.join(10.0)
        assert set(seen) <= set(range(1, 9)) | set(range(101, 109))
        for _ in range(3):  # and it goes on
            _next(it, 10.0)
        assert re.search(rf"reconnected to the replay server at {second} \(was {first}\)", caplog.text), caplog.text  # fmt: skip
        assert re.search(r"after \d+\.\d s without progress", caplog.text)
        assert f"the replay server at {first} does not answer" in caplog.text
        assert it.reconnects >= 1
    finally:
        if it is not None:
            it.close()
        servers.close()


def test_learner_below_the_minimum_logs_its_wait_with_item_counts(tmp_path, caplog):
    caplog.set_level(logging.INFO)
    config = nodes.data_config(DATA)
    config.replay.rate_limiter.min_size_to_sample = 6
    server = tables.start_server(config)
    workdir = str(tmp_path / "run")
    FileRegistry(workdir).publish(KEY, f"localhost:{server.port}")
    data = {**DATA, "replay": {**DATA["replay"], "rate_limiter": {"min_size_to_sample": 6}}}
    it = nodes.reverb_iterator(_learner_context(workdir), REPLAY, 2, data)
    try:
        _insert(f"localhost:{server.port}", [1, 2])
        result = {}
        thread = threading.Thread(target=lambda: result.update(batch=next(it)), daemon=True)
        thread.start()
        time.sleep(2.5)
        assert not result  # the table is below its minimum
        waiting = re.findall(
            r"waiting for table \S+ at \S+: 2 items of the 6 it needs", caplog.text
        )
        assert len(waiting) >= 2, caplog.text  # one line every wait_log_s (0.5 s)
        _insert(f"localhost:{server.port}", [3, 4, 5, 6])
        thread.join(10.0)
        assert _markers(result["batch"]) <= {1, 2, 3, 4, 5, 6}
        assert it.reconnects == 0  # waiting for items is no reason to reconnect
    finally:
        it.close()
        server.stop()


def test_bounded_feeder_refills_the_restored_table_after_a_restart(
    tmp_path, caplog, single_dataset
):
    caplog.set_level(logging.INFO)
    out, _ = single_dataset
    pattern = schema.shard_pattern(str(out), "train")
    # No checkpoint before the kill: the restart comes back with an empty table.
    servers = _Servers(tmp_path, first_checkpoint_s=120.0, checkpoint_every_s=120.0)
    stop = threading.Event()
    result = {}
    thread = None
    try:
        first = servers.start(0)
        ctx = _learner_context(servers.workdir)

        def feed():
            try:
                result["inserted"] = feeder.feed_windows(
                    first, TABLE, pattern, LENGTH, seed=0, stop=stop, max_items=16,
                    lookup_address=lambda: ctx.lookup(KEY), keep_filled=True, wait_log_s=0.5,
                )  # fmt: skip
            except BaseException as e:  # noqa: BLE001 - checked below
                result["error"] = e

        thread = threading.Thread(target=feed, daemon=True)
        thread.start()
        deadline = time.time() + 20.0
        while _size(first) < 16:
            assert time.time() < deadline and "error" not in result, result
            time.sleep(0.05)
        time.sleep(0.3)
        assert _size(first) == 16  # a bounded pass
        assert thread.is_alive()  # keep_filled: it watches the server

        servers.kill(0)
        second = servers.start(1)
        assert second != first
        deadline = time.time() + 15.0
        while _size(second) < 16:
            assert time.time() < deadline, f"table at {second} holds {_size(second)} of 16"
            assert "error" not in result, result
            time.sleep(0.1)
        assert "inserting them again" in caplog.text
        assert f"reconnected to the replay server at {second}" in caplog.text
    finally:
        stop.set()
        if thread is not None:
            thread.join(10.0)
        servers.close()
    assert result.get("inserted") == 32, result


def test_feeder_held_back_by_the_rate_limiter_goes_on_inserting_into_the_restarted_server(
    tmp_path, caplog, single_dataset
):
    caplog.set_level(logging.INFO)
    out, _ = single_dataset
    pattern = schema.shard_pattern(str(out), "train")
    # A queue rate limiter: inserts block once QUEUE items wait unsampled.
    queue = 24
    data = {**DATA, "replay": {**DATA["replay"], "rate_limiter": {"kind": "queue", "min_size_to_sample": queue}}}  # fmt: skip
    servers = _Servers(tmp_path, data, first_checkpoint_s=120.0, checkpoint_every_s=120.0)
    stop = threading.Event()
    result = {}
    thread = None
    try:
        first = servers.start(0)
        ctx = _learner_context(servers.workdir)

        def feed():  # an unbounded feeder, as feeder_node runs it
            try:
                result["inserted"] = feeder.feed_windows(
                    first, TABLE, pattern, LENGTH, seed=0, stop=stop,
                    lookup_address=lambda: ctx.lookup(KEY), wait_log_s=0.5,
                )  # fmt: skip
            except BaseException as e:  # noqa: BLE001 - checked below
                result["error"] = e

        thread = threading.Thread(target=feed, daemon=True)
        thread.start()
        deadline = time.time() + 20.0
        while "holds inserts back" not in caplog.text:
            assert time.time() < deadline and "error" not in result, (result, caplog.text)
            time.sleep(0.05)
        assert _size(first) == queue

        servers.kill(0)
        second = servers.start(1)
        assert second != first
        deadline = time.time() + 15.0
        while _size(second) < queue:
            assert time.time() < deadline, f"table at {second} holds {_size(second)} of {queue}"
            assert "error" not in result, result
            time.sleep(0.1)
        lost = rf"the replay server at {first} does not answer|the registry names the replay server {second} now"  # fmt: skip
        assert re.search(lost, caplog.text), caplog.text
        assert f"reconnected to the replay server at {second}" in caplog.text
        assert thread.is_alive()  # it goes on (held back again by the full queue)
    finally:
        stop.set()
        if thread is not None:
            thread.join(10.0)
        servers.close()
    assert "error" not in result and not thread.is_alive(), result
