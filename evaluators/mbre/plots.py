"""MBRE plots: the paper's two panels and a rollout strip (matplotlib Agg, PNG).

``rollout_strip`` returns the strip as a uint8 array; ``evaluators.mbre``
saves it as PNG and as a TensorBoard image (``SummaryWriter.images``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

import numpy as np

from evaluators.mbre import samplers


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_mbre(results: Mapping[str, Mapping], path: str, log_y: bool = True) -> str:
    """Cumulative and target-frame MBRE against T, one line (mean +- stderr) per model."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    titles = {"cumulative": "cumulative MBRE", "target": "target-frame MBRE"}
    for ax, curve in zip(axes, ("cumulative", "target"), strict=True):
        for name, r in results.items():
            x = np.asarray(r["T"])
            mean, se = np.asarray(r[curve]["mean"]), np.asarray(r[curve]["stderr"])
            ax.plot(x, mean, label=f"{samplers.short_name(name)} (k={r['k']})")
            ax.fill_between(x, mean - se, mean + se, alpha=0.2)
        if log_y and any(np.any(np.asarray(r[curve]["mean"]) > 0) for r in results.values()):
            ax.set_yscale("log", nonpositive="mask")
        ax.set_xlabel("T (frame index)")
        ax.set_ylabel(
            "MBRE (per-pixel MSE" + (", summed over t0..T)" if curve == "cumulative" else ")")
        )
        ax.set_title(titles[curve])
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def rollout_strip(
    truth: np.ndarray, rows: Sequence[np.ndarray], t0: int, every: int = 8, gap: int = 2
) -> tuple[np.ndarray, list[int]]:
    """Ground-truth row over sampled rollout rows, every ``every``-th frame from t0 - 1.

    truth: uint8 [T, H, W, 3]; rows: uint8 [T, H, W, 3] each. Returns the strip
    uint8 [(1 + len(rows)) * (H + gap) - gap, cols * (W + gap) - gap, 3] (white
    gaps) and the frame indices of its columns.
    """
    columns = list(range(t0 - 1, len(truth), max(1, every)))
    stack = [np.asarray(truth)] + [np.asarray(r) for r in rows]
    h, w = stack[0].shape[1:3]
    strip = np.full(
        (len(stack) * (h + gap) - gap, len(columns) * (w + gap) - gap, 3), 255, np.uint8
    )
    for i, frames in enumerate(stack):
        for j, t in enumerate(columns):
            strip[i * (h + gap) : i * (h + gap) + h, j * (w + gap) : j * (w + gap) + w] = frames[t]
    return strip, columns


def save_strip(strip: np.ndarray, labels: Sequence[str], columns: Sequence[int], path: str) -> str:
    """The strip as a PNG with one label per row and the frame index of each column."""
    plt = _pyplot()
    rows = len(labels)
    height, width = strip.shape[:2]
    fig, ax = plt.subplots(figsize=(max(4.0, width / 40 + 2), max(2.0, height / 40 + 0.6)))
    ax.imshow(strip, interpolation="nearest")
    row_h, col_w = height / rows, width / len(columns)
    ax.set_yticks([row_h * (i + 0.5) for i in range(rows)], list(labels), fontsize=7)
    ax.set_xticks([col_w * (j + 0.5) for j in range(len(columns))], [str(t) for t in columns])
    ax.tick_params(axis="x", labelsize=6)
    ax.set_xlabel("frame t (first column: last prefix frame)")
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
