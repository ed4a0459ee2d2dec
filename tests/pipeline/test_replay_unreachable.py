"""A replay address that never answers ends feeders and learners with a clear error.

Two cases: the registry names a port nothing listens on from the start, and the
server a learner samples from stops and its registry entry is never replaced.
Either way the client gives up after ``replay.connect_timeout_s`` with a
``ReplayUnreachableError`` that names its node and the address (instead of
waiting for a server without end). Every wait here is bounded.
"""

from __future__ import annotations

import socket
import threading
import time

import pytest

from pipeline import nodes
from pipeline.program import FileRegistry, NodeContext
from pipeline.replay import follow, tables
from tests.pipeline.test_replay_reconnect import _insert, _next

REPLAY = "replay"
CONNECT_TIMEOUT_S = 2.0
DATA = {
    "windows": {"length": 2},
    "replay": {
        "max_size": 64,
        "windows_per_item": 1,
        "rate_limiter": {"min_size_to_sample": 1},
        "sample_timeout_s": 3.0,
        "wait_log_s": 0.5,
        "connect_timeout_s": CONNECT_TIMEOUT_S,
    },
    "batches": {"prefetch": 1, "sampler_threads": 1},
}


def _dead_address() -> str:
    """localhost:PORT of a port that was free a moment ago (nothing listens on it)."""
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return f"localhost:{s.getsockname()[1]}"


def _context(tmp_path, name: str, address: str) -> NodeContext:
    workdir = str(tmp_path / "run")
    FileRegistry(workdir).publish(nodes.replay_key(REPLAY), address)
    return NodeContext(name, workdir, FileRegistry(workdir), lambda: False)


def _call(fn, timeout_s: float):
    """(the exception ``fn()`` raised, seconds it took); fails if it runs past ``timeout_s``."""
    result = {}

    def run():
        start = time.monotonic()
        try:
            fn()
        except BaseException as e:  # noqa: BLE001 - returned
            result["error"] = e
        result["elapsed"] = time.monotonic() - start

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(timeout_s)
    assert "elapsed" in result, f"still waiting after {timeout_s} s"
    assert "error" in result, "returned without an error"
    return result["error"], result["elapsed"]


def test_follower_rejects_a_non_positive_connect_timeout():
    with pytest.raises(ValueError, match="node x: connect_timeout_s must be > 0"):
        follow.Follower("localhost:1", "t", who="node x", connect_timeout_s=0)


def test_feeder_node_fails_naming_itself_and_a_port_nothing_listens_on(tmp_path):
    address = _dead_address()
    ctx = _context(tmp_path, "feeder_0", address)
    error, elapsed = _call(
        lambda: nodes.feeder_node(ctx, records=str(tmp_path / "none-*"), replay=REPLAY, data=DATA),
        30.0,
    )
    assert isinstance(error, follow.ReplayUnreachableError), repr(error)
    message = str(error)
    assert message.startswith("node feeder_0 (feeder 0): no replay server with table")
    assert f"answered at {address} (the address the registry holds)" in message
    assert "replay.connect_timeout_s" in message
    assert CONNECT_TIMEOUT_S <= elapsed < CONNECT_TIMEOUT_S + 6.0


def test_learner_fails_when_its_dead_server_is_never_replaced(tmp_path):
    config = nodes.data_config(DATA)
    server = tables.start_server(config)
    address = f"localhost:{server.port}"
    ctx = _context(tmp_path, "learner", address)
    it = nodes.reverb_iterator(ctx, REPLAY, 1, DATA)
    try:
        _insert(address, [1, 2, 3])
        _next(it, 20.0)
        server.stop()  # the registry keeps naming it: nothing replaces it
        error, elapsed = _call(lambda: [next(it) for _ in range(100)], 40.0)
    finally:
        it.close()
    assert isinstance(error, RuntimeError), repr(error)
    cause = error.__cause__
    assert isinstance(cause, follow.ReplayUnreachableError), repr(cause)
    # the consumer's error already names the node, the table and the address
    assert f"node learner (sampler of {config.replay.table}): no replay server" in str(error)
    assert f"answered at {address}" in str(error) and "it was lost when" in str(error)
    assert elapsed >= CONNECT_TIMEOUT_S
