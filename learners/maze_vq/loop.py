"""The resumable training loop shared by the maze state VQVAE and prior learners.

``learners.common.training.run_training`` with the maze learners' hooks:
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

from collections.abc import Callable, Iterable, Iterator, Mapping

import jax
import numpy as np

from learners.common.training import interval_usage, run_training, timing_note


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
    usage = interval_usage(c)

    def interval_scalars(metrics, sums):
        if "counts" not in sums:
            return {}
        usage.add(sums["counts"])
        out = codebook_summary(metrics["perplexity"], usage.fraction_used())
        out["restarts"] = float(np.sum(sums["restarts"]))
        return out

    return run_training(
        c,
        learner.init,
        learner.train_step,
        make_iterator,
        workdir,
        num_steps,
        make_valid_batches,
        log_fn,
        prepare=learner.device_batch,
        sum_keys=("counts", "restarts"),
        interval_scalars=interval_scalars,
        format_log=lambda step, s, elapsed: (
            f"step {step} {learner.describe(s)} {timing_note(s, elapsed)}"
        ),
        evaluate=learner.evaluate,
        format_eval=lambda step, v: f"valid step {step}: {learner.describe(v)}",
        samples_per_step=c.batch_size,
        config_snapshot=learner.full_config.to_dict(),
    )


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
