"""Program nodes of the chess pipeline: replay server, feeders, learners, evaluators.

Each function is a node target ``fn(ctx, **kwargs)`` (``pipeline.program``);
kwargs are JSON data so the same node runs as a local process or a Ray actor.

* ``replay_server_node``: a Reverb server with the window table; it publishes
  ``replay.address`` and checkpoints its tables every ``checkpoint_every_s``
  and when stopped. A restarted server restores the latest checkpoint.
* ``feeder_node``: streams windows from the TFRecords into the table (one
  shard of the records per feeder worker).
* ``learner_node``: one learner stage trained from Reverb batches, resuming from
  its own Orbax checkpoints.
* ``continuous_evaluator_node`` lives in ``evaluators.continuous``.
"""

from __future__ import annotations

import logging
import socket
import threading

import ml_collections

log = logging.getLogger(__name__)
REPLAY_ADDRESS_KEY = "replay.address"


def data_config(overrides: dict | None = None) -> ml_collections.ConfigDict:
    """``configs.data`` with nested ``overrides`` applied (JSON-friendly)."""
    from configs import data

    config = data.get_config()
    if overrides:
        config.update_from_flattened_dict(_flatten(overrides))
    return config


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def replay_server_node(ctx, checkpoint_dir: str, data: dict | None = None, port: int = 0,
                       checkpoint_every_s: float = 60.0) -> None:
    """Serves the window table until stopped; checkpoints periodically and at exit."""
    import reverb

    from pipeline.replay import tables

    config = data_config(data)
    checkpointer = reverb.checkpointers.DefaultCheckpointer(checkpoint_dir)
    server = reverb.Server([tables.make_window_table(config)], port=port or None,
                           checkpointer=checkpointer)
    address = f"{socket.gethostname()}:{server.port}"
    client = reverb.Client(f"localhost:{server.port}")
    size = client.server_info()[config.replay.table].current_size
    log.info("replay server at %s, table %s restored with %d items", address,
             config.replay.table, size)
    ctx.publish(REPLAY_ADDRESS_KEY, address)
    ctx.publish("replay.restored_size", size)
    try:
        while not ctx.sleep(checkpoint_every_s):
            log.info("checkpoint %s", client.checkpoint())
    finally:
        log.info("final checkpoint %s", client.checkpoint())
        server.stop()


def feeder_node(ctx, records: str, worker_index: int = 0, num_workers: int = 1,
                data: dict | None = None, seed: int = 0, max_items: int | None = None) -> None:
    """Feeds windows of ``records`` (a glob) into the replay table until stopped."""
    from pipeline.replay.feeder import feed_windows

    config = data_config(data)
    address = ctx.lookup(REPLAY_ADDRESS_KEY)
    stop = threading.Event()

    def watch():
        while not ctx.sleep(0.5):
            pass
        stop.set()

    threading.Thread(target=watch, daemon=True).start()
    inserted = feed_windows(address, config.replay.table, records, config.windows.length,
                            worker_index, num_workers, seed + 1000 * ctx.attempt, stop,
                            max_items)
    log.info("feeder %d inserted %d windows", worker_index, inserted)
    while max_items is not None and not ctx.sleep(1.0):
        pass  # a bounded feeder stays up (as a service) until the program stops


def reverb_iterator(ctx, batch_size: int, data: dict | None = None):
    """The learners' data path: batches sampled from the replay table."""
    from pipeline.replay.iterators import ReverbBatchIterator

    config = data_config(data)
    return ReverbBatchIterator(ctx.lookup(REPLAY_ADDRESS_KEY), config.replay.table, batch_size,
                               prefetch=config.batches.prefetch)
