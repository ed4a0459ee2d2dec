"""Steps/s of the maze environment (``envs.maze``), single process and N workers.

    .venv/bin/python bench/bench_maze.py --steps 256 --stock-steps 64 --workers 1 2

Prints the machine (CPU model, cores, load), then:
  * single process, vectorised vs stock (dm_control's loop) target check, same
    seed and actions: agent steps/s (excluding resets) and mean reset seconds;
  * N worker processes (multiprocessing, spawn), each running its own
    vectorised env on a different seed: aggregate steps/s, including resets
    at episode boundaries (episodes are 128 steps).
Uniform-random actions from a fixed seed.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

from bench.machine import describe  # noqa: E402
from envs.maze import NUM_ACTIONS, MazeConfig, MazeEnv  # noqa: E402
from envs.maze.gl_backend import BACKEND  # noqa: E402


def time_steps(vectorised: bool, steps: int, seed: int) -> tuple[float, float]:
    """(agent steps/s excluding resets, mean reset seconds) for one env."""
    env = MazeEnv(MazeConfig(vectorised_targets=vectorised), seed=seed)
    actions = np.random.default_rng(seed).integers(NUM_ACTIONS, size=steps)
    reset_times = []
    start = time.perf_counter()
    env.reset()
    reset_times.append(time.perf_counter() - start)
    stepping = 0.0
    for action in actions:
        start = time.perf_counter()
        timestep = env.step(action)
        elapsed = time.perf_counter() - start
        if timestep.first():
            reset_times.append(elapsed)
        else:
            stepping += elapsed
    env.close()
    return (steps - len(reset_times) + 1) / stepping, float(np.mean(reset_times))


def _worker(args: tuple[int, int, multiprocessing.Barrier]) -> tuple[int, float]:
    seed, steps, barrier = args
    env = MazeEnv(seed=seed)
    env.reset()
    actions = np.random.default_rng(seed).integers(NUM_ACTIONS, size=steps)
    barrier.wait()  # build and first reset excluded; the clock starts together
    start = time.perf_counter()
    for action in actions:
        env.step(action)
    elapsed = time.perf_counter() - start
    env.close()
    return steps, elapsed


def time_workers(num_workers: int, steps: int) -> float:
    """Aggregate steps/s of ``num_workers`` processes (total steps / slowest time)."""
    context = multiprocessing.get_context("spawn")
    manager = context.Manager()
    barrier = manager.Barrier(num_workers)
    with context.Pool(num_workers) as pool:
        results = pool.map(_worker, [(100 + i, steps, barrier) for i in range(num_workers)])
    manager.shutdown()
    return sum(s for s, _ in results) / max(t for _, t in results)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=256, help="steps per vectorised run/worker")
    parser.add_argument("--stock-steps", type=int, default=64, help="steps of the stock run")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    config = MazeConfig()
    print(f"machine: {describe()}; load avg {os.getloadavg()}")
    print(
        f"backend MUJOCO_GL={BACKEND}; image {config.image_size}x{config.image_size}, "
        f"control {config.control_timestep}s = {config.physics_substeps} physics steps, "
        f"{config.num_apples} apples + goal, episode {config.episode_steps} steps"
    )
    fast, fast_reset = time_steps(True, args.steps, args.seed)
    stock, stock_reset = time_steps(False, args.stock_steps, args.seed)
    print("single process (steps/s excl. resets | mean reset s):")
    print(f"  vectorised targets: {fast:8.1f} | {fast_reset:.2f}   ({args.steps} steps)")
    print(f"  stock targets:      {stock:8.1f} | {stock_reset:.2f}   ({args.stock_steps} steps)")
    print(f"  speed-up:           {fast / stock:8.2f}x")
    for workers in args.workers:
        rate = time_workers(workers, args.steps)
        print(f"{workers} worker process(es), vectorised, incl. resets: {rate:8.1f} steps/s total")
    print(f"load avg after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
