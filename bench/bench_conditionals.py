"""Cost of a network call under ``jax.lax.cond`` vs ``actors.mcts.cpu.control_flow.run_if``.

XLA:CPU (jax 0.4.34) runs convolutions inside ``cond`` branches without its
intra-op thread pool; ``run_if`` (a while loop of zero or one trips) keeps it.
This times ``R`` decision calls of the cpu_small VQHybrid network on ``B`` rows,
inline, under ``lax.cond`` and under ``run_if`` (the predicate is always true but
only known at run time), in one process, rounds alternating.

    python bench/bench_conditionals.py [--batch 16 64] [--calls 100] [--rounds 5]

Run it again with ``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false``: the three
then take the same time.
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
import jax.numpy as jnp  # noqa: E402

from actors.mcts.cpu import control_flow  # noqa: E402
from bench.bench_mcts_model import PRETRAINED, load_bundle, positions  # noqa: E402
from bench.machine import describe  # noqa: E402


def calls_fn(fns, size: int, calls: int, mode: str):
    """Jitted ``(params, state) -> scalar``: ``calls`` chained decision calls."""
    key = jax.random.PRNGKey(0)

    @jax.jit
    def run(params, state):
        emb = fns.root_embedding(state[:size])

        def body(i, carry):
            e, acc = carry
            act = (jnp.arange(size) * 97 + i) % 4672

            def call(params, act, e):
                return fns.decision_fn(params, key, act, e)

            if mode == "inline":
                out, after = call(params, act, e)
            else:
                pred = acc > -1e30  # always true, not known at compile time
                shapes = jax.eval_shape(call, params, act, e)
                default = jax.tree_util.tree_map(jnp.zeros_like, shapes)
                if mode == "lax.cond":
                    out, after = jax.lax.cond(pred, call, lambda *_: default, params, act, e)
                else:
                    out, after = control_flow.run_if(pred, call, default, (params, act, e))
            e = jax.tree_util.tree_map(lambda a, b: a + 0 * b, e, after)
            return e, acc + jnp.sum(out.afterstate_value)

        return jax.lax.fori_loop(0, calls, body, (emb, 0.0))[1]

    return run


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default=PRETRAINED)
    p.add_argument("--batch", type=int, nargs="*", default=[16, 64])
    p.add_argument("--calls", type=int, default=100)
    p.add_argument("--rounds", type=int, default=5)
    args = p.parse_args(argv)
    bundle, source = load_bundle(args.checkpoint)
    fns = bundle.stochastic_fns(32)
    info = {"machine": describe(), "jax": jax.__version__, "model": source}
    info["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "")
    print(json.dumps(info), flush=True)
    rows = []
    for batch in args.batch:
        _, obs, _ = positions(batch)
        state = bundle.root(obs).embedding
        modes = ("inline", "lax.cond", "run_if")
        fn = {m: calls_fn(fns, batch, args.calls, m) for m in modes}
        for m in modes:  # compile
            jax.block_until_ready(fn[m](bundle.params, state))
        times = {m: [] for m in modes}
        for _ in range(args.rounds):
            for m in modes:
                t0 = time.perf_counter()
                jax.block_until_ready(fn[m](bundle.params, state))
                times[m].append(time.perf_counter() - t0)
        med = {m: statistics.median(v) for m, v in times.items()}
        row = {"B": batch, "calls": args.calls, **{f"{m}_s": round(v, 4) for m, v in med.items()}}
        row["cond_over_inline"] = round(med["lax.cond"] / med["inline"], 3)
        row["run_if_over_inline"] = round(med["run_if"] / med["inline"], 3)
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


if __name__ == "__main__":
    main()
