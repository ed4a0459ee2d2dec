"""MBRE of the configured samplers on the test episodes.

    python -m evaluators.mbre --config configs/mbre.py:cpu_small --out DIR \
        [--set episodes='EPISODES/*.npz' --set 'samplers=["repeat_last"]' ...]

Writes ``DIR/mbre.json``::

    {config, normalisation, models: {NAME: {k, t0, t_max, T, cumulative: {mean,
     stderr}, target: {mean, stderr}, episodes, deterministic, sampled_frames,
     sample_seconds, frames_per_second[, reconstruction: {KIND: {mse, psnr_db,
     psnr_of_mean_mse_db, frames}}]}}}

``reconstruction`` (config ``reconstruction``, default on) scores the trained models
on the whole test episodes seen (``evaluators.mbre.reconstruction``: the VQ model's
frame-VQVAE and state-VQVAE posterior reconstructions, the GECO posterior, the
LSTM's teacher-forced predictions), the paper's reconstruction axis beside MBRE.

and ``DIR/mbre.png`` (cumulative and target-frame panels), ``DIR/rollouts.png``
(ground truth of the first episode over each model's rollouts from its prefix),
and, with ``tensorboard`` set, ``DIR/tensorboard/`` (final MBRE per model and the
rollout strip as an image, at step ``step``).
Bad inputs exit with a message naming the input. Besides the reference samplers,
the specs ``maze_vq,run=DIR,frame_vqvae=DIR,...`` and ``maze_baseline,run=DIR,...``
load trained models (``evaluators.mbre.model_samplers``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from configs.loading import apply_overrides, load_config
from evaluators import mbre
from evaluators.mbre import (
    model_samplers,  # noqa: F401  (registers maze_vq, maze_baseline)
    plots,
    reconstruction,
    samplers,
)
from learners.common.summary import SummaryWriter

NORMALISATION = (
    "per-frame error = sum over pixels and channels of (s - G)^2 on [0, 1] pixels / (H*W*C); "
    "cumulative[T] = min over k of sum_{t=t0}^{T} error(t); target[T] = min over k of "
    "error(T); min over k per T and per curve; mean and standard error over episodes"
)


def _write_tensorboard(config, out: str, results: dict, strip: np.ndarray) -> None:
    """Final MBRE per model (scalars) and the rollout strip (image) under ``out/tensorboard``
    at step ``config.step`` (e.g. the evaluated checkpoint's step, for dashboards)."""
    if not config.tensorboard:
        return
    writer = SummaryWriter(os.path.join(out, "tensorboard"), tensorboard=True)
    try:
        scalars, used = {}, set()
        for name, r in results.items():
            tag = samplers.short_name(name)
            tag = tag if tag not in used else f"{tag}-{len(used)}"
            used.add(tag)
            scalars[f"mbre/{tag}/cumulative"] = r["cumulative"]["mean"][-1]
            scalars[f"mbre/{tag}/target"] = r["target"]["mean"][-1]
            scalars[f"mbre/{tag}/frames_per_second"] = r["frames_per_second"]
            for kind, q in r.get("reconstruction", {}).items():
                scalars[f"mbre/{tag}/reconstruction_psnr/{kind}"] = q["psnr_db"]
        writer.scalars(int(config.step), scalars)
        writer.images(int(config.step), {"mbre/rollouts": strip})
    finally:
        writer.close()


def run(config, out: str, log_fn=print) -> dict:
    """Evaluates, writes mbre.json / mbre.png / rollouts.png under ``out``; returns the JSON."""
    episodes = mbre.load_episodes(config.episodes, config.max_episodes)
    mbre.check_inputs(episodes, config.t0, config.t_max, config.k)
    models = [samplers.make_sampler(spec, episodes) for spec in config.samplers]
    log_fn(f"{len(episodes)} episodes from {config.episodes}; samplers {list(config.samplers)}")
    results = mbre.evaluate(
        models,
        episodes,
        config.t0,
        config.t_max,
        config.k,
        np.random.default_rng(config.seed),
        chunk=config.sample_chunk,
    )
    if config.reconstruction:
        scored = reconstruction.evaluate(
            models, episodes, config.t_max, np.random.default_rng([config.seed, 1])
        )
        for name, kinds in scored.items():
            results[name]["reconstruction"] = kinds
    os.makedirs(out, exist_ok=True)
    summary = {"config": config.to_dict(), "normalisation": NORMALISATION, "models": results}
    with open(os.path.join(out, "mbre.json"), "w") as f:
        json.dump(summary, f, indent=1)
    plots.plot_mbre(results, os.path.join(out, "mbre.png"), log_y=config.log_y)
    truth = np.asarray(episodes[0]["frames"])[: config.t_max]
    rows, labels = [], ["ground truth"]
    for i, model in enumerate(models):
        samples = mbre.rollouts(
            model, episodes[0], config.t0, config.t_max, config.rollout_samples, config.seed + i
        )
        rows.extend(samples)
        labels.extend(f"{samplers.short_name(model.name)} #{j}" for j in range(len(samples)))
    strip, columns = plots.rollout_strip(truth, rows, config.t0, config.rollout_every)
    plots.save_strip(strip, labels, columns, os.path.join(out, "rollouts.png"))
    _write_tensorboard(config, out, results, strip)
    for name, r in results.items():
        log_fn(
            f"{name}: k={r['k']} cumulative MBRE at T={config.t_max - 1} "
            f"{r['cumulative']['mean'][-1]:.4g}, target {r['target']['mean'][-1]:.4g}"
        )
        for kind, q in r.get("reconstruction", {}).items():
            log_fn(f"{name}: reconstruction {kind} {q['psnr_db']:.2f} dB (mse {q['mse']:.4g})")
    return summary


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m evaluators.mbre", description=__doc__)
    p.add_argument("--config", required=True, help="configs/mbre.py:VARIANT")
    p.add_argument("--out", required=True)
    p.add_argument("--set", action="append", default=[], help="key=value (JSON values)")
    args = p.parse_args(argv)
    try:
        config = load_config(args.config)
        apply_overrides(config, args.set)
        run(config, args.out)
    except (ValueError, FileNotFoundError) as e:
        sys.exit(f"mbre: {e}")
    print(f"wrote {os.path.join(args.out, 'mbre.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
