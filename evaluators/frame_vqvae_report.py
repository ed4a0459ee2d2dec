"""Reconstruction report of a maze frame VQVAE on held-out episodes.

    python -m evaluators.frame_vqvae_report --checkpoint RUN --episodes 'TEST/*.npz' \
        [--max-frames 4096] [--every 1] --out DIR

Writes ``DIR/report.json``: frames scored, PSNR in dB (``psnr_of_mean_mse``: of the
mean per-pixel MSE over all frames; ``mean_psnr``: mean of per-frame PSNRs;
[0, 1] pixels, peak 1), MSE, the fraction of the K codes used on these frames and
their perplexity; and ``DIR/reconstructions.png`` (originals over
reconstructions). ``--every n`` keeps every n-th frame of each episode (consecutive
frames are near duplicates).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from learners.frame_vqvae.data import episode_files, load_episode_frames
from learners.frame_vqvae.encoding import FrameCoder


def code_statistics(codes: np.ndarray, num_codes: int) -> dict:
    """Usage (fraction of the K codes seen) and perplexity of int codes [N, h, w]."""
    counts = np.bincount(np.asarray(codes).ravel(), minlength=num_codes).astype(np.float64)
    p = counts / max(counts.sum(), 1.0)
    nz = p[p > 0]
    return {
        "usage": float((counts > 0).mean()),
        "perplexity": float(np.exp(-(nz * np.log(nz)).sum())) if nz.size else 0.0,
    }


def reconstruction_metrics(frames: np.ndarray, recon: np.ndarray) -> dict:
    """PSNR / MSE of float recon [N, S, S, 3] in [0, 1] against uint8 frames [N, S, S, 3]."""
    err = np.clip(recon, 0.0, 1.0) - frames.astype(np.float32) / 255.0
    mse = np.mean(err**2, axis=(1, 2, 3))
    floor = np.maximum(mse, 1e-10)
    return {
        "frames": int(len(frames)),
        "mse": float(mse.mean()),
        "psnr_of_mean_mse": float(10 * np.log10(1.0 / max(float(mse.mean()), 1e-10))),
        "mean_psnr": float(np.mean(10 * np.log10(1.0 / floor))),
    }


def _strip(frames: np.ndarray, recon: np.ndarray, n: int = 8) -> np.ndarray:
    idx = np.linspace(0, len(frames) - 1, min(n, len(frames))).astype(int)
    top = np.concatenate(list(frames[idx]), axis=1)
    bottom = np.concatenate(list((np.clip(recon[idx], 0, 1) * 255).astype(np.uint8)), axis=1)
    return np.concatenate([top, bottom], axis=0)


def run(checkpoint: str, pattern: str, out: str, max_frames: int = 4096, every: int = 1) -> dict:
    files = episode_files(pattern)
    chunks, total = [], 0
    for f in files:
        chunk = load_episode_frames(f)[::every]
        chunks.append(chunk[: max_frames - total] if max_frames else chunk)
        total += len(chunks[-1])
        if max_frames and total >= max_frames:
            break
    frames = np.concatenate(chunks)
    coder = FrameCoder(checkpoint).load()
    codes = coder.encode(frames)
    recon = coder.decode(codes)
    report = {
        "checkpoint": coder.source,
        "episodes": pattern,
        "files": len(files),
        "every": int(every),
        **reconstruction_metrics(frames, recon),
        **code_statistics(codes, coder.num_codes),
        "num_codes": int(coder.num_codes),
        "grid": [int(coder.grid_size)] * 2,
    }
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "report.json"), "w") as f:
        json.dump(report, f, indent=1)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.imsave(os.path.join(out, "reconstructions.png"), _strip(frames, recon))
    return report


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m evaluators.frame_vqvae_report", description=__doc__)
    p.add_argument("--checkpoint", required=True, help="frame VQVAE run directory")
    p.add_argument("--episodes", required=True, help="glob of episode npz files")
    p.add_argument("--max-frames", type=int, default=4096, help="0: all")
    p.add_argument("--every", type=int, default=1, help="keep every n-th frame per episode")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    if args.every < 1:
        sys.exit(f"frame_vqvae_report: --every must be >= 1, got {args.every}")
    try:
        report = run(args.checkpoint, args.episodes, args.out, args.max_frames, args.every)
    except (ValueError, FileNotFoundError) as e:
        sys.exit(f"frame_vqvae_report: {e}")
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
