"""Code episodes: the intermediate format between the frame VQVAE and stages 2-3.

One ``.npz`` per maze episode (written by ``encode_episodes_to_codes``, same base
name as the source episode), T steps, h x w code grid:

  codes:   int32 [T+1, h, w], frame-VQVAE codes of the reset frame then each step's
           frame, values in [0, K_frame);
  actions: int32 [T], action taken after frame t (``envs.maze.Action``);
  rewards: float32 [T], reward of that step.

Training windows of L steps starting at frame s (what the learners see):

  codes   int32 [L, h, w]  frames x_s .. x_{s+L-1};
  actions int32 [L]        the action BEFORE each frame, a_{s-1} .. a_{s+L-2}
                           (``START = num_actions`` when s = 0);
  rewards float32 [L]      the reward of the step INTO each frame (0 at s = 0);
  values  float32 [L]      discounted return from each frame to the episode end,
                           ``G_t = sum_{k >= t} discount**(k-t) rewards[k]``.

Batches stack windows: ``[B, L, ...]``. Batch ``i`` depends only on
``(seed, i)``, so a resumed run sees the batches an uninterrupted one would.
"""

from __future__ import annotations

import glob
import os
from collections.abc import Iterator, Mapping

import numpy as np

WINDOW_KEYS = ("codes", "actions", "rewards", "values")


def code_files(pattern: str, name: str = "codes") -> list[str]:
    """Sorted files matching ``pattern``; FileNotFoundError naming ``name`` if none."""
    files = sorted(glob.glob(pattern))
    if not files:
        raise FileNotFoundError(f"{name}: no files match {pattern!r}")
    return files


def validate_code_episode(arrays: Mapping[str, np.ndarray], where: str) -> None:
    """Raises ValueError naming ``where`` for anything off the format above."""
    for k in ("codes", "actions", "rewards"):
        if k not in arrays:
            raise ValueError(f"{where}: misses key {k!r}")
    codes, actions, rewards = arrays["codes"], arrays["actions"], arrays["rewards"]
    if codes.ndim != 3 or not np.issubdtype(codes.dtype, np.integer):
        raise ValueError(f"{where}: codes must be int [T+1, h, w], got {codes.dtype} {codes.shape}")
    if actions.shape != (len(codes) - 1,) or not np.issubdtype(actions.dtype, np.integer):
        raise ValueError(f"{where}: actions must be int [T={len(codes) - 1}], got {actions.shape}")
    if rewards.shape != actions.shape:
        raise ValueError(f"{where}: rewards must be [T={len(actions)}], got {rewards.shape}")


def encode_episodes_to_codes(frame_coder, episode_glob: str, out_dir: str) -> list[str]:
    """Writes one code episode per maze episode file (key ``frames`` uint8 [T+1, S, S, 3]).

    ``frame_coder``: anything with ``encode(frames uint8 [N, S, S, 3]) -> int [N, h, w]``
    (``learners.frame_vqvae.encoding.FrameCoder``). Existing outputs are kept
    (rerunning resumes). Returns the written / existing paths.
    """
    os.makedirs(out_dir, exist_ok=True)
    out = []
    for path in code_files(episode_glob, "episode_glob"):
        target = os.path.join(out_dir, os.path.basename(path))
        out.append(target)
        if os.path.exists(target):
            continue
        with np.load(path, allow_pickle=False) as npz:
            missing = [k for k in ("frames", "actions", "rewards") if k not in npz.files]
            if missing:
                raise ValueError(f"episode file {path} misses key(s) {missing}")
            frames, actions, rewards = npz["frames"], npz["actions"], npz["rewards"]
        arrays = {
            "codes": np.asarray(frame_coder.encode(frames), np.int32),
            "actions": np.asarray(actions, np.int32),
            "rewards": np.asarray(rewards, np.float32),
        }
        validate_code_episode(arrays, path)
        tmp = target + ".tmp.npz"
        np.savez_compressed(tmp, **arrays)
        os.replace(tmp, target)
    return out


def discounted_returns(rewards: np.ndarray, discount: float) -> np.ndarray:
    """float32 [T+1]: ``G_t`` for frames 0..T of an episode with rewards [T] (G_T = 0)."""
    g = np.zeros(len(rewards) + 1, np.float64)
    for t in range(len(rewards) - 1, -1, -1):
        g[t] = rewards[t] + discount * g[t + 1]
    return g.astype(np.float32)


def prepare_episode(
    arrays: Mapping[str, np.ndarray], num_actions: int, discount: float
) -> dict[str, np.ndarray]:
    """Per-frame arrays of length T+1 (codes, actions-before, rewards-into, values)."""
    rewards = np.asarray(arrays["rewards"], np.float32)
    return {
        "codes": np.asarray(arrays["codes"], np.int32),
        "actions": np.concatenate([[num_actions], np.asarray(arrays["actions"])]).astype(np.int32),
        "rewards": np.concatenate([[0.0], rewards]).astype(np.float32),
        "values": discounted_returns(rewards, discount),
    }


def load_code_episodes(
    pattern: str,
    num_actions: int,
    discount: float,
    min_frames: int = 1,
    grid_size: int | None = None,
    max_episodes: int = 0,
) -> list[dict[str, np.ndarray]]:
    """Prepared episodes (``prepare_episode``) of the files matching ``pattern`` with
    at least ``min_frames`` frames; ValueError naming the file for bad contents."""
    episodes = []
    files = code_files(pattern)
    if max_episodes:
        files = files[:max_episodes]
    for path in files:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
        validate_code_episode(arrays, path)
        if grid_size is not None and arrays["codes"].shape[1:] != (grid_size, grid_size):
            raise ValueError(
                f"{path}: codes grid {arrays['codes'].shape[1:]}, config wants {grid_size}"
            )
        if len(arrays["codes"]) >= min_frames:
            episodes.append(prepare_episode(arrays, num_actions, discount))
    if not episodes:
        raise ValueError(f"codes: no episode in {pattern!r} has >= {min_frames} frames")
    return episodes


def window(episode: Mapping[str, np.ndarray], start: int, length: int) -> dict[str, np.ndarray]:
    """The window of ``length`` frames from ``start`` (see the module docstring)."""
    return {k: episode[k][start : start + length] for k in WINDOW_KEYS}


def _stack(windows: list[dict]) -> dict[str, np.ndarray]:
    return {k: np.stack([w[k] for w in windows]) for k in windows[0]}


def random_windows(
    episodes: list[Mapping[str, np.ndarray]],
    batch_size: int,
    seq_len: int,
    seed: int,
    start_step: int = 0,
) -> Iterator[dict[str, np.ndarray]]:
    """Endless batches of random windows; batch ``i`` depends only on (seed, i)."""
    lengths = np.array([len(e["codes"]) for e in episodes])
    if not len(episodes) or lengths.min() < seq_len:
        raise ValueError(f"episodes: every episode needs >= seq_len={seq_len} frames")
    step = start_step
    while True:
        rng = np.random.default_rng([seed, step])
        picks = rng.integers(0, len(episodes), batch_size)
        starts = rng.integers(0, lengths[picks] - seq_len + 1)
        yield _stack([window(episodes[i], s, seq_len) for i, s in zip(picks, starts, strict=True)])
        step += 1


def all_windows(episodes: list[Mapping[str, np.ndarray]], seq_len: int) -> dict[str, np.ndarray]:
    """Every non-overlapping window (from each episode's start), stacked [N, L, ...]."""
    out = [
        window(e, s, seq_len)
        for e in episodes
        for s in range(0, len(e["codes"]) - seq_len + 1, seq_len)
    ]
    if not out:
        raise ValueError(f"episodes: no window of seq_len={seq_len} frames")
    return _stack(out)


def random_rows(
    arrays: Mapping[str, np.ndarray], batch_size: int, seed: int, start_step: int = 0
) -> Iterator[dict[str, np.ndarray]]:
    """Endless batches of random rows of equally long arrays; batch ``i`` depends on (seed, i)."""
    n = len(next(iter(arrays.values())))
    step = start_step
    while True:
        idx = np.random.default_rng([seed, step]).integers(0, n, batch_size)
        yield {k: v[idx] for k, v in arrays.items()}
        step += 1


def sequential_rows(
    arrays: Mapping[str, np.ndarray], batch_size: int
) -> Iterator[dict[str, np.ndarray]]:
    """One pass in order (the last batch may be smaller)."""
    n = len(next(iter(arrays.values())))
    for s in range(0, n, batch_size):
        yield {k: v[s : s + batch_size] for k, v in arrays.items()}
