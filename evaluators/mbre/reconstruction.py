"""Reconstruction quality of the maze models on the test episodes (the paper's other axis).

MBRE scores what a model imagines; this scores what it can represent when it sees
the whole episode. A sampler that implements

    reconstruct(frames uint8 [T, S, S, 3], actions int [T], rng) -> {kind: Reconstruction}

is scored on frames ``first .. T - 1`` of every episode (T = ``t_max``):

* ``maze_vq``: ``frame_vqvae`` (frame codes decoded: the frame VQVAE alone) and
  ``state_vqvae_posterior`` (frame codes -> state-VQVAE encoder -> quantised latents
  -> decoder -> argmax frame codes -> pixels: the VQ model's reconstruction);
* GECO VAE: ``posterior`` (teacher-forced posterior pass, z ~ q);
* LSTM: ``teacher_forced`` (next-frame predictions from the true frames; frame 0 is
  not predicted, so ``first = 1``).

Per-frame error as everywhere in this package (per-pixel-channel MSE on [0, 1]
pixels); reported as the mean MSE, the mean of per-frame PSNRs (dB, the learners'
``psnr``) and the PSNR of the mean MSE, over all scored frames of all episodes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np

from evaluators.mbre import metrics

MIN_MSE = 1e-10  # PSNR cap: 100 dB at peak 1 (as ``networks.frame_vqvae.psnr``)


class Reconstruction(NamedTuple):
    """frames uint8 or float [T, S, S, 3]; frames ``first ..`` are the model's output."""

    frames: np.ndarray
    first: int = 0


def frame_mse(recon: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """float64 [T] per-frame MSE of recon vs truth, both [T, S, S, 3] (uint8 or [0, 1] floats)."""
    recon, truth = np.asarray(recon), np.asarray(truth)
    if recon.shape != truth.shape:
        raise ValueError(f"reconstruction shape {recon.shape} != frames {truth.shape}")
    return metrics.squared_errors(recon[None], truth)[0]


def psnr(mse: np.ndarray) -> np.ndarray:
    """dB at peak 1, ``10 log10(1 / mse)``, mse floored at ``MIN_MSE``."""
    return 10.0 * np.log10(1.0 / np.maximum(np.asarray(mse, np.float64), MIN_MSE))


def summarise(errors: Sequence[np.ndarray]) -> dict:
    """{mse, psnr_db (mean of per-frame PSNRs), psnr_of_mean_mse_db, frames} of per-frame MSEs."""
    e = np.concatenate([np.asarray(x, np.float64) for x in errors])
    return {
        "mse": float(e.mean()),
        "psnr_db": float(psnr(e).mean()),
        "psnr_of_mean_mse_db": float(psnr(e.mean())),
        "frames": int(e.size),
    }


def evaluate(
    samplers: Sequence, episodes: Sequence[Mapping], t_max: int, rng: np.random.Generator
) -> dict[str, dict[str, dict]]:
    """``{sampler.name: {kind: summarise(...)}}`` for the samplers with ``reconstruct``
    (the others are left out), over frames 0 .. t_max - 1 of every episode."""
    out = {}
    for sampler in samplers:
        if not callable(getattr(sampler, "reconstruct", None)):
            continue
        per_kind: dict[str, list[np.ndarray]] = {}
        for episode in episodes:
            truth = np.asarray(episode["frames"])[:t_max]
            actions = np.asarray(episode["actions"])[:t_max]
            for kind, r in sampler.reconstruct(truth, actions, rng).items():
                if not 0 <= r.first < len(truth):
                    raise ValueError(f"{sampler.name}: {kind} first={r.first} outside the frames")
                e = frame_mse(np.asarray(r.frames)[r.first :], truth[r.first :])
                per_kind.setdefault(kind, []).append(e)
        out[sampler.name] = {kind: summarise(e) for kind, e in per_kind.items()}
    return out
