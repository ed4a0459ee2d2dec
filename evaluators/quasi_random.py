"""Quasi-random vs i.i.d. sampling of a multinomial (the VQM paper's appendix figure).

At a chance node the search picks the outcome ``argmax_i p_i / (N_i + 1)``
(``actors.mcts`` neutral chance mode, as mctx). The empirical distribution of
these picks approaches ``p`` like ``1/n``, where i.i.d. sampling approaches it
like ``1/sqrt(n)``. This module measures the Euclidean distance between the
empirical and the true distribution against the number of samples ``n``, for
multinomials drawn from a Dirichlet(1) over ``N = 64`` outcomes, averaged over
several draws.

    python -m evaluators.quasi_random --out DIR   # writes DIR/quasi_random.png and .json
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np


def quasi_random_errors(probs: np.ndarray, num_samples: int) -> np.ndarray:
    """L2 distance after each quasi-random pick.

    Args:
      probs: ``[D, K]`` distributions (rows sum to one).
      num_samples: ``n``.

    Returns:
      ``[D, n]``: ``|| N(t) / t - p ||_2`` for ``t = 1 .. n``.
    """
    d, k = probs.shape
    counts = np.zeros((d, k))
    rows = np.arange(d)
    errors = np.empty((d, num_samples))
    for t in range(1, num_samples + 1):
        pick = np.argmax(probs / (counts + 1.0), axis=1)
        counts[rows, pick] += 1.0
        errors[:, t - 1] = np.linalg.norm(counts / t - probs, axis=1)
    return errors


def iid_errors(probs: np.ndarray, num_samples: int, rng: np.random.Generator) -> np.ndarray:
    """L2 distance after each i.i.d. sample from ``probs`` ``[D, K]``; returns ``[D, n]``."""
    d, k = probs.shape
    errors = np.empty((d, num_samples))
    t = np.arange(1, num_samples + 1)[:, None]
    for i in range(d):
        picks = rng.choice(k, size=num_samples, p=probs[i])
        counts = np.cumsum(np.eye(k)[picks], axis=0)
        errors[i] = np.linalg.norm(counts / t - probs[i], axis=1)
    return errors


def distance_curves(num_outcomes=64, num_samples=2000, num_draws=20, seed=0) -> dict:
    """Mean (over Dirichlet(1) draws) L2 error curves of both samplers.

    Returns:
      dict with ``n`` ``[n]``, ``quasi_random`` and ``iid`` ``[n]`` mean errors, and
      the settings.
    """
    rng = np.random.default_rng(seed)
    probs = rng.dirichlet(np.ones(num_outcomes), size=num_draws)
    return {
        "num_outcomes": num_outcomes,
        "num_draws": num_draws,
        "seed": seed,
        "n": np.arange(1, num_samples + 1).tolist(),
        "quasi_random": quasi_random_errors(probs, num_samples).mean(0).tolist(),
        "iid": iid_errors(probs, num_samples, rng).mean(0).tolist(),
    }


def loglog_slope(n, err, lo, hi) -> float:
    """Least-squares slope of ``log err`` against ``log n`` for ``lo <= n <= hi``."""
    n, err = np.asarray(n, float), np.asarray(err, float)
    sel = (n >= lo) & (n <= hi)
    return float(np.polyfit(np.log(n[sel]), np.log(err[sel]), 1)[0])


def plot(curves: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4))
    ax.loglog(curves["n"], curves["iid"], label="i.i.d. sampling")
    ax.loglog(curves["n"], curves["quasi_random"], label=r"quasi-random: argmax $p_i/(N_i+1)$")
    ax.set_xlabel("number of samples n")
    ax.set_ylabel(r"$\|\hat p - p\|_2$")
    ax.set_title(f"Dirichlet(1), N={curves['num_outcomes']}, {curves['num_draws']} draws")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--num-outcomes", type=int, default=64)
    parser.add_argument("--num-samples", type=int, default=2000)
    parser.add_argument("--num-draws", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    curves = distance_curves(args.num_outcomes, args.num_samples, args.num_draws, args.seed)
    lo, hi = 4 * args.num_outcomes, args.num_samples
    curves["slope_quasi_random"] = loglog_slope(curves["n"], curves["quasi_random"], lo, hi)
    curves["slope_iid"] = loglog_slope(curves["n"], curves["iid"], lo, hi)
    with open(os.path.join(args.out, "quasi_random.json"), "w") as f:
        json.dump(curves, f)
    plot(curves, os.path.join(args.out, "quasi_random.png"))
    print(
        f"n={args.num_samples}: quasi-random {curves['quasi_random'][-1]:.4g}, "
        f"iid {curves['iid'][-1]:.4g}; log-log slopes {curves['slope_quasi_random']:.2f} "
        f"vs {curves['slope_iid']:.2f} (n in [{lo}, {hi}])"
    )


if __name__ == "__main__":
    main()
