"""The resumable training loop shared by the learners (generic).

``run_training`` is the skeleton every learner used to repeat (``train_learner``
runs it with a learner's interface, ``learners.common.interface``):

1. With a ``workdir``: a ``Checkpointer`` on ``workdir/checkpoints``, a
   ``SummaryWriter`` on ``workdir`` (``metrics.jsonl`` + TensorBoard) and a
   ``config.json`` snapshot. Without one: no checkpoints, logs or snapshot.
2. ``init(dummy_batch)`` builds a fresh state (the learner's ``dummy_batch()``
   fixes shapes); the newest readable checkpoint is restored into it (an
   unreadable newer step, truncated or corrupt, is named in the log, moved to
   ``workdir/unreadable_checkpoints`` and the previous step restored), or
   (fresh run) ``on_fresh_start(state)`` may replace it (e.g. a warm start).
3. ``make_iterator(start)``, ``start`` the restored step (0 if none), yields the
   batches from that step on, optionally through a ``Prefetcher``; it is the
   only iterator the loop asks for, and it is closed at the end.
4. Per step: ``state, metrics = train_step(state, prepare(batch))``; metrics
   named in ``sum_keys`` are summed (on device) over the log interval.
5. Every ``log_every`` steps and at the last step: the ``train/`` scalars are
   the scalar entries of the last step's metrics, updated with
   ``interval_scalars(metrics, sums)``, then ``steps_per_sec``,
   ``data_wait_fraction`` (``StepTimer``) and ``samples_per_sec`` (when
   ``samples_per_step`` is given); written to the summary writer and logged
   as ``format_log(step, scalars, seconds_since_last_log)``.
6. Every ``eval_every`` steps and at the last step (when
   ``make_valid_batches`` is given): ``valid/`` scalars
   ``evaluate(state, make_valid_batches())``, logged as
   ``format_eval(step, scalars)``; evaluation time is kept out of steps/s.
7. ``ckpt.maybe_save(step, state)`` (every ``checkpoint_every`` steps); at the
   end a final save (unless that step is saved already), then everything is
   closed and the final state returned.
8. The loop also ends early, after a final save, when ``should_stop()`` says so
   (a program node's stop signal), when SIGTERM arrives (main thread only; a
   wait for a batch ends when the data source then ends, e.g. one that watches
   ``budget.sigterm_received()``) or when
   ``config.max_train_seconds`` > 0 and the run has used that many seconds of
   ``config.budget_clock`` ("wall" or "process" CPU seconds), counted across
   resumes in ``workdir/budget.json`` (``learners.common.budget``).

A run stopped after any step and restarted continues from its latest checkpoint
with the same state, so if ``train_step`` is a pure function of (state, batch)
and the batches depend only on the step, a resumed run equals an uninterrupted
one. The loop keeps no state of its own across a restart (the per-interval sums
and the caller's windows start afresh).

Config fields read (every learner config defines them): ``num_steps`` (unless
``num_steps`` is passed), ``log_every``, ``eval_every``, ``checkpoint_every``,
``keep_checkpoints``, ``tensorboard`` (only with a ``workdir``), ``prefetch`` (0:
no prefetching), ``max_train_seconds`` (0: no budget) and ``budget_clock`` (read
only with a budget and a ``workdir``), ``peak_flops`` (only with
``flops_per_step``); ``interval_usage`` reads ``usage_window``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from typing import Any

import jax
import numpy as np

from learners.common.budget import StopOnSigterm, TrainingBudget
from learners.common.loop import Prefetcher, StepTimer, WindowedUsage, close_iterator
from learners.common.summary import SummaryWriter
from runstore.checkpoints import Checkpointer, write_json

Batch = Mapping[str, Any]
Metrics = Mapping[str, Any]
TIMING_KEYS = (
    "steps_per_sec",
    "data_wait_fraction",
    "samples_per_sec",
    "flops_per_sec",
    "flop_utilisation",
    "budget_seconds",
)


def timing_note(scalars: Mapping[str, float], elapsed: float) -> str:
    """``steps/s S wait W (Ns)``: the timing tail of the learners' log lines."""
    return (
        f"steps/s {scalars['steps_per_sec']:.2f} "
        f"wait {scalars['data_wait_fraction']:.3f} ({elapsed:.0f}s)"
    )


def describe_scalars(scalars: Mapping[str, float]) -> str:
    """``name value`` pairs (4 significant digits) of the non-timing scalars."""
    return " ".join(f"{k} {v:.4g}" for k, v in scalars.items() if k not in TIMING_KEYS)


def default_log_line(step: int, scalars: Mapping[str, float], elapsed: float) -> str:
    return f"step {step} {describe_scalars(scalars)} {timing_note(scalars, elapsed)}"


def default_eval_line(step: int, scalars: Mapping[str, float]) -> str:
    return f"valid step {step}: {describe_scalars(scalars)}"


def interval_usage(config) -> WindowedUsage:
    """Code-usage window of ``config.usage_window`` steps counted in log intervals of
    ``config.log_every`` steps (one ``add`` per log line)."""
    return WindowedUsage(max(1, config.usage_window // max(1, config.log_every)))


def run_training(
    config,
    init: Callable[[Batch], Any],
    train_step: Callable[[Any, Any], tuple[Any, Metrics]],
    make_iterator: Callable[[int], Iterator[Batch]],
    workdir: str | None,
    num_steps: int | None = None,
    make_valid_batches: Callable[[], Iterable[Batch]] | None = None,
    log_fn: Callable[[str], None] | None = print,
    *,
    evaluate: Callable[[Any, Iterable[Batch]], Mapping[str, float]] | None = None,
    prepare: Callable[[Batch], Any] | None = None,
    sum_keys: Sequence[str] = (),
    interval_scalars: Callable[[Metrics, Metrics], Mapping[str, float]] | None = None,
    format_log: Callable[[int, Mapping[str, float], float], str] | None = default_log_line,
    format_eval: Callable[[int, Mapping[str, float]], str] | None = default_eval_line,
    on_fresh_start: Callable[[Any], Any] | None = None,
    samples_per_step: int | None = None,
    flops_per_step: float | None = None,
    config_snapshot: Mapping[str, Any] | None = None,
    dummy_batch: Batch | None,
    should_stop: Callable[[], bool] | None = None,
    record_budget: bool = False,
    samples_name: str = "samples",
    prefetch: int | None = None,
    tensorboard: bool | None = None,
):
    """Trains from the newest readable checkpoint of ``workdir`` up to ``num_steps``; returns
    the state.

    Args:
      config: a ConfigDict with the fields listed in the module docstring.
      init: host batch -> fresh state (the batch only fixes shapes). The state
        must have an integer ``step`` (optimiser steps taken).
      train_step: jitted ``(state, prepare(batch)) -> (state, metrics)``; metrics
        is a dict of arrays (scalars are logged as they are, the rest only
        through ``sum_keys`` / ``interval_scalars``).
      make_iterator: ``start_step -> iterator of host batches`` from that step on.
      workdir: checkpoints, ``config.json`` and logs; None disables all three.
      num_steps: total steps (default ``config.num_steps``); a resumed run trains
        only the remaining ones.
      make_valid_batches: returns one pass of validation batches; None: no
        validation.
      log_fn: where log lines go (None: silent; the formatters are not called).
      evaluate: ``(state, make_valid_batches()) -> valid/ scalars`` (required
        with ``make_valid_batches``).
      prepare: host batch -> device batch (input checks, dtypes); default identity.
      sum_keys: metrics summed over each log interval (those present in the
        step's metrics), e.g. code counts and restart counters.
      interval_scalars: ``(last metrics, interval sums) -> extra scalars`` (host
        numpy), merged into the scalar metrics at each log step (a key already
        there is overwritten in place). Codebook usage windows, restart totals...
      format_log: ``(step, train scalars, seconds since the previous log line)
        -> log line``; see ``timing_note``.
      format_eval: ``(step, valid scalars) -> log line``.
      on_fresh_start: ``state -> state`` when no checkpoint was restored (e.g. a
        warm start from another run).
      samples_per_step: batch size; adds ``samples_per_sec`` when given.
      flops_per_step: FLOPs of one train step; adds ``flops_per_sec`` and, with
        ``config.peak_flops``, ``flop_utilisation`` (fraction of that peak).
      config_snapshot: what ``config.json`` holds (default ``config.to_dict()``).
      dummy_batch: what ``init`` builds the state from (``learner.dummy_batch()``),
        before any data is asked for.
      should_stop: polled after every step (e.g. a program node's stop signal):
        True saves and stops, as SIGTERM does.
      record_budget: keep ``budget.json`` and ``budget_seconds`` even without a
        ``max_train_seconds`` limit.
      samples_name: ``samples_per_step`` gives ``<samples_name>_per_sec``.
      prefetch, tensorboard: override ``config.prefetch`` / ``config.tensorboard``.
    """
    if make_valid_batches is not None and evaluate is None:
        raise ValueError("make_valid_batches without an evaluate hook")
    c = config
    num_steps = c.num_steps if num_steps is None else num_steps
    prepare = prepare or (lambda batch: batch)
    prefetch = c.prefetch if prefetch is None else prefetch
    ckpt = writer = None
    if workdir:
        ckpt = Checkpointer(f"{workdir}/checkpoints", c.checkpoint_every, c.keep_checkpoints)
        writer = SummaryWriter(
            workdir, tensorboard=c.tensorboard if tensorboard is None else tensorboard
        )
        snapshot = c.to_dict() if config_snapshot is None else config_snapshot
        write_json(f"{workdir}/config.json", snapshot)
    iterator = None
    stop = StopOnSigterm()  # before any data thread starts

    def stop_reason() -> str | None:
        if stop.requested:
            return "SIGTERM"
        if should_stop is not None and should_stop():
            return "stop requested"
        return None

    try:
        state = init(dummy_batch)
        if ckpt is not None and ckpt.latest_step() is not None:
            state, start = ckpt.restore_newest(
                lambda s: ckpt.restore(state, s), log_fn=log_fn, set_aside=True
            )
            if log_fn:
                log_fn(f"resumed from step {start}")
        elif on_fresh_start is not None:
            state = on_fresh_start(state)
        step = int(state.step)
        iterator = make_iterator(step)
        if prefetch:
            iterator = Prefetcher(iterator, prefetch)
        timer = StepTimer()
        sums: dict[str, Any] = {}
        max_seconds = float(c.max_train_seconds or 0.0)
        budget = None
        if workdir and (max_seconds > 0 or record_budget):
            budget = TrainingBudget(workdir, c.budget_clock, step)
        t_log = time.time()
        while step < num_steps:
            try:
                batch = timer.timed_next(iterator)
            except StopIteration:
                reason = stop_reason()
                if reason is None:  # data ran out: the caller's error
                    raise
                if log_fn:  # the data source ended its wait on a stop
                    log_fn(f"{reason} while waiting for a batch: saving step {step}")
                break
            state, metrics = train_step(state, prepare(batch))
            batch = None
            step += 1
            timer.step_done()
            for k in sum_keys:
                if k in metrics:
                    sums[k] = metrics[k] if k not in sums else sums[k] + metrics[k]
            if step % c.log_every == 0 or step == num_steps:
                m = jax.device_get(metrics)
                scalars = {k: float(v) for k, v in m.items() if np.ndim(v) == 0}
                if interval_scalars is not None:
                    scalars.update(interval_scalars(m, jax.device_get(sums)))
                sums = {}
                timing = timer.summary()
                scalars.update(timing)
                if samples_per_step is not None:
                    scalars[f"{samples_name}_per_sec"] = timing["steps_per_sec"] * samples_per_step
                if flops_per_step:
                    scalars["flops_per_sec"] = timing["steps_per_sec"] * flops_per_step
                    if c.peak_flops:
                        scalars["flop_utilisation"] = scalars["flops_per_sec"] / c.peak_flops
                if budget is not None:
                    scalars["budget_seconds"] = budget.used()
                timer.reset()
                if writer is not None:
                    writer.scalars(step, scalars, prefix="train/")
                if log_fn and format_log is not None:
                    log_fn(format_log(step, scalars, time.time() - t_log))
                t_log = time.time()
            if make_valid_batches is not None and (step % c.eval_every == 0 or step == num_steps):
                t0 = time.perf_counter()
                v = evaluate(state, make_valid_batches())
                if writer is not None:
                    writer.scalars(step, v, prefix="valid/")
                if log_fn and format_eval is not None:
                    log_fn(format_eval(step, v))
                timer.exclude(time.perf_counter() - t0)  # keep eval out of steps/s
            if ckpt is not None and ckpt.maybe_save(step, state) and budget is not None:
                budget.record(step)
            if max_seconds > 0 and budget is not None and budget.used() > max_seconds:
                if log_fn:
                    log_fn(
                        f"{budget.clock_name} budget of {max_seconds:.0f}s reached at step {step}"
                    )
                break
            reason = stop_reason()
            if reason is not None:
                if log_fn:
                    log_fn(f"{reason}: saving step {step} and stopping")
                break
        if ckpt is not None:
            ckpt.save(step, state)
            if budget is not None:
                budget.record(step)
    finally:
        stop.restore()
        if ckpt is not None:
            ckpt.close()
        if writer is not None:
            writer.close()
        close_iterator(iterator)
    return state


def train_learner(
    learner,
    make_iterator: Callable[[int], Iterator[Batch]],
    workdir: str | None,
    num_steps: int | None = None,
    make_valid_batches: Callable[[], Iterable[Batch]] | None = None,
    log_fn: Callable[[str], None] | None = print,
    **hooks,
):
    """``run_training`` of a learner (``learners.common.interface``): its ``config``,
    ``init``, ``train_step``, ``device_batch`` (prepare), ``evaluate`` and
    ``dummy_batch()``; ``hooks`` are the other keyword arguments of ``run_training``."""
    return run_training(
        learner.config,
        learner.init,
        learner.train_step,
        make_iterator,
        workdir,
        num_steps,
        make_valid_batches,
        log_fn,
        prepare=learner.device_batch,
        evaluate=learner.evaluate,
        dummy_batch=learner.dummy_batch(),
        **hooks,
    )
