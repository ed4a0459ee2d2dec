"""Record one uniform-random episode: ``python -m envs.maze --seed S --steps N --out F.npz``.

The npz holds frames uint8 [N+1, 64, 64, 3], actions int64 [N], rewards float32
[N] and positions float64 [N+1, 2]; ``--png`` also writes a grid of frames.
"""

from __future__ import annotations

import argparse
import sys

from envs.maze.config import MazeConfig
from envs.maze.recording import record_random_episode, save_frame_grid, save_npz


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m envs.maze", description=__doc__)
    parser.add_argument("--seed", type=int, default=0, help="environment (and policy) seed")
    parser.add_argument("--steps", type=int, default=128, help="agent steps to record")
    parser.add_argument("--out", required=True, help="output .npz path")
    parser.add_argument("--png", default=None, help="optional PNG grid of frames")
    parser.add_argument("--episode-steps", type=int, default=None, help="override episode length")
    args = parser.parse_args(argv)
    if args.steps < 0:
        parser.error(f"--steps must be >= 0, got {args.steps}")
    if args.seed < 0:
        parser.error(f"--seed must be >= 0, got {args.seed}")
    config = MazeConfig()
    if args.episode_steps is not None:
        config = config.replace(episode_steps=args.episode_steps)
    episode = record_random_episode(args.seed, args.steps, config)
    save_npz(episode, args.out)
    if args.png:
        save_frame_grid(episode.frames, args.png)
    print(
        f"wrote {args.out}: {len(episode.actions)} steps, return {episode.rewards.sum():g}, "
        f"frames {episode.frames.shape}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
