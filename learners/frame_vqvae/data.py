"""In-memory frame sources for the frame VQVAE learner.

Batches are dicts ``{"frames": uint8 [B, S, S, 3]}`` (+ optional ``"mask"``
float32 [B], 0 for padded rows, validation only).

Input contract: maze episode ``.npz`` files with key ``frames`` uint8
[T+1, S, S, 3] (``envs.maze.recording``). Other formats (e.g. TFRecords) are
not read here and raise a ValueError saying so.
"""

from __future__ import annotations

import glob as glob_lib
from collections.abc import Iterator

import numpy as np

SUPPORTED_SUFFIXES = (".npz",)


def episode_files(pattern: str) -> list[str]:
    """Sorted files matching ``pattern``; errors name the pattern or the bad file."""
    if not pattern:
        raise ValueError("frames: no input given (an npz glob, e.g. --frames 'DIR/*.npz')")
    files = sorted(glob_lib.glob(pattern))
    if not files:
        raise FileNotFoundError(f"frames: no file matches {pattern!r}")
    for f in files:
        if not f.endswith(SUPPORTED_SUFFIXES):
            raise ValueError(
                f"frames: unsupported input {f!r}: only maze episode .npz files with key "
                "'frames' uint8 [T+1, S, S, 3] are read (TFRecord input is not wired yet)"
            )
    return files


def load_episode_frames(path: str) -> np.ndarray:
    """uint8 [T+1, S, S, 3] frames of one episode npz (ValueError naming the file)."""
    with np.load(path) as data:
        if "frames" not in data:
            raise ValueError(f"{path}: no 'frames' key (keys {sorted(data.keys())})")
        frames = data["frames"]
    if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(
            f"{path}: 'frames' must be uint8 [T+1, S, S, 3], got {frames.dtype} {frames.shape}"
        )
    if frames.shape[1] != frames.shape[2]:
        raise ValueError(f"{path}: 'frames' are not square: {frames.shape}")
    return frames


def frames_from_files(files: list[str], max_frames: int = 0) -> np.ndarray:
    """uint8 [N, S, S, 3] frames of ``files`` in order, at most ``max_frames`` (0: all)."""
    chunks, total, size = [], 0, None
    for f in files:
        frames = load_episode_frames(f)
        if size is not None and frames.shape[1:] != size:
            raise ValueError(f"{f}: frames {frames.shape[1:]} differ from earlier files' {size}")
        size = frames.shape[1:]
        if max_frames:
            frames = frames[: max_frames - total]
        chunks.append(frames)
        total += len(frames)
        if max_frames and total >= max_frames:
            break
    return np.concatenate(chunks) if chunks else np.zeros((0, 0, 0, 3), np.uint8)


def frames_from_npz(pattern: str, max_frames: int = 0) -> np.ndarray:
    """uint8 [N, S, S, 3]: the frames of every episode npz matching ``pattern``
    (sorted by path), concatenated, at most ``max_frames`` (0: all)."""
    return frames_from_files(episode_files(pattern), max_frames)


def train_valid_frames(
    pattern: str, max_frames: int, valid_fraction: float, valid_max_frames: int
) -> tuple[np.ndarray, np.ndarray]:
    """(train, valid) frames: the last ``valid_fraction`` of the files (at least one)
    are validation when there are two or more files; with one file, the last
    ``valid_fraction`` of its frames."""
    files = episode_files(pattern)
    if valid_fraction <= 0:
        return frames_from_files(files, max_frames), np.zeros((0, 0, 0, 3), np.uint8)
    if len(files) >= 2:
        n_valid = min(len(files) - 1, max(1, round(valid_fraction * len(files))))
        train = frames_from_files(files[:-n_valid], max_frames)
        valid = frames_from_files(files[-n_valid:], valid_max_frames)
        return train, valid
    frames = frames_from_files(files, 0)
    cut = len(frames) - max(1, int(valid_fraction * len(frames)))
    train = frames[:cut][:max_frames] if max_frames else frames[:cut]
    valid = frames[cut:][:valid_max_frames] if valid_max_frames else frames[cut:]
    return train, valid


def random_batches(
    frames: np.ndarray, batch_size: int, seed: int, start_step: int = 0
) -> Iterator[dict[str, np.ndarray]]:
    """Endless batches; batch ``i`` (counted from step 0) depends only on (seed, i),
    so a resumed run sees the batches an uninterrupted one would."""
    n = len(frames)
    if n == 0:
        raise ValueError("frames: empty frame array")
    step = start_step
    while True:
        rng = np.random.default_rng([seed, step])
        yield {"frames": frames[rng.integers(0, n, batch_size)]}
        step += 1


def sequential_batches(frames: np.ndarray, batch_size: int) -> Iterator[dict[str, np.ndarray]]:
    """One pass in order, the last batch zero-padded to ``batch_size`` with ``mask`` 0."""
    for start in range(0, len(frames), batch_size):
        chunk = frames[start : start + batch_size]
        pad = batch_size - len(chunk)
        mask = np.ones(batch_size, np.float32)
        if pad:
            mask[len(chunk) :] = 0.0
            chunk = np.concatenate([chunk, np.zeros((pad, *chunk.shape[1:]), chunk.dtype)])
        yield {"frames": chunk, "mask": mask}
