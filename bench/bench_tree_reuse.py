"""Search time with a fresh tree per search, a reused tree, and a reused tree on huge pages.

The cpu_small VQHybrid network (the committed checkpoint), neutral chance mode, 32
chance candidates, the XLA:CPU runtime the agents pick. Three compiled searches of
the same roots, timed in alternating rounds (the order rotates every round) so all
three see the same machine state:

* ``fresh``: every search allocates, zero-fills and faults in its tree.
* ``reused``: each search writes into the last one's tree (``tree_workspace``
  donated, ``actors.mcts.tree_reuse``), on 4 KB pages.
* ``reused_huge``: the same, with the workspace moved onto 2 MB pages once
  (``actors.mcts.huge_pages``), as the agents run on Linux.

Prints medians, each round's ratio to ``fresh`` and the three searches' agreement.

    python bench/bench_tree_reuse.py [--runs 16/800 64/800] [--rounds 8]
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

from bench import bench_mcts_model as model  # noqa: E402
from bench.machine import steal_seconds  # noqa: E402

MODES = {
    "fresh": {"reuse_tree": False},
    "reused": {"reuse_tree": True, "huge_pages": False},
    "reused_huge": {"reuse_tree": True, "huge_pages": True},
}


def _parse_run(spec: str) -> tuple[int, int]:
    try:
        batch, sims = (int(x) for x in spec.split("/"))
    except ValueError:
        raise SystemExit(f"--runs takes B/sims pairs such as 16/800, got {spec!r}") from None
    if batch < 1 or sims < 1:
        raise SystemExit(f"--runs needs B and sims >= 1, got {spec!r}")
    return batch, sims


def run_row(bundle, fns, batch: int, sims: int, rounds: int) -> dict:
    from actors import mcts

    _, obs, legal = model.positions(batch)
    root = bundle.root(obs)
    args = (bundle.params, jax.random.PRNGKey(0), root.prior_logits, root.value)
    args += (root.embedding, jnp.asarray(~legal))
    searches = {
        name: model.search_fn(
            fns,
            sims,
            mcts.stochastic_muzero_policy,
            chance_mode="neutral",
            dirichlet_fraction=0.0,
            **options,
        )
        for name, options in MODES.items()
    }
    counts = {}
    for name, search in searches.items():  # compile, then one warm call each
        jax.block_until_ready(search(*args))
        counts[name] = np.asarray(search(*args).visit_counts)
    times = {name: [] for name in searches}
    names = list(searches)
    s0 = steal_seconds()
    for r in range(rounds):
        for name in names[r % 3 :] + names[: r % 3]:
            t0 = time.perf_counter()
            jax.block_until_ready(searches[name](*args))
            times[name].append(time.perf_counter() - t0)
    row = {
        "B": batch,
        "sims": sims,
        "same_visit_counts": all(np.array_equal(counts["fresh"], c) for c in counts.values()),
        "huge_page_mb": round(searches["reused_huge"].huge_page_bytes / 2**20, 1),
        "steal_s": round(steal_seconds() - s0, 2),
    }
    for name, ts in times.items():
        row[f"{name}_s"] = round(statistics.median(ts), 4)
        row[f"{name}_s_rounds"] = [round(t, 3) for t in ts]
    for name in ("reused", "reused_huge"):
        ratios = [f / t for f, t in zip(times["fresh"], times[name], strict=True)]
        row[f"{name}_speedup"] = round(statistics.median(ratios), 3)
        row[f"{name}_speedup_rounds"] = [round(x, 3) for x in ratios]
    return row


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", nargs="+", default=["16/800", "64/800"], help="B/sims")
    p.add_argument("--rounds", type=int, default=8)
    args = p.parse_args(argv)
    if args.rounds < 1:
        p.error(f"--rounds must be >= 1, got {args.rounds}")
    runs = [_parse_run(spec) for spec in args.runs]
    bundle, source = model.load_bundle(model.PRETRAINED)
    print(json.dumps(model.run_header(source)), flush=True)
    fns = bundle.stochastic_fns(32)
    rows = []
    for batch, sims in runs:
        rows.append(run_row(bundle, fns, batch, sims, args.rounds))
        print(json.dumps(rows[-1]), flush=True)
    return rows


if __name__ == "__main__":
    main()
