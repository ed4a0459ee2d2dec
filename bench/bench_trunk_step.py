"""Trunk training throughput: samples/s and FLOP utilisation of one train step.

    python bench/bench_trunk_step.py [--config cpu_6x64] [--batches 256 512] \
        [--runtimes default legacy] [--steps 20] [--rounds 3]

Times ``TrunkLearner.train_step`` on fixed batches of fixture-game positions
(no data path: see the learner's ``data_wait_fraction`` for that), each
(batch, runtime) compiled once, rounds interleaved. XLA:CPU's two runtimes:
``default`` (thunks, op by op) and ``legacy`` (``xla_cpu_use_thunk_runtime=False``,
one compiled function). FLOPs per step come from XLA's cost analysis;
utilisation is against ``--peak`` FLOP/s. Prints one line per setting with the
median of the rounds.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402

from bench import machine  # noqa: E402
from configs import trunk as trunk_configs  # noqa: E402
from learners.trunk import positions  # noqa: E402
from learners.trunk.learner import TrunkLearner, device_batch  # noqa: E402

FIXTURE = os.path.join(os.path.dirname(os.path.dirname(__file__)), "fixtures/chess/games.pgn")
RUNTIME_OPTIONS = {"default": {}, "legacy": {"xla_cpu_use_thunk_runtime": False}}


def _positive(name):
    def parse(text):
        value = int(text)
        if value < 1:
            raise argparse.ArgumentTypeError(f"{name} must be >= 1, got {value}")
        return value

    return parse


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", default="cpu_6x64")
    p.add_argument("--batches", type=_positive("--batches"), nargs="+", default=[256, 512])
    p.add_argument("--runtimes", nargs="+", default=["default", "legacy"], choices=RUNTIME_OPTIONS)
    p.add_argument("--steps", type=_positive("--steps"), default=20)
    p.add_argument("--rounds", type=_positive("--rounds"), default=3)
    p.add_argument("--peak", type=float, default=2.0e11, help="peak FLOP/s")
    args = p.parse_args()
    print(f"# {machine.describe()}, jax {jax.__version__} {jax.default_backend()}")
    rows = positions.fixed_positions([FIXTURE], max(args.batches))
    settings = {}
    for b in args.batches:
        config = trunk_configs.get_config(args.config)
        config.batch_size = b
        learner = TrunkLearner(config)
        batch = device_batch({k: v[:b] for k, v in rows.items()})
        state = learner.init({k: v[:b] for k, v in rows.items()})
        flops = learner.flops_per_step({k: v[:b] for k, v in rows.items()})
        for rt in args.runtimes:
            fn = jax.jit(learner._train_step).lower(state, batch).compile(RUNTIME_OPTIONS[rt])
            s, _ = fn(state, batch)  # warm
            jax.block_until_ready(s)
            settings[(b, rt)] = (fn, state, batch, flops, [])
    for _ in range(args.rounds):
        for fn, state, batch, _, times in settings.values():
            t0 = time.perf_counter()
            s = state
            for _ in range(args.steps):
                s, m = fn(s, batch)
            jax.block_until_ready(m)
            times.append((time.perf_counter() - t0) / args.steps)
    for (b, rt), (_, _, _, flops, times) in settings.items():
        sec = statistics.median(times)
        util = flops / sec / args.peak if flops else float("nan")
        print(
            f"config {args.config} batch {b} runtime {rt}: {b / sec:.0f} samples/s, "
            f"{sec * 1e3:.0f} ms/step, {flops / b / 1e6:.0f} MFLOP/sample, "
            f"{flops / sec / 1e9:.1f} GFLOP/s, utilisation {util:.3f} "
            f"(rounds {', '.join(f'{b / t:.0f}' for t in times)})"
        )


if __name__ == "__main__":
    main()
