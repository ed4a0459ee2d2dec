"""A SIGKILLed replay server node comes back with its table from its last checkpoint.

The node runs as the local launcher runs it (a ``spawn`` process calling
``pipeline.nodes:replay_server_node`` with the transition stage's kwargs from
``build_program``). It is killed with SIGKILL, so the node's final checkpoint
never runs; the restart gets the very same kwargs (same ``checkpoint_dir``).
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import time

import numpy as np
import reverb

from configs import pipeline as pipeline_configs
from pipeline import nodes
from pipeline.program import FileRegistry, NodeContext, NodeSpec
from pipeline.replay import item_format, tables
from pipeline.stages import build_program

NUM_ITEMS = 6
CHECKPOINT_WAIT_S = 6.0  # the node's first checkpoint comes ~1 s after the inserts


def _serve(spec: NodeSpec, workdir: str, attempt: int, stop, log_path: str) -> None:
    """The child process: the node function with a NodeContext, as the launcher calls it."""
    logging.basicConfig(level=logging.INFO, filename=log_path, force=True)
    ctx = NodeContext(spec.name, workdir, FileRegistry(workdir), stop.is_set, attempt)
    spec.resolve()(ctx, **dict(spec.kwargs))


def _wait_for(registry: FileRegistry, key: str, proc, timeout_s: float = 60.0):
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        value = registry.get(key)
        if value is not None:
            return value
        assert proc.is_alive(), f"the replay node exited with {proc.exitcode}"
        time.sleep(0.05)
    raise TimeoutError(f"{key} was not published within {timeout_s}s")


def _complete_checkpoints(checkpoint_dir: str) -> set[str]:
    """Reverb checkpoint folders holding a DONE file (the ones a restart can load)."""
    if not os.path.isdir(checkpoint_dir):
        return set()
    return {
        d
        for d in os.listdir(checkpoint_dir)
        if os.path.exists(os.path.join(checkpoint_dir, d, "DONE"))
    }


def test_sigkilled_replay_server_restores_its_last_checkpoint(tmp_path):
    config = pipeline_configs.get_config("cpu_small")  # replay_checkpoint_every_s = 120
    config.workdir = str(tmp_path / "run")
    spec = build_program(config, ("transition",)).node("transition_replay")
    checkpoint_dir = spec.kwargs["checkpoint_dir"]
    assert checkpoint_dir.startswith(config.workdir)
    table = nodes.data_config(spec.kwargs["data"]).replay.table
    registry = FileRegistry(config.workdir)
    mp = multiprocessing.get_context("spawn")
    stop = mp.Event()
    log_path = str(tmp_path / "replay.log")

    def start(attempt):
        registry.clear()
        proc = mp.Process(target=_serve, args=(spec, config.workdir, attempt, stop, log_path))
        proc.start()
        port = _wait_for(registry, f"{spec.name}.address", proc).rpartition(":")[2]
        restored = _wait_for(registry, f"{spec.name}.restored_size", proc)
        return proc, f"localhost:{port}", restored

    procs = []
    try:
        proc, address, restored = start(0)
        procs.append(proc)
        assert restored == 0
        signature = tables.signature(address, table)
        client = reverb.Client(address)
        with client.trajectory_writer(num_keep_alive_refs=1) as writer:
            for i in range(NUM_ITEMS):
                windows = {
                    c.key: np.full(c.shape, i, c.dtype) for c in item_format.layout(signature)
                }
                step = item_format.encode_item(windows, signature)
                writer.append(step)
                writer.create_item(table, 1.0, {k: writer.history[k][-1] for k in step})
            writer.flush()
        assert client.server_info()[table].current_size == NUM_ITEMS
        # Folders created from now on were started after the inserts, so hold them all.
        before = set(os.listdir(checkpoint_dir)) if os.path.isdir(checkpoint_dir) else set()
        deadline = time.time() + CHECKPOINT_WAIT_S
        while not _complete_checkpoints(checkpoint_dir) - before and time.time() < deadline:
            time.sleep(0.05)
        checkpointed = bool(_complete_checkpoints(checkpoint_dir) - before)

        proc.kill()  # SIGKILL: no final checkpoint
        proc.join(10)
        assert proc.exitcode == -9

        proc, address, restored = start(1)
        procs.append(proc)
        size = reverb.Client(address).server_info()[table].current_size
        with open(log_path) as f:
            log_text = f.read()
        assert restored == size == NUM_ITEMS, (
            f"restored {restored} items (table size {size}) of the {NUM_ITEMS} inserted; "
            f"a checkpoint was {'' if checkpointed else 'not '}written within "
            f"{CHECKPOINT_WAIT_S}s of the inserts; node log:\n{log_text[-3000:]}"
        )
        assert checkpointed
    finally:
        stop.set()
        for p in procs:
            p.join(30)
            if p.is_alive():
                p.kill()
                p.join()
