"""A stopped node's learner data path ends its wait: below the table's minimum, or on
a dead server (Reverb's samplers themselves cannot be cancelled)."""

from __future__ import annotations

import threading
import time

import pytest

from pipeline import nodes
from pipeline.program import FileRegistry, NodeContext
from pipeline.replay import tables

REPLAY = "replay"
DATA = {
    "windows": {"length": 2},
    "replay": {
        "max_size": 64,
        "windows_per_item": 1,
        "rate_limiter": {"min_size_to_sample": 1000},  # never reached: samplers wait
        "sample_timeout_s": 60.0,
        "wait_log_s": 60.0,
    },
    "batches": {"prefetch": 2, "sampler_threads": 2},
}


def next_in_thread(iterator):
    """Calls ``next(iterator)`` on a thread; returns (thread, outcome list)."""
    outcome = []

    def consume():
        try:
            outcome.append(next(iterator))
        except StopIteration:
            outcome.append(StopIteration)

    thread = threading.Thread(target=consume, daemon=True)
    thread.start()
    return thread, outcome


@pytest.mark.parametrize("server_dies", [False, True])
def test_stopped_node_ends_a_learner_wait_for_a_batch(tmp_path, server_dies):
    server = tables.start_server(nodes.data_config(DATA))
    registry = FileRegistry(str(tmp_path))
    registry.publish(nodes.replay_key(REPLAY), f"localhost:{server.port}")
    stop = threading.Event()
    ctx = NodeContext("learner", str(tmp_path), registry, stop.is_set)
    try:
        iterator = nodes.reverb_iterator(ctx, REPLAY, batch_size=2, data=DATA)
        thread, outcome = next_in_thread(iterator)
        time.sleep(1.5)  # the samplers are waiting for the table's minimum size
        if server_dies:
            server.stop()
            time.sleep(0.5)
        assert thread.is_alive() and not outcome
        stopped = time.time()
        stop.set()
        thread.join(5)
        assert outcome == [StopIteration] and time.time() - stopped < 3.0
        assert iterator.closed
    finally:
        if not server_dies:
            server.stop()
