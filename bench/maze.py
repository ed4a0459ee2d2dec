"""Maze benchmarks: the environment's steps/s, the VQ prior's sampling, the track's stages.

    python -m bench.maze env [--steps 256 --stock-steps 64 --workers 1 2]    # headline
    python -m bench.maze prior-sampling [--k 16]
    python -m bench.maze track [--code-dir DIR ...] [--rounds 3]

``track`` times the same tiny ``pipeline.maze_track`` run (real subprocesses) with
the code of each ``--code-dir`` (a checkout or ``git worktree``; default this one),
in alternating rounds, and prints the medians per stage and the ratios to the first.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

from bench import machine

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# --------------------------------------------------------------------------- env


def _time_steps(vectorised: bool, steps: int, seed: int) -> tuple[float, float]:
    """(agent steps/s excluding resets, mean reset seconds) for one env."""
    import numpy as np

    from envs.maze import NUM_ACTIONS, MazeConfig, MazeEnv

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


def _worker(args) -> tuple[int, float]:
    import numpy as np

    from envs.maze import NUM_ACTIONS, MazeEnv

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


def _time_workers(num_workers: int, steps: int) -> float:
    """Aggregate steps/s of ``num_workers`` processes (total steps / slowest time)."""
    context = multiprocessing.get_context("spawn")
    manager = context.Manager()
    barrier = manager.Barrier(num_workers)
    with context.Pool(num_workers) as pool:
        results = pool.map(_worker, [(100 + i, steps, barrier) for i in range(num_workers)])
    manager.shutdown()
    return sum(s for s, _ in results) / max(t for _, t in results)


def _env_args(p):
    p.add_argument("--steps", type=int, default=128, help="steps per vectorised run / worker")
    p.add_argument("--stock-steps", type=int, default=32, help="steps of the stock run")
    p.add_argument("--workers", type=int, nargs="*", default=[2])
    p.add_argument("--seed", type=int, default=0)


def env(args) -> dict:
    """Steps/s of ``envs.maze``: vectorised against stock target checks, and N workers.

    Single process, same seed and actions: agent steps/s excluding resets and the mean
    reset seconds, vectorised (the default) against dm_control's stock target loop;
    then N spawned worker processes, each its own env and seed: aggregate steps/s
    (resets at episode ends included). Uniform-random actions."""
    from envs.maze import MazeConfig
    from envs.maze.gl_backend import BACKEND

    config = MazeConfig()
    machine.header(
        "maze env",
        f"MUJOCO_GL={BACKEND}, {config.image_size}x{config.image_size} RGB, control "
        f"{config.control_timestep} s = {config.physics_substeps} physics steps, "
        f"{config.num_apples} apples + goal, {config.episode_steps}-step episodes",
    )
    fast, fast_reset = _time_steps(True, args.steps, args.seed)
    stock, stock_reset = _time_steps(False, args.stock_steps, args.seed)
    row = {
        "vectorised_steps_per_s": round(fast, 1),
        "stock_steps_per_s": round(stock, 1),
        "vectorised_over_stock": round(fast / stock, 2),
        "mean_reset_s": round(fast_reset, 2),
        "stock_mean_reset_s": round(stock_reset, 2),
        "steps": args.steps,
        "stock_steps": args.stock_steps,
    }
    for workers in args.workers:
        row[f"workers_{workers}_steps_per_s"] = round(_time_workers(workers, args.steps), 1)
    row["load1_after"] = machine.load1()
    print(json.dumps(row), flush=True)
    return row


# ---------------------------------------------------------------- prior sampling


def _prior_args(p):
    p.add_argument("--run", default="pretrained/maze_vq_cpu_small")
    p.add_argument("--k", type=int, default=16)
    p.add_argument("--t0", type=int, default=16)
    p.add_argument("--t", type=int, default=128)
    p.add_argument("--rounds", type=int, default=3)


def prior_sampling(args) -> dict:
    """The VQ prior's latent sampling: the known prefix as one prefill pass vs step by step.

    Samples ``k`` continuations of one random ``T0``-step prefix to ``T`` steps with the
    committed cpu_small VQ model's prior (``learners.maze_vq.sampling.sample_latents``,
    sliding windows), once with ``MazeTransformer.prefill`` for every window's known
    steps (the default) and once with the prefix run position by position, rounds
    alternating in one process. Latent sampling only (no decoding)."""
    import jax
    import numpy as np

    from learners.maze_vq import sampling

    machine.header("maze prior-sampling", f"run {args.run}, k {args.k}", jax_info=True)
    model = sampling.load_maze_vq(args.run)
    net, params = model.prior_learner.network, model.prior_state.params
    c = net.config
    rng = np.random.default_rng(0)
    prefix = rng.integers(0, c.num_codes, (1, args.t0, c.num_codebooks)).astype(np.int32)
    actions = rng.integers(0, c.num_actions, (1, args.t)).astype(np.int32)
    prefill_fill = sampling._fill

    def step_by_step_fill(network, params, tokens, known, keys, temperature, num_prefix=0):
        return prefill_fill(network, params, tokens, known, keys, temperature, 0)

    def timed(fill):
        sampling._fill = fill
        jax.clear_caches()  # retrace with this fill
        key = jax.random.PRNGKey(0)

        def run():
            out = sampling.sample_latents(net, params, prefix, actions, key, args.k, 1.0)
            return jax.block_until_ready(out["latents"])

        run()
        t0 = time.perf_counter()
        run()
        return time.perf_counter() - t0

    variants = {"prefill": prefill_fill, "step_by_step": step_by_step_fill}
    times = {name: [] for name in variants}
    try:
        for _ in range(args.rounds):
            for name, fill in variants.items():
                times[name].append(timed(fill))
    finally:
        sampling._fill = prefill_fill
    frames = args.k * (args.t - args.t0)
    row = {"k": args.k, "T0": args.t0, "T": args.t}
    for name, v in times.items():
        row[f"{name}_s"] = round(statistics.median(v), 3)
        row[f"{name}_frames_per_s"] = round(frames / statistics.median(v), 1)
    row["speedup"] = round(row["step_by_step_s"] / row["prefill_s"], 2)
    print(json.dumps(row), flush=True)
    return row


# ------------------------------------------------------------------------ track

_DONE = re.compile(r"^\[\d+/\d+\] (\S+): .* in ([\d.]+) s$")  # "done in", or a result
_TOTAL = re.compile(r"complete in ([\d.]+) s")


def _code_env(code_dir: str) -> dict:
    env = dict(os.environ, PYTHONPATH=code_dir)
    env.setdefault("MUJOCO_GL", "egl")
    env.setdefault("PYOPENGL_PLATFORM", "egl")
    env.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    return env


def _module_file(code_dir: str) -> str:
    """Where ``pipeline.maze_track`` is imported from when run in ``code_dir``."""
    return subprocess.check_output(
        [
            sys.executable,
            "-c",
            "import pipeline.maze_track as m, learners.maze_vq as v; print(m.__file__, v.__file__)",
        ],
        cwd=code_dir,
        env=_code_env(code_dir),
        text=True,
    ).strip()


def _track_once(code_dir: str, config: str, stages: str, sets: list[str]) -> dict[str, float]:
    """Seconds per stage (and ``total``, ``wall``) of one fresh tiny track run."""
    work = tempfile.mkdtemp(prefix="bench_maze_track_")
    cmd = [sys.executable, "-m", "pipeline.maze_track", "--config", config]
    cmd += ["--workdir", os.path.join(work, "w"), "--stages", stages]
    for s in sets:
        cmd += ["--set", s]
    try:
        t0 = time.perf_counter()
        out = subprocess.run(
            cmd, cwd=code_dir, env=_code_env(code_dir), capture_output=True, text=True
        )
        wall = time.perf_counter() - t0
        if out.returncode != 0:
            logs = os.path.join(work, "w", "logs")
            tail = ""
            if os.path.isdir(logs):
                for name in sorted(os.listdir(logs)):
                    tail += f"--- {name}\n" + open(os.path.join(logs, name)).read()[-2000:]
            raise RuntimeError(f"{code_dir}: {cmd} failed:\n{out.stdout}\n{out.stderr}\n{tail}")
        times = {}
        for line in out.stdout.splitlines():
            if m := _DONE.match(line):
                times[m.group(1)] = float(m.group(2))
            elif m := _TOTAL.search(line):
                times["total"] = float(m.group(1))
        times["wall"] = round(wall, 1)
        return times
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _track_args(p):
    p.add_argument(
        "--code-dir",
        action="append",
        default=None,
        help="checkout whose code runs the track (repeatable; default this checkout); "
        "run with PYTHONPATH=DIR from inside DIR",
    )
    p.add_argument("--config", default="configs/maze_track.py:tiny")
    p.add_argument("--stages", default="collect,dataset,frame,codes,state")
    p.add_argument("--set", action="append", default=[], help="passed to pipeline.maze_track")
    p.add_argument("--rounds", type=int, default=1)


def track(args) -> dict:
    """The maze track's stages, timed per code checkout in alternating rounds.

    Each round runs ``python -m pipeline.maze_track --config CONFIG --stages STAGES`` on a
    fresh workdir once per ``--code-dir`` (real subprocesses: collection, Beam job,
    learners), and reads the seconds of each stage from its ``done in`` lines. Prints
    every round, then the median per stage and checkout and its ratio to the first
    checkout's (above 1: slower than the first)."""
    dirs = [os.path.abspath(d) for d in (args.code_dir or [REPO_ROOT])]
    machine.header("maze track", f"{args.config}, stages {args.stages}, {args.rounds} round(s)")
    for d in dirs:
        rev = subprocess.run(
            ["git", "-C", d, "rev-parse", "--short", "HEAD"], capture_output=True, text=True
        ).stdout.strip()
        print(json.dumps({"code_dir": d, "rev": rev, "imports": _module_file(d)}), flush=True)
    runs = {d: [] for d in dirs}
    for r in range(args.rounds):
        for d in dirs:
            times = _track_once(d, args.config, args.stages, args.set)
            runs[d].append(times)
            print(
                json.dumps({"round": r, "code_dir": d, **times, "load1": machine.load1()}),
                flush=True,
            )
    keys = [k for k in runs[dirs[0]][0] if all(k in t for ts in runs.values() for t in ts)]
    medians = {
        d: {k: round(statistics.median(t[k] for t in ts), 1) for k in keys}
        for d, ts in runs.items()
    }
    summary = {"medians": medians}
    base = medians[dirs[0]]
    for d in dirs[1:]:
        summary[f"ratio {d} / {dirs[0]}"] = {
            k: round(medians[d][k] / base[k], 3) if base[k] else None for k in keys
        }
    print(json.dumps(summary, indent=1), flush=True)
    return summary


COMMANDS = {
    "env": (_env_args, env),
    "prior-sampling": (_prior_args, prior_sampling),
    "track": (_track_args, track),
}


def main(argv=None):
    return machine.cli("python -m bench.maze", __doc__.split("\n\n")[0], COMMANDS, "env", argv)


if __name__ == "__main__":
    main()
