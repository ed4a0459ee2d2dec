"""Window batches of maze episodes for the sequence baselines.

A batch is ``{"frames": uint8 [B, L+1, S, S, 3], "actions": int32 [B, L]}``
(+ ``"mask"`` float32 [B], 0 for padded rows, validation only): L consecutive
steps of one episode, ``actions[:, t]`` taken at ``frames[:, t]``.

Input: maze episode ``.npz`` files (``envs.maze.episode_files``: frames uint8
[T+1, S, S, 3], actions int64 [T], ...), read and validated with
``load_episode``; episodes shorter than L steps are skipped.
"""

from __future__ import annotations

import dataclasses
import glob as glob_lib
from collections.abc import Iterator

import numpy as np

from envs.maze.episode_files import load_episode


@dataclasses.dataclass(frozen=True)
class Episode:
    """frames uint8 [T+1, S, S, 3]; actions int32 [T]."""

    frames: np.ndarray
    actions: np.ndarray


def episode_files(pattern: str) -> list[str]:
    """Sorted files matching ``pattern`` (ValueError / FileNotFoundError naming it)."""
    if not pattern:
        raise ValueError("episodes: no input given (a glob of episode .npz files, --episodes)")
    files = sorted(glob_lib.glob(pattern))
    if not files:
        raise FileNotFoundError(f"episodes: no file matches {pattern!r}")
    return files


def load_episodes(files: list[str], window_length: int, max_episodes: int = 0) -> list[Episode]:
    """Episodes of ``files`` with at least ``window_length`` steps, at most
    ``max_episodes`` (0: all); ValueError if none is long enough or sizes differ."""
    out, size = [], None
    for f in files:
        ep = load_episode(f)
        frames, actions = ep["frames"], ep["actions"]
        if size is not None and frames.shape[1:] != size:
            raise ValueError(f"{f}: frames {frames.shape[1:]} differ from earlier files' {size}")
        size = frames.shape[1:]
        if len(actions) >= window_length:
            out.append(Episode(frames, actions.astype(np.int32)))
        if max_episodes and len(out) >= max_episodes:
            break
    if not out:
        raise ValueError(
            f"episodes: none of {len(files)} file(s) has >= {window_length} steps (window_length)"
        )
    return out


def split_files(files: list[str], valid_fraction: float) -> tuple[list[str], list[str]]:
    """(train, valid): the last ``valid_fraction`` of the files (at least one, when
    there are two or more files and the fraction is > 0) are validation."""
    if valid_fraction <= 0 or len(files) < 2:
        return files, []
    n_valid = min(len(files) - 1, max(1, round(valid_fraction * len(files))))
    return files[:-n_valid], files[-n_valid:]


def window(ep: Episode, start: int, length: int) -> tuple[np.ndarray, np.ndarray]:
    """(frames [L+1, S, S, 3], actions [L]) from step ``start``."""
    return ep.frames[start : start + length + 1], ep.actions[start : start + length]


def random_windows(
    episodes: list[Episode], batch_size: int, window_length: int, seed: int, start_step: int = 0
) -> Iterator[dict[str, np.ndarray]]:
    """Endless batches of uniformly drawn (episode, start); batch ``i`` depends only
    on (seed, i), so a resumed run sees the batches an uninterrupted one would."""
    if not episodes:
        raise ValueError("episodes: empty episode list")
    step = start_step
    while True:
        rng = np.random.default_rng([seed, step])
        frames, actions = [], []
        for e in rng.integers(0, len(episodes), batch_size):
            ep = episodes[e]
            f, a = window(
                ep, int(rng.integers(0, len(ep.actions) - window_length + 1)), window_length
            )
            frames.append(f)
            actions.append(a)
        yield {"frames": np.stack(frames), "actions": np.stack(actions)}
        step += 1


def sequential_windows(
    episodes: list[Episode], batch_size: int, window_length: int, max_windows: int = 0
) -> Iterator[dict[str, np.ndarray]]:
    """One pass over non-overlapping windows (at most ``max_windows``, 0: all); the
    last batch is zero-padded to ``batch_size`` with ``mask`` 0."""
    items = [
        window(ep, s, window_length)
        for ep in episodes
        for s in range(0, len(ep.actions) - window_length + 1, window_length)
    ]
    if max_windows:
        items = items[:max_windows]
    for start in range(0, len(items), batch_size):
        chunk = items[start : start + batch_size]
        mask = np.zeros(batch_size, np.float32)
        mask[: len(chunk)] = 1.0
        chunk = chunk + [tuple(np.zeros_like(x) for x in chunk[0])] * (batch_size - len(chunk))
        yield {
            "frames": np.stack([c[0] for c in chunk]),
            "actions": np.stack([c[1] for c in chunk]),
            "mask": mask,
        }
