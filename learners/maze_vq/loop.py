"""The hooks of the resumable loop shared by the maze state VQVAE and prior learners.

``learners.common.training.run_training`` (through ``LoopLearner.train``) with
the maze learners' ``loop_hooks``: restore the newest readable Orbax checkpoint
of ``workdir/checkpoints``, ask
``make_iterator(start_step)`` for data from that step on, checkpoint every
``checkpoint_every`` steps (and at the end), log ``train/`` scalars every
``log_every`` steps and ``valid/`` ones every ``eval_every`` steps to
``metrics.jsonl`` (+ TensorBoard), write ``config.json`` (the FULL config).

A learner provides: ``config`` (the stage block), ``full_config``,
``dummy_batch()``, ``init(batch)``, ``device_batch(batch, name)``, jitted
``train_step(state, batch) -> (state, metrics)``, ``evaluate(state, batches) ->
dict`` and ``describe(scalars) -> str``.
Metrics may hold ``counts`` float [M, K] and ``restarts`` int [M] (a quantiser):
they become ``usage_mean`` / ``usage_min`` (fraction of codes used over the last
``usage_window`` steps, mean / min over the M codebooks), ``perplexity_mean`` /
``perplexity_min`` / ``perplexity_max`` (last batch) and ``restarts`` (codes
restarted in the log interval, summed over codebooks).
"""

from __future__ import annotations

import numpy as np

from learners.common.training import interval_usage, timing_note


def codebook_summary(perplexity: np.ndarray, usage: np.ndarray) -> dict[str, float]:
    """Mean / min (/ max) over codebooks of perplexity [M] and usage fraction [M]."""
    return {
        "perplexity_mean": float(np.mean(perplexity)),
        "perplexity_min": float(np.min(perplexity)),
        "perplexity_max": float(np.max(perplexity)),
        "usage_mean": float(np.mean(usage)),
        "usage_min": float(np.min(usage)),
    }


def loop_hooks(learner) -> dict:
    """The maze learners' keyword arguments of ``run_training`` (``LoopLearner``)."""
    c = learner.config
    usage = interval_usage(c)

    def interval_scalars(metrics, sums):
        if "counts" not in sums:
            return {}
        usage.add(sums["counts"])
        out = codebook_summary(metrics["perplexity"], usage.fraction_used())
        out["restarts"] = float(np.sum(sums["restarts"]))
        return out

    return dict(
        sum_keys=("counts", "restarts"),
        interval_scalars=interval_scalars,
        format_log=lambda step, s, elapsed: (
            f"step {step} {learner.describe(s)} {timing_note(s, elapsed)}"
        ),
        format_eval=lambda step, v: f"valid step {step}: {learner.describe(v)}",
        samples_per_step=c.batch_size,
        config_snapshot=learner.full_config.to_dict(),
    )
