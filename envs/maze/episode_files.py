"""Episode files of the maze: the contract between actors and the data job.

One compressed ``.npz`` per episode, named ``episode-{seed:010d}-{episode_index:06d}.npz``,
written atomically (temp file in the same directory, then ``os.replace``) and never
overwritten. Keys (T steps, S image side):

  frames:        uint8 [T+1, S, S, 3], the reset frame then one per step.
  actions:       int64 [T], actions taken (``envs.maze.Action`` indices).
  rewards:       float32 [T], reward of each step.
  positions:     float64 [T+1, 2], walker (x, y) in metres at each frame.
  seed:          int64 [], the environment's seed (``MazeEnv(seed=...)``).
  episode_index: int64 [], 0, 1, 2, ... within that environment's seed stream.
  learner_step:  int64 [], learner update count when the episode started.
  policy:        str [], the policy that played it (e.g. ``"a2c"``).

``write_episode`` and ``load_episode`` are the one implementation both sides use;
``load_episode`` raises ``ValueError`` naming the file for anything off-contract.
Only numpy is needed here.
"""

from __future__ import annotations

import dataclasses
import os
import re
import tempfile
import zipfile

import numpy as np

KEYS = (
    "frames",
    "actions",
    "rewards",
    "positions",
    "seed",
    "episode_index",
    "learner_step",
    "policy",
)
_NAME = re.compile(r"^episode-(\d{10})-(\d{6})\.npz$")


@dataclasses.dataclass(frozen=True)
class EpisodeRecord:
    """One finished episode (fields and shapes as the module docstring's keys)."""

    frames: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    positions: np.ndarray
    seed: int
    episode_index: int
    learner_step: int
    policy: str

    def arrays(self) -> dict[str, np.ndarray]:
        """The npz payload with the contract dtypes."""
        return {
            "frames": np.asarray(self.frames, dtype=np.uint8),
            "actions": np.asarray(self.actions, dtype=np.int64),
            "rewards": np.asarray(self.rewards, dtype=np.float32),
            "positions": np.asarray(self.positions, dtype=np.float64),
            "seed": np.asarray(self.seed, dtype=np.int64),
            "episode_index": np.asarray(self.episode_index, dtype=np.int64),
            "learner_step": np.asarray(self.learner_step, dtype=np.int64),
            "policy": np.asarray(str(self.policy)),
        }


def episode_filename(seed: int, episode_index: int) -> str:
    return f"episode-{int(seed):010d}-{int(episode_index):06d}.npz"


def parse_filename(name: str) -> tuple[int, int] | None:
    """(seed, episode_index) of an episode file's base name, or None."""
    match = _NAME.match(os.path.basename(name))
    return (int(match.group(1)), int(match.group(2))) if match else None


def episode_indices(directory: str) -> dict[int, list[int]]:
    """Sorted episode indices on disk per seed (empty if ``directory`` is absent)."""
    out: dict[int, list[int]] = {}
    if not os.path.isdir(directory):
        return out
    for name in os.listdir(directory):
        parsed = parse_filename(name)
        if parsed is not None:
            out.setdefault(parsed[0], []).append(parsed[1])
    return {seed: sorted(indices) for seed, indices in out.items()}


def write_episode(directory: str, record: EpisodeRecord) -> str:
    """Validates ``record`` and writes it atomically; returns the path.

    Raises ``FileExistsError`` if the episode's file exists (never overwrites) and
    ``ValueError`` if the record breaks the contract.
    """
    os.makedirs(directory, exist_ok=True)
    path = os.path.join(directory, episode_filename(record.seed, record.episode_index))
    arrays = record.arrays()
    _validate(arrays, path)
    if os.path.exists(path):
        raise FileExistsError(f"episode file {path} exists; episode files are never overwritten")
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=".tmp-episode-", suffix=".npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return path


def load_episode(path: str) -> dict[str, np.ndarray | np.int64 | str]:
    """Reads and validates one episode file.

    Returns the contract keys: arrays for frames/actions/rewards/positions,
    ``np.int64`` for seed/episode_index/learner_step and ``str`` for policy.
    Raises ``ValueError`` naming ``path`` if the file is unreadable, misses a key,
    has wrong dtypes/shapes, inconsistent lengths, or a name that disagrees with
    its seed/episode_index.
    """
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files if k in KEYS}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise ValueError(f"episode file {path} is unreadable: {e}") from e
    missing = [k for k in KEYS if k not in arrays]
    if missing:
        raise ValueError(f"episode file {path} misses key(s) {missing}")
    _validate(arrays, path)
    parsed = parse_filename(path)
    if parsed is not None and parsed != (int(arrays["seed"]), int(arrays["episode_index"])):
        raise ValueError(
            f"episode file {path}: name says (seed, episode_index)={parsed}, contents say "
            f"({int(arrays['seed'])}, {int(arrays['episode_index'])})"
        )
    out: dict[str, np.ndarray | np.int64 | str] = dict(arrays)
    for k in ("seed", "episode_index", "learner_step"):
        out[k] = np.int64(arrays[k])
    out["policy"] = str(arrays["policy"])
    return out


_DTYPES = {
    "frames": np.uint8,
    "actions": np.int64,
    "rewards": np.float32,
    "positions": np.float64,
    "seed": np.int64,
    "episode_index": np.int64,
    "learner_step": np.int64,
}


def _validate(arrays: dict[str, np.ndarray], path: str) -> None:
    def fail(why: str):
        raise ValueError(f"episode file {path}: {why}")

    for k, dtype in _DTYPES.items():
        if arrays[k].dtype != dtype:
            fail(f"{k} has dtype {arrays[k].dtype}, expected {np.dtype(dtype)}")
    if arrays["policy"].dtype.kind != "U" or arrays["policy"].ndim != 0:
        fail(f"policy must be a str scalar, got {arrays['policy'].dtype} {arrays['policy'].shape}")
    for k in ("seed", "episode_index", "learner_step"):
        if arrays[k].ndim != 0:
            fail(f"{k} must be a scalar, got shape {arrays[k].shape}")
        if int(arrays[k]) < 0:
            fail(f"{k} must be >= 0, got {int(arrays[k])}")
    frames, positions = arrays["frames"], arrays["positions"]
    if frames.ndim != 4 or frames.shape[1] != frames.shape[2] or frames.shape[3] != 3:
        fail(f"frames must be [T+1, S, S, 3], got {frames.shape}")
    if arrays["actions"].ndim != 1 or arrays["rewards"].ndim != 1:
        fail("actions and rewards must be 1-D")
    if positions.ndim != 2 or positions.shape[1] != 2:
        fail(f"positions must be [T+1, 2], got {positions.shape}")
    steps = arrays["actions"].shape[0]
    lengths = {
        "frames": frames.shape[0],
        "actions": steps + 1,
        "rewards": arrays["rewards"].shape[0] + 1,
        "positions": positions.shape[0],
    }
    if len(set(lengths.values())) != 1:
        fail(f"inconsistent lengths (T+1 expected for all): {lengths}")
