"""Program nodes of the chess pipeline: replay server, feeders, learners, evaluators.

Each function is a node target ``fn(ctx, **kwargs)`` (``pipeline.program``);
kwargs are JSON data so the same node runs as a local process or a Ray actor.

* ``replay_server_node``: a Reverb server with the window table; it publishes
  ``replay.address`` (and ``replay.restored``: items restored, seconds Reverb
  took to load them, wall time), checkpoints its table soon after the first
  inserts, then at intervals doubling up to ``checkpoint_every_s``, and when
  stopped. A restarted server restores the latest checkpoint (a crash loses
  the inserts since then).
* ``feeder_node``: streams windows from the TFRecords into the table (one
  shard of the records per feeder worker).
* ``code_labelling_node``: the Beam labelling job between the stages (skipped
  when its output already holds codes from the same checkpoint step).
* ``learner_node``: one learner stage trained from Reverb batches, resuming from
  its own Orbax checkpoints.
* ``continuous_evaluator_node`` lives in ``evaluators.continuous``.

Feeders and learners follow a restarted server (``pipeline.replay.follow``): when
their server stops answering they look ``replay.address`` up again and go on
with the new server; a bounded feeder refills what a restored table lacks; a
learner waiting for the table logs its item counts (``replay.sample_timeout_s``,
``replay.wait_log_s`` in ``configs.data``); no server answering at the
registry's address for ``replay.connect_timeout_s`` ends the feeder or learner
with an error naming the node and the address. A stopped node (the program's stop,
SIGTERM) ends a learner's wait for a batch, and the learner saves a checkpoint.
"""

from __future__ import annotations

import logging
import socket
import threading
import time

import ml_collections

log = logging.getLogger(__name__)


def replay_key(replay: str) -> str:
    """Registry key under which the replay node ``replay`` publishes its address."""
    return f"{replay}.address"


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


def replay_server_node(
    ctx,
    checkpoint_dir: str,
    data: dict | None = None,
    port: int = 0,
    checkpoint_every_s: float = 60.0,
    first_checkpoint_s: float = 1.0,
) -> None:
    """Serves the window table until stopped, checkpointing it into ``checkpoint_dir``.

    A (re)started node restores the newest complete checkpoint in
    ``checkpoint_dir`` (Reverb loads the latest sub-folder holding a DONE file;
    the table comes back with the checkpointed items and table options).

    A checkpoint is written whenever items were inserted since the previous one
    and its interval has passed: the first interval is ``first_checkpoint_s``,
    each checkpoint doubles it, up to ``checkpoint_every_s``. A checkpoint
    writes the whole table, so the early ones, of a small table, are cheap; and
    a table filled within the first ``checkpoint_every_s`` is on disk long before
    that. A final checkpoint is written when the node is stopped.

    What a crash (SIGKILL, OOM, a lost host) loses: the inserts since the last
    completed checkpoint, i.e. at most the last ``checkpoint_every_s`` of
    inserts (during the initial fill only the last, shorter interval's: at a
    steady insert rate about half the items at worst), plus those inserted while
    a checkpoint was in flight (its folder has no DONE file and is ignored;
    Reverb deletes the previous checkpoint only after writing DONE).
    """
    import reverb

    from pipeline.replay import tables

    config = data_config(data)
    table = config.replay.table
    checkpointer = reverb.checkpointers.DefaultCheckpointer(checkpoint_dir)
    began = time.time()
    server = reverb.Server(
        [tables.make_window_table(config)], port=port or None, checkpointer=checkpointer
    )
    address = f"{socket.gethostname()}:{server.port}"
    client = reverb.Client(f"localhost:{server.port}")

    def inserts() -> int:  # inserts since the server started (restored items excluded)
        return client.server_info()[table].rate_limiter_info.insert_stats.completed

    size = client.server_info()[table].current_size
    log.info("replay server at %s, table %s restored with %d items", address, table, size)
    ctx.publish(replay_key(ctx.name), address)
    ctx.publish(f"{ctx.name}.restored_size", size)
    # when the table was back and how long Reverb took to load it (seconds; chaos runs)
    ctx.publish(
        f"{ctx.name}.restored",
        {"size": size, "restore_s": round(time.time() - began, 3), "time": time.time()},
    )
    checkpointed = inserts()  # what is in the table now is on disk already
    interval = min(first_checkpoint_s, checkpoint_every_s)
    try:
        while not ctx.sleep(interval):
            count = inserts()
            if count != checkpointed:
                log.info("checkpoint %s", client.checkpoint())
                checkpointed = count
                interval = min(2 * interval, checkpoint_every_s)
    finally:
        log.info("final checkpoint %s", client.checkpoint())
        server.stop()


def feeder_node(
    ctx,
    records: str,
    replay: str,
    worker_index: int = 0,
    num_workers: int = 1,
    data: dict | None = None,
    seed: int = 0,
    max_items: int | None = None,
) -> None:
    """Feeds windows of ``records`` (a glob) into the replay table until stopped.

    The feeder follows a restarted replay node to its new address; a bounded
    one (``max_items``) stays up after its pass and inserts again what a
    restored table lacks (``pipeline.replay.feeder.feed_windows``).
    """
    from pipeline.replay.feeder import feed_windows

    config = data_config(data)
    key = replay_key(replay)
    address = ctx.lookup(key)
    stop = threading.Event()

    def watch():
        while not ctx.sleep(0.5):
            pass
        stop.set()

    threading.Thread(target=watch, daemon=True).start()
    inserted = feed_windows(
        address,
        config.replay.table,
        records,
        config.windows.length,
        worker_index,
        num_workers,
        seed + 1000 * ctx.attempt,
        stop,
        max_items,
        lookup_address=lambda: ctx.lookup(key),
        keep_filled=max_items is not None,
        wait_log_s=config.replay.wait_log_s,
        connect_timeout_s=config.replay.connect_timeout_s,
        node=ctx.name,
    )
    log.info("feeder %d inserted %d items", worker_index, inserted)
    while max_items is not None and not ctx.sleep(1.0):
        pass  # a bounded feeder stays up (as a service) until the program stops


def close_when_stopped(ctx, iterator, poll_s: float = 0.25):
    """Closes ``iterator`` (a ``BatchIterator``) once the node should stop; returns it.

    A learner waiting for a batch (a Reverb sample, a table below its minimum
    size) then gets StopIteration, and its loop, which saw the SIGTERM, saves a
    checkpoint and stops (``learners.common.training``).
    """

    def watch():
        while not iterator.closed:
            if ctx.sleep(poll_s):
                iterator.close()
                return

    threading.Thread(target=watch, daemon=True, name=f"close-on-stop-{ctx.name}").start()
    return iterator


def reverb_iterator(ctx, replay: str, batch_size: int, data: dict | None = None):
    """The learners' data path: batches sampled from the table of replay node ``replay``.

    The iterator ends (StopIteration) when the node is stopped (``close_when_stopped``).
    """
    from pipeline.replay.iterators import ReverbBatchIterator

    config = data_config(data)
    key = replay_key(replay)
    iterator = ReverbBatchIterator(
        ctx.lookup(key),
        config.replay.table,
        batch_size,
        prefetch=config.batches.prefetch,
        sampler_threads=config.batches.sampler_threads,
        lookup_address=lambda: ctx.lookup(key),
        sample_timeout_s=config.replay.sample_timeout_s,
        wait_log_s=config.replay.wait_log_s,
        connect_timeout_s=config.replay.connect_timeout_s,
        node=ctx.name,
    )
    return close_when_stopped(ctx, iterator)


def transitions_from_windows(batch: dict) -> dict:
    """Replay windows [B, L, ...] -> state-VQVAE transitions (s_t, a_t, s_{t+1}).

    Every consecutive pair of real steps (policy_mask 1 at t and t+1) of a window
    is one transition, in the single-player view (s_{t+1} is the player's next
    position, after the opponent's reply). Output rows: B * (L - 1), with
    ``mask`` 0 for pairs that cross the end of the game.
    """
    import numpy as np

    obs, act, pm = batch["observation"], batch["action"], batch["policy_mask"]
    mask = (pm[:, :-1] * pm[:, 1:]).reshape(-1)
    return {
        "obs": obs[:, :-1].reshape(-1, obs.shape[-1]).astype(np.int32),
        "action": act[:, :-1].reshape(-1).astype(np.int32),
        "next_obs": obs[:, 1:].reshape(-1, obs.shape[-1]).astype(np.int32),
        "mask": mask.astype(np.float32),
    }


def state_vqvae_learner_node(
    ctx,
    workdir: str,
    replay: str,
    variant: str = "cpu_small",
    overrides: dict | None = None,
    data: dict | None = None,
    valid_records: str | None = None,
    num_steps: int | None = None,
) -> None:
    """Stage one: the state VQVAE trained from Reverb windows (resumes from workdir);
    the node's stop signal (or SIGTERM) saves a checkpoint and ends it."""
    from configs import state_vqvae as vq_configs
    from learners.common.loop import MappedIterator
    from learners.state_vqvae import data as vq_data
    from learners.state_vqvae.learner import StateVQVAELearner

    config = vq_configs.get_config(variant)
    if overrides:
        config.update_from_flattened_dict(_flatten(overrides))
    learner = StateVQVAELearner(config)
    dcfg = data_config(data)
    group = dcfg.replay.windows_per_item  # Reverb items hold this many windows
    wanted = max(1, config.batch_size // (dcfg.windows.length - 1))
    windows_per_batch = -(-wanted // group) * group

    def make_iterator(start_step):
        del start_step  # replay sampling is not step-indexed; resuming restores the state
        batches = reverb_iterator(ctx, replay, windows_per_batch, data)
        return MappedIterator(batches, transitions_from_windows)  # closing it closes Reverb's

    make_valid = None
    if valid_records:
        valid = vq_data.records_transitions(valid_records, config.data.valid_max_games or 300)
        make_valid = lambda: vq_data.sequential_batches(valid, 1024)  # noqa: E731
    learner.train(
        make_iterator,
        workdir,
        num_steps=num_steps,
        make_valid_batches=make_valid,
        log_fn=log.info,
        should_stop=ctx.should_stop,
    )


def code_labelling_node(
    ctx, checkpoint: str, records: list[str], output_dir: str, beam_args: list | None = None
) -> None:
    """Labels ``records`` with the state VQVAE at ``checkpoint`` into ``output_dir``."""
    from learners.state_vqvae.encoding import CodeLabeller
    from pipeline import label_codes

    source = CodeLabeller(checkpoint).load().source
    if label_codes.labelled_by(output_dir) == source:
        log.info("%s already labelled by %s; nothing to do", output_dir, source)
        return
    log.info("labelling %s with %s into %s", records, source, output_dir)
    label_codes.label(checkpoint, records, output_dir, overwrite=True, beam_args=beam_args or ())


def transition_learner_node(
    ctx,
    workdir: str,
    replay: str,
    config_name: str = "muzero_single_player_cpu_small",
    overrides: dict | None = None,
    data: dict | None = None,
    num_steps: int | None = None,
) -> None:
    """Stage two: a transition model (any planning path) trained from Reverb windows;
    the node's stop signal (or SIGTERM) saves a checkpoint and ends it."""
    from configs import transition as transition_configs
    from learners.transition.learner import TransitionLearner

    config = transition_configs.get_config(config_name)
    if overrides:
        config.update_from_flattened_dict(_flatten(overrides))
    learner = TransitionLearner(config)
    learner.train(
        lambda start: reverb_iterator(ctx, replay, config.batch_size, data),
        workdir,
        num_steps=num_steps,
        should_stop=ctx.should_stop,
    )
