"""Maze prior sampling: the known prefix as one prefill pass vs position by position.

Samples ``k`` continuations of one random ``T0``-step prefix to ``T`` steps with the
committed cpu_small VQ model's prior (``learners.maze_vq.sampling.sample_latents``,
sliding windows), once with ``MazeTransformer.prefill`` for every window's known
steps (the default) and once with the prefix run step by step, alternating rounds
in one process. Latent sampling only (no decoding).

    python bench/bench_maze_prior_sampling.py [--run pretrained/maze_vq_cpu_small] [--k 16]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from bench.machine import describe  # noqa: E402
from learners.maze_vq import sampling  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", default="pretrained/maze_vq_cpu_small")
    p.add_argument("--k", type=int, default=16)
    p.add_argument("--t0", type=int, default=16)
    p.add_argument("--t", type=int, default=128)
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args(argv)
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

    print(json.dumps({"machine": describe(), "jax": jax.__version__, "run": args.run}))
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


if __name__ == "__main__":
    main()
