"""The resumable training loop shared by the maze state VQVAE and prior learners.

Same structure as ``learners.state_vqvae.learner.StateVQVAELearner.train``:
restore the latest Orbax checkpoint of ``workdir/checkpoints``, ask
``make_iterator(start_step)`` for data from that step on, checkpoint every
``checkpoint_every`` steps (and at the end), log ``train/`` scalars every
``log_every`` steps and ``valid/`` ones every ``eval_every`` steps to
``metrics.jsonl`` (+ TensorBoard), write ``config.json`` (the FULL config).

A learner provides: ``config`` (the stage block), ``full_config``, ``init(batch)``,
``device_batch(batch, name)``, jitted ``train_step(state, batch) -> (state,
metrics)``, ``evaluate(state, batches) -> dict`` and ``describe(scalars) -> str``.
Metrics may hold ``counts`` float [M, K] and ``restarts`` int [M] (a quantiser):
they become ``usage_mean`` / ``usage_min`` (fraction of codes used over the last
``usage_window`` steps, mean / min over the M codebooks), ``perplexity_mean`` /
``perplexity_min`` / ``perplexity_max`` (last batch) and ``restarts`` (codes
restarted in the log interval, summed over codebooks).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator, Mapping

import jax
import numpy as np

from learners.common.checkpointing import Checkpointer, write_json
from learners.common.loop import Prefetcher, StepTimer, WindowedUsage
from learners.common.summary import SummaryWriter


def codebook_summary(perplexity: np.ndarray, usage: np.ndarray) -> dict[str, float]:
    """Mean / min (/ max) over codebooks of perplexity [M] and usage fraction [M]."""
    return {
        "perplexity_mean": float(np.mean(perplexity)),
        "perplexity_min": float(np.min(perplexity)),
        "perplexity_max": float(np.max(perplexity)),
        "usage_mean": float(np.mean(usage)),
        "usage_min": float(np.min(usage)),
    }


def train_loop(
    learner,
    make_iterator: Callable[[int], Iterator[Mapping[str, np.ndarray]]],
    workdir: str | None,
    num_steps: int | None = None,
    make_valid_batches: Callable[[], Iterable[Mapping[str, np.ndarray]]] | None = None,
    log_fn: Callable[[str], None] | None = print,
):
    """Trains ``learner`` up to ``num_steps`` (default ``config.num_steps``); returns the state."""
    c = learner.config
    num_steps = c.num_steps if num_steps is None else num_steps
    ckpt = writer = None
    if workdir:
        ckpt = Checkpointer(f"{workdir}/checkpoints", c.checkpoint_every, c.keep_checkpoints)
        writer = SummaryWriter(workdir, tensorboard=c.tensorboard)
        write_json(f"{workdir}/config.json", learner.full_config.to_dict())
    start = ckpt.latest_step() if ckpt is not None else None
    start = 0 if start is None else int(start)
    iterator = make_iterator(start)
    if c.get("prefetch", 0):
        iterator = Prefetcher(iterator, c.prefetch)
    timer = StepTimer()
    batch = timer.timed_next(iterator)
    state = learner.init(batch)
    if ckpt is not None and start > 0:
        state = ckpt.restore(state, start)
        if log_fn:
            log_fn(f"resumed from step {start}")
    usage = WindowedUsage(max(1, c.get("usage_window", 1) // max(1, c.log_every)))
    acc_counts = acc_restarts = None
    step = int(state.step)
    t_log = time.time()
    while step < num_steps:
        if batch is None:
            batch = timer.timed_next(iterator)
        state, metrics = learner.train_step(state, learner.device_batch(batch))
        batch = None
        step += 1
        timer.step_done()
        if "counts" in metrics:
            counts, r = metrics["counts"], metrics["restarts"]
            acc_counts = counts if acc_counts is None else acc_counts + counts
            acc_restarts = r if acc_restarts is None else acc_restarts + r
        if step % c.log_every == 0 or step == num_steps:
            m = jax.device_get(metrics)
            scalars = {k: float(v) for k, v in m.items() if np.ndim(v) == 0}
            if acc_counts is not None:
                usage.add(jax.device_get(acc_counts))
                scalars.update(codebook_summary(m["perplexity"], usage.fraction_used()))
                scalars["restarts"] = float(np.sum(jax.device_get(acc_restarts)))
                acc_counts = acc_restarts = None
            timing = timer.summary()
            scalars.update(timing)
            scalars["samples_per_sec"] = timing["steps_per_sec"] * c.batch_size
            timer.reset()
            if writer is not None:
                writer.scalars(step, scalars, prefix="train/")
            if log_fn:
                log_fn(
                    f"step {step} {learner.describe(scalars)} "
                    f"steps/s {timing['steps_per_sec']:.2f} "
                    f"wait {timing['data_wait_fraction']:.3f} ({time.time() - t_log:.0f}s)"
                )
            t_log = time.time()
        if make_valid_batches is not None and (step % c.eval_every == 0 or step == num_steps):
            t0 = time.perf_counter()
            v = learner.evaluate(state, make_valid_batches())
            if writer is not None:
                writer.scalars(step, v, prefix="valid/")
            if log_fn:
                log_fn(f"valid step {step}: {learner.describe(v)}")
            timer.exclude(time.perf_counter() - t0)
        if ckpt is not None:
            ckpt.maybe_save(step, state)
    if ckpt is not None:
        ckpt.save(step, state)
        ckpt.close()
    if writer is not None:
        writer.close()
    if isinstance(iterator, Prefetcher):
        iterator.close()
    return state


def weighted_means(step_fn, state, batches, prepare) -> tuple[dict[str, float], object]:
    """Sample-weighted means of ``step_fn(state, prepare(batch)) -> (metrics, n, extra)``
    over ``batches``; ``extra`` (e.g. code counts) is summed. Returns (means + num_samples, extra)."""
    totals: dict[str, float] = {}
    n, extra = 0.0, None
    for batch in batches:
        m, w, e = jax.device_get(step_fn(state, prepare(batch)))
        for k, v in m.items():
            totals[k] = totals.get(k, 0.0) + float(v) * float(w)
        n += float(w)
        extra = e if extra is None else extra + e
    out = {k: v / max(n, 1.0) for k, v in totals.items()}
    out["num_samples"] = n
    return out, extra
