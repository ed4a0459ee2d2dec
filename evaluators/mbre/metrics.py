"""Mean Best Reconstruction Error (MBRE, Ozair et al. 2021), pure numpy.

Normalisation (used everywhere in this package): pixels are floats in [0, 1]
(uint8 frames are divided by 255), and the error of one frame is the squared
error summed over pixels and channels divided by H * W * C, i.e. the per-pixel,
per-channel mean squared error e(t) of that frame. For one episode and k
sampled continuations s_j of the ground truth G:

  cumulative[T] = min_j sum_{t=t0}^{T} e_j(t)       (paper's MBRE, summed frames)
  target[T]     = min_j e_j(T)                       (target-frame-only version)

for T = t0 .. T_max - 1 (frame indices; frames 0 .. t0 - 1 are the given prefix).
The min over the k samples is taken for every T separately and for each curve
separately, so the best sample may differ between T's and between the curves.
MBRE is then the mean of these curves over test episodes.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

DEFAULT_MAX_BYTES = 256 * 2**20  # float32 working set of one chunk of samples


def to_unit_float(frames: np.ndarray) -> np.ndarray:
    """uint8 [..] -> float32 in [0, 1]; float frames are kept (as float32)."""
    frames = np.asarray(frames)
    if frames.dtype == np.uint8:
        return frames.astype(np.float32) / np.float32(255.0)
    if not np.issubdtype(frames.dtype, np.floating):
        raise ValueError(f"frames must be uint8 or float, got dtype {frames.dtype}")
    return frames.astype(np.float32, copy=False)


def squared_errors(
    samples: np.ndarray, truth: np.ndarray, max_bytes: int = DEFAULT_MAX_BYTES
) -> np.ndarray:
    """Per-frame errors e[j, t] (float64 [k, T]; per-pixel-channel MSE, see module doc).

    samples: uint8 or float [k, T, H, W, C]; truth: uint8 or float [T, H, W, C].
    The k samples are converted to float in chunks so the float working set stays
    under about ``max_bytes``.
    """
    samples = np.asarray(samples)
    truth_f = to_unit_float(truth)
    if samples.ndim != 5 or samples.shape[1:] != truth_f.shape:
        raise ValueError(
            f"samples must be [k, T, H, W, C] with [T, H, W, C] = truth's {truth_f.shape}, "
            f"got {samples.shape}"
        )
    k, steps = samples.shape[:2]
    per_sample = max(1, truth_f.size * 4 * 2)  # float copy + difference
    chunk = int(max(1, min(k, max_bytes // per_sample)))
    out = np.empty((k, steps), np.float64)
    for start in range(0, k, chunk):
        diff = to_unit_float(samples[start : start + chunk]) - truth_f[None]
        np.square(diff, out=diff)
        out[start : start + chunk] = diff.reshape(diff.shape[0], steps, -1).mean(
            axis=-1, dtype=np.float64
        )
    return out


def mbre_curves(errors: np.ndarray, t0: int) -> dict[str, np.ndarray]:
    """Both MBRE curves of one episode from its per-frame errors.

    errors: [k, T] (``squared_errors``); t0: first predicted frame index.
    Returns float64 ``cumulative`` [T - t0] and ``target`` [T - t0]; entry i is
    frame T = t0 + i, each the min over the k samples taken for that T alone.
    """
    errors = np.asarray(errors, np.float64)
    if errors.ndim != 2 or errors.shape[0] < 1:
        raise ValueError(f"errors must be [k >= 1, T], got {errors.shape}")
    if not 0 <= t0 < errors.shape[1]:
        raise ValueError(f"t0={t0} must be in [0, T={errors.shape[1]})")
    future = errors[:, t0:]
    return {
        "cumulative": np.cumsum(future, axis=1).min(axis=0),
        "target": future.min(axis=0),
    }


def aggregate(curves: Sequence[dict[str, np.ndarray]]) -> dict[str, dict[str, np.ndarray]]:
    """Mean and standard error over episodes of per-episode ``mbre_curves``.

    Returns ``{curve: {"mean": [T - t0], "stderr": [T - t0]}}`` for ``cumulative``
    and ``target``; stderr = std (ddof 1) / sqrt(n), 0 for a single episode.
    """
    if not curves:
        raise ValueError("aggregate needs at least one episode's curves")
    out = {}
    for name in ("cumulative", "target"):
        stack = np.stack([np.asarray(c[name], np.float64) for c in curves])
        n = stack.shape[0]
        stderr = stack.std(axis=0, ddof=1) / np.sqrt(n) if n > 1 else np.zeros(stack.shape[1])
        out[name] = {"mean": stack.mean(axis=0), "stderr": stderr}
    return out
