"""Record episodes of a uniform-random policy, save them as npz, draw frame grids."""

from __future__ import annotations

import dataclasses

import numpy as np

from envs.maze.actions import NUM_ACTIONS
from envs.maze.config import MazeConfig
from envs.maze.environment import MazeEnv


@dataclasses.dataclass(frozen=True)
class Episode:
    """One recorded episode.

    frames:  uint8 [N+1, S, S, 3], the reset frame then one per step.
    actions: int64 [N], actions taken.
    rewards: float32 [N], rewards received.
    positions: float64 [N+1, 2], walker (x, y) in metres (debug).
    """

    frames: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    positions: np.ndarray


def record_random_episode(
    seed: int, steps: int, config: MazeConfig | None = None, policy_seed: int | None = None
) -> Episode:
    """Runs ``steps`` uniform-random actions from a reset of ``MazeEnv(config, seed)``.

    The policy's generator is ``numpy.random.default_rng(policy_seed)`` with
    ``policy_seed`` defaulting to ``seed``. If ``steps`` exceeds the episode
    length the environment is reset at the episode boundary, the step that
    resets is recorded with reward 0 and its frame is the new episode's first.
    """
    if steps < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    env = MazeEnv(config, seed=seed)
    rng = np.random.default_rng(seed if policy_seed is None else policy_seed)
    timestep = env.reset()
    frames = [timestep.observation["pixels"]]
    positions = [timestep.observation["position"]]
    actions = rng.integers(NUM_ACTIONS, size=steps)
    rewards = np.zeros(steps, dtype=np.float32)
    for t, action in enumerate(actions):
        timestep = env.step(action)
        rewards[t] = timestep.reward or 0.0
        frames.append(timestep.observation["pixels"])
        positions.append(timestep.observation["position"])
    env.close()
    return Episode(np.stack(frames), actions.astype(np.int64), rewards, np.stack(positions))


def save_npz(episode: Episode, path: str) -> None:
    """Writes the episode's arrays (names as the ``Episode`` fields) to ``path``."""
    np.savez_compressed(path, **dataclasses.asdict(episode))


def save_frame_grid(frames: np.ndarray, path: str, max_frames: int = 32, columns: int = 8) -> None:
    """Writes up to ``max_frames`` frames [T, H, W, 3], evenly spaced over the
    episode, as a PNG grid labelled with the frame index."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    indices = np.unique(np.linspace(0, len(frames) - 1, min(max_frames, len(frames))).astype(int))
    rows = -(-len(indices) // columns)
    figure, axes = plt.subplots(rows, columns, figsize=(columns * 1.2, rows * 1.3), squeeze=False)
    for axis in axes.flat:
        axis.axis("off")
    for axis, index in zip(axes.flat, indices, strict=False):
        axis.imshow(frames[index], interpolation="nearest")
        axis.set_title(str(index), fontsize=7)
    figure.tight_layout(pad=0.2)
    figure.savefig(path, dpi=100)
    plt.close(figure)
