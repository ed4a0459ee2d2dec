"""Mean Best Reconstruction Error of maze video models (Ozair et al. 2021, Sec. 6).

    python -m evaluators.mbre --config configs/mbre.py:cpu_small --out DIR [--set key=value]

Every sampler (``evaluators.mbre.samplers``) continues the first ``t0`` frames of
every test episode (``envs.maze.episode_files`` npz files) k times under the
episode's actions up to ``t_max`` frames; ``metrics`` turns the errors into the
cumulative and the target-frame MBRE curves over T = t0 .. t_max - 1 (per-pixel-
channel MSE on [0, 1] pixels, min over the k samples for each T separately),
averaged over episodes with standard errors. ``evaluate`` is the library entry.

An episode with fewer than ``t_max`` steps (``len(actions) < t_max``, i.e. fewer
than t_max + 1 frames) is refused: frames 0 .. t_max - 1 are scored and
``actions[:t_max]`` are passed to the sampler.
"""

from __future__ import annotations

import glob
import time
from collections.abc import Mapping, Sequence

import numpy as np

from envs.maze import episode_files
from evaluators.mbre import metrics
from evaluators.mbre.samplers import Sampler


def load_episodes(pattern: str, max_episodes: int = 0) -> list[dict]:
    """Sorted episode files matching ``pattern`` (first ``max_episodes``; 0: all).

    Each dict has the contract keys of ``episode_files`` plus ``path``. Raises
    ``FileNotFoundError`` naming the pattern when nothing matches.
    """
    paths = sorted(glob.glob(pattern))
    if not pattern or not paths:
        raise FileNotFoundError(f"episodes {pattern!r}: no episode files match")
    if max_episodes:
        paths = paths[:max_episodes]
    return [{**episode_files.load_episode(p), "path": p} for p in paths]


def check_inputs(episodes: Sequence[Mapping], t0: int, t_max: int, k: int) -> None:
    """ValueError naming the bad input (t0/t_max/k, or the short episode)."""
    if not 1 <= t0 < t_max:
        raise ValueError(f"t0={t0}, t_max={t_max}: need 1 <= t0 < t_max")
    if k < 1:
        raise ValueError(f"k={k} must be >= 1")
    if not episodes:
        raise ValueError("no test episodes")
    for i, e in enumerate(episodes):
        steps = len(e["actions"])
        if steps < t_max or len(e["frames"]) < t_max:
            raise ValueError(
                f"episode {e.get('path', i)!r} has {steps} steps, shorter than t_max={t_max}"
            )


def episode_errors(
    sampler: Sampler,
    episode: Mapping,
    t0: int,
    t_max: int,
    k: int,
    seed: int,
    chunk: int = 64,
) -> tuple[np.ndarray, float]:
    """Per-frame errors [k, t_max] of ``k`` samples of one episode, and sampling seconds.

    Samples are drawn ``chunk`` at a time, chunk c with ``default_rng([seed, c])``,
    so a larger k with the same seed and chunk extends the same draws.
    """
    truth = np.asarray(episode["frames"])[:t_max]
    actions = np.asarray(episode["actions"])[:t_max]
    errors, seconds = [], 0.0
    for c, start in enumerate(range(0, k, chunk)):
        n = min(chunk, k - start)
        tic = time.perf_counter()
        samples = np.asarray(
            sampler.sample(truth[:t0], actions, n, t_max, np.random.default_rng([seed, c]))
        )
        seconds += time.perf_counter() - tic
        if samples.shape != (n, *truth.shape):
            raise ValueError(
                f"sampler {sampler.name!r} returned {samples.shape}, expected {(n, *truth.shape)}"
            )
        errors.append(metrics.squared_errors(samples, truth))
    return np.concatenate(errors), seconds


def model_k(sampler: Sampler, k: int) -> int:
    """The k a sampler is evaluated with: 1 if deterministic, else its own or ``k``."""
    if sampler.deterministic:
        return 1
    return int(sampler.num_samples or k)


def evaluate(
    samplers: Sequence[Sampler],
    episodes: Sequence[Mapping],
    t0: int,
    t_max: int,
    k: int,
    rng: np.random.Generator,
    chunk: int = 64,
) -> dict[str, dict]:
    """MBRE of every sampler on every episode.

    Returns ``{sampler.name: {k, t0, t_max, T, cumulative: {mean, stderr},
    target: {mean, stderr}, final_per_episode: {cumulative, target}, episodes,
    sampled_frames, sample_seconds, frames_per_second, deterministic}}`` with curves
    as float lists over T = t0 .. t_max - 1 and each episode's values at
    T = t_max - 1 in episode order (for paired comparisons of models).
    ``frames_per_second`` counts predicted frames
    (k * (t_max - t0) per episode) over the time spent in ``sampler.sample``
    (None if that time rounds to 0).
    """
    check_inputs(episodes, t0, t_max, k)
    names = [s.name for s in samplers]
    if len(set(names)) != len(names):
        raise ValueError(f"sampler names must be unique, got {names}")
    seeds = rng.integers(0, 2**63 - 1, size=len(episodes))
    out = {}
    for sampler in samplers:
        kk = model_k(sampler, k)
        curves, seconds = [], 0.0
        for seed, episode in zip(seeds, episodes, strict=True):
            errors, s = episode_errors(sampler, episode, t0, t_max, kk, int(seed), chunk)
            curves.append(metrics.mbre_curves(errors, t0))
            seconds += s
        agg = metrics.aggregate(curves)
        frames = kk * (t_max - t0) * len(episodes)
        out[sampler.name] = {
            "k": kk,
            "t0": t0,
            "t_max": t_max,
            "T": list(range(t0, t_max)),
            **{c: {m: v.tolist() for m, v in agg[c].items()} for c in ("cumulative", "target")},
            "final_per_episode": {
                c: [float(curve[c][-1]) for curve in curves] for c in ("cumulative", "target")
            },
            "episodes": len(episodes),
            "deterministic": bool(sampler.deterministic),
            "sampled_frames": frames,
            "sample_seconds": seconds,
            "frames_per_second": frames / seconds if seconds > 0 else None,
        }
    return out


def rollouts(
    sampler: Sampler, episode: Mapping, t0: int, t_max: int, n: int, seed: int
) -> np.ndarray:
    """``n`` sampled rollouts (1 if deterministic) of one episode, uint8 [n, t_max, H, W, 3]."""
    truth = np.asarray(episode["frames"])[:t_max]
    n = 1 if sampler.deterministic else n
    samples = np.asarray(
        sampler.sample(
            truth[:t0],
            np.asarray(episode["actions"])[:t_max],
            n,
            t_max,
            np.random.default_rng(seed),
        )
    )
    if samples.dtype != np.uint8:
        samples = np.round(np.clip(samples, 0.0, 1.0) * 255.0).astype(np.uint8)
    return samples
