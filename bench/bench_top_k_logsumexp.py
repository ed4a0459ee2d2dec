"""The child-slot kernel alone: C++ ``top_k_logsumexp`` against XLA's TopK + normaliser.

For each row count, the same ``[rows, M]`` float32 logits (normal, scale 3) go through
``actors.mcts.expansion.slots_from_logits`` compiled twice, once with the C++ kernel
and once with ``VQM_NATIVE_KERNELS=0`` (``jax.lax.top_k`` and the log-sum-exp), on
both XLA:CPU runtimes; rounds alternate. Prints one JSON line per configuration:
medians in ms, the speed-up, and whether both gave the same slots.

    python bench/bench_top_k_logsumexp.py [--rows 16 48 64] [--m 4672] [--k 16]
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

from actors.mcts import expansion  # noqa: E402
from actors.mcts.cpu.runtime import with_cpu_primitives  # noqa: E402
from actors.mcts.cpu.top_k_logsumexp import native_status  # noqa: E402
from bench.machine import describe  # noqa: E402

RUNTIMES = {"default": {}, "legacy": {"xla_cpu_use_thunk_runtime": False}}


def compiled(logits, k: int, native: bool, options: dict):
    """``slots_from_logits`` on the CPU layer, compiled with (or without) the C++ kernel."""
    os.environ["VQM_NATIVE_KERNELS"] = "1" if native else "0"
    fn = jax.jit(with_cpu_primitives(lambda x: expansion.slots_from_logits(x, 32, k)))
    return fn.lower(logits).compile(compiler_options=options or None)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rows", type=int, nargs="+", default=[16, 48, 64])
    p.add_argument("--m", type=int, default=4672)
    p.add_argument("--k", type=int, default=16)
    p.add_argument("--calls", type=int, default=50, help="calls per timed round")
    p.add_argument("--rounds", type=int, default=9)
    args = p.parse_args(argv)
    print(json.dumps({"machine": describe(), "jax": jax.__version__, "kernel": native_status()}))
    rng = np.random.default_rng(0)
    for rows in args.rows:
        logits = (3 * rng.normal(size=(rows, args.m))).astype(np.float32)
        for runtime, options in RUNTIMES.items():
            fns = {
                name: compiled(logits, args.k, name == "native", options)
                for name in ("native", "xla")
            }
            outs = {name: jax.block_until_ready(fn(logits)) for name, fn in fns.items()}
            times = {name: [] for name in fns}
            for _ in range(args.rounds):
                for name, fn in fns.items():
                    t0 = time.perf_counter()
                    for _ in range(args.calls):
                        out = fn(logits)
                    jax.block_until_ready(out)
                    times[name].append((time.perf_counter() - t0) / args.calls * 1e3)
            med = {name: statistics.median(v) for name, v in times.items()}
            row = {"rows": rows, "M": args.m, "k": args.k, "runtime": runtime}
            row.update({f"{name}_ms": round(v, 4) for name, v in med.items()})
            row["speedup"] = round(med["xla"] / med["native"], 2)
            row["same_actions"] = bool((outs["native"][1] == outs["xla"][1]).all())
            prior = np.asarray(outs["native"][0]), np.asarray(outs["xla"][0])
            row["max_prior_rel_diff"] = float(
                np.max(np.abs(prior[0] - prior[1]) / np.maximum(prior[1], 1e-30))
            )
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
