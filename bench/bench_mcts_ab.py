"""Search time of this checkout's ``actors.mcts`` against an older revision's, in one process.

Loads ``actors/mcts/search.py`` and ``expansion.py`` of ``--old-rev`` (``git show``)
as stand-in modules, builds the same jitted search (cpu_small VQHybrid network,
neutral chance mode, 32 chance candidates) with both, and times them in
alternating rounds, so both see the same machine state. Prints medians.

    python bench/bench_mcts_ab.py --old-rev 44e4086 --runs 1/100 16/100 64/100 1/800
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from actors.mcts import expansion as new_expansion  # noqa: E402
from actors.mcts import policies  # noqa: E402
from actors.mcts import search as new_search  # noqa: E402
from bench.bench_mcts_model import PRETRAINED, load_bundle, positions, search_fn  # noqa: E402
from bench.machine import describe  # noqa: E402


def old_modules(rev: str):
    """(search, expansion) modules of ``rev``; the old search imports the old expansion."""
    tmp = tempfile.mkdtemp(prefix="mcts_ab_")
    mods = {}
    for name in ("expansion", "search"):
        src = subprocess.check_output(["git", "-C", ROOT, "show", f"{rev}:actors/mcts/{name}.py"])
        path = os.path.join(tmp, f"{name}_old.py")
        text = src.decode()
        if name == "search":
            text = text.replace(
                "from actors.mcts import base, expansion, selection",
                "from actors.mcts import base, selection\nimport expansion_old as expansion",
            )
        with open(path, "w") as fh:
            fh.write(text)
        spec = importlib.util.spec_from_file_location(f"{name}_old", path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[f"{name}_old"] = module
        spec.loader.exec_module(module)
        mods[name] = module
    return mods["search"], mods["expansion"]


def build(bundle, fns, batch: int, sims: int):
    _, obs, legal = positions(batch)
    root = bundle.root(obs)

    run = search_fn(fns, sims, chance_mode="neutral", dirichlet_fraction=0.0)
    args = (bundle.params, jax.random.PRNGKey(0), root.prior_logits, root.value)
    args += (root.embedding, jnp.asarray(~legal))
    jax.block_until_ready(run(*args))  # compiles with the modules installed now
    return run, args


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--old-rev", required=True)
    p.add_argument("--runs", nargs="*", default=["1/100", "16/100", "64/100"], help="B/sims")
    p.add_argument("--rounds", type=int, default=5)
    args = p.parse_args(argv)
    bundle, source = load_bundle(PRETRAINED)
    fns = bundle.stochastic_fns(32)
    old_search, old_expansion = old_modules(args.old_rev)
    print(json.dumps({"machine": describe(), "jax": jax.__version__, "model": source}))
    for spec in args.runs:
        batch, sims = (int(x) for x in spec.split("/"))
        runs = {}
        for name, (srch, expn) in {
            args.old_rev: (old_search, old_expansion),
            "this checkout": (new_search, new_expansion),
        }.items():
            policies.search, policies.expansion = srch, expn
            runs[name] = build(bundle, fns, batch, sims)
        policies.search, policies.expansion = new_search, new_expansion
        times = {k: [] for k in runs}
        for _ in range(args.rounds):
            for k, (run, a) in runs.items():
                t0 = time.perf_counter()
                jax.block_until_ready(run(*a))
                times[k].append(time.perf_counter() - t0)
        med = {k: statistics.median(v) for k, v in times.items()}
        old, new = med[args.old_rev], med["this checkout"]
        row = {"B": batch, "sims": sims, "old_s": round(old, 4), "new_s": round(new, 4)}
        row["speedup"] = round(old / new, 3)
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
