"""Search and network alone on XLA:CPU's two runtimes, side by side in one process.

Same cpu_small VQHybrid network, positions and budgets as ``bench_mcts_model.py``;
for each B / S the search (``actors.mcts.stochastic_muzero_policy``, neutral, 32
chance candidates) and the network-alone replay of its calls are compiled twice,
on the default (thunk) runtime and on the legacy one
(``actors.mcts.cpu.runtime.LEGACY_OPTIONS``), and timed in alternating rounds.
Prints one JSON line per configuration: medians, the legacy speed-up, whether
both runtimes chose the same actions, and what ``actors.mcts.cpu.runtime_for`` picks for that B.

    python bench/bench_xla_runtime.py [--runs 1/100 16/100 64/100] [--rounds 3]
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
import numpy as np  # noqa: E402

from bench.bench_mcts_model import (  # noqa: E402
    PRETRAINED,
    call_plan,
    load_bundle,
    network_alone_fn,
    positions,
    run_header,
    search_fn,
)

RUNTIMES = ("default", "legacy")


def compare(bundle, fns, batch: int, sims: int, rounds: int) -> dict:
    from actors.mcts import cpu

    _, obs, legal = positions(batch)
    root = bundle.root(obs)
    key = jax.random.PRNGKey(0)
    args = (bundle.params, key, root.prior_logits, root.value, root.embedding, jnp.asarray(~legal))
    searches, nets, outs = {}, {}, {}
    for runtime in RUNTIMES:
        searches[runtime] = search_fn(
            fns, sims, None, runtime, chance_mode="neutral", dirichlet_fraction=0.0
        )
        outs[runtime] = jax.block_until_ready(searches[runtime](*args))  # compile
    plan = call_plan(outs["default"])
    for runtime in RUNTIMES:
        nets[runtime] = [network_alone_fn(fns, key, *p, runtime) for p in plan]
        for fn in nets[runtime]:
            jax.block_until_ready(fn(bundle.params, root.embedding))
    times = {r: {"search": [], "net": []} for r in RUNTIMES}
    for _ in range(rounds):
        for runtime in RUNTIMES:
            t0 = time.perf_counter()
            jax.block_until_ready(searches[runtime](*args))
            times[runtime]["search"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            for fn in nets[runtime]:
                jax.block_until_ready(fn(bundle.params, root.embedding))
            times[runtime]["net"].append(time.perf_counter() - t0)
    row = {
        "B": batch,
        "sims": sims,
        "same_actions": bool(np.array_equal(outs["default"].action, outs["legacy"].action)),
        "picked": cpu.runtime_for(batch, jax.default_backend()),
    }
    for runtime, t in times.items():
        search, net = statistics.median(t["search"]), statistics.median(t["net"])
        row[runtime] = {
            "search_s": round(search, 4),
            "sims_per_s": round(batch * sims / search, 1),
            "network_alone_s": round(net, 4),
            "outside_network": round(
                statistics.median(1 - n / s for s, n in zip(t["search"], t["net"], strict=True)),
                3,
            ),
        }
    row["legacy_speedup"] = round(row["default"]["search_s"] / row["legacy"]["search_s"], 3)
    return row


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default=PRETRAINED)
    p.add_argument("--runs", nargs="*", default=["1/100", "16/100", "64/100"])
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args(argv)
    bundle, source = load_bundle(args.checkpoint)
    print(json.dumps(run_header(source)), flush=True)
    fns = bundle.stochastic_fns(32)
    for run in args.runs:
        batch, sims = (int(x) for x in run.split("/"))
        print(json.dumps(compare(bundle, fns, batch, sims, args.rounds)), flush=True)


if __name__ == "__main__":
    main()
