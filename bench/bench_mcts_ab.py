"""Search time of this checkout's ``actors.mcts`` against an older revision's, in one process.

Loads the ``actors/mcts`` modules of ``--old-rev`` (``git show``; tree, expansion,
search, policies and what they import) as stand-in modules, builds the same jitted
search (cpu_small VQHybrid network, neutral chance mode, 32 chance candidates)
with both policies, and times them in alternating rounds, so both see the same
machine state. Prints medians and each round's ratio. Both are built by
``bench_mcts_model.search_fn`` (``actors.mcts.cpu.BatchJit``, as the agents).

    python bench/bench_mcts_ab.py --old-rev 44e4086 --runs 1/100 16/100 64/100 1/800
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from actors.mcts import policies  # noqa: E402
from bench.bench_mcts_model import (  # noqa: E402
    PRETRAINED,
    load_bundle,
    positions,
    run_header,
    search_fn,
)

# actors/mcts modules an older revision's policy is rebuilt from, in import order.
_MODULES = (
    "base",
    "qtransforms",
    "primitives",
    "control_flow",
    "selection",
    "tree",
    "expansion",
    "search",
    "policies",
)
_IMPORT = re.compile(r"^from actors\.mcts import (.+)$", re.M)


def _rewire(text: str, loaded: dict) -> str:
    """Points ``from actors.mcts import x[ as y], ...`` at the already loaded old copies."""

    def one(match):
        lines = []
        for item in match.group(1).split(","):
            name, _, alias = item.strip().partition(" as ")
            alias = alias or name
            if name in loaded:
                lines.append(f"import {loaded[name].__name__} as {alias}")
            elif importlib.util.find_spec(f"actors.mcts.{name}") is None:
                # a module since moved into the CPU layer (e.g. top_k_logsumexp)
                lines.append(f"from actors.mcts.cpu import {name} as {alias}")
            else:
                lines.append(f"from actors.mcts import {name} as {alias}")
        return "\n".join(lines)

    return _IMPORT.sub(one, text)


def old_modules(rev: str) -> dict:
    """``actors.mcts`` modules of ``rev`` by name (those in ``_MODULES`` that ``rev``
    has), each importing the others' old copies."""
    tmp = tempfile.mkdtemp(prefix="mcts_ab_")
    sys.path.insert(0, tmp)
    tag = re.sub(r"\W", "_", rev)
    loaded = {}
    for name in _MODULES:
        try:
            src = subprocess.check_output(
                ["git", "-C", ROOT, "show", f"{rev}:actors/mcts/{name}.py"],
                stderr=subprocess.DEVNULL,
            )
        except subprocess.CalledProcessError:
            continue  # not in that revision: the current module serves both
        module_name = f"mcts_{tag}_{name}"
        path = os.path.join(tmp, f"{module_name}.py")
        with open(path, "w") as fh:
            fh.write(_rewire(src.decode(), loaded))
        spec = importlib.util.spec_from_file_location(module_name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[module_name] = module
        spec.loader.exec_module(module)
        loaded[name] = module
    return loaded


def build(bundle, fns, batch: int, sims: int, policy):
    _, obs, legal = positions(batch)
    root = bundle.root(obs)

    run = search_fn(fns, sims, policy, chance_mode="neutral", dirichlet_fraction=0.0)
    args = (bundle.params, jax.random.PRNGKey(0), root.prior_logits, root.value)
    args += (root.embedding, jnp.asarray(~legal))
    jax.block_until_ready(run(*args))  # compiles with the modules installed now
    return run, args


def _agreement(old, new) -> dict:
    """How far the two searches' outputs are apart: roots with the same action, the
    largest visit-count difference and the largest root-value difference."""
    old, new = jax.device_get((old, new))
    return {
        "same_action": float(np.mean(old.action == new.action)),
        "max_visit_diff": int(np.max(np.abs(old.visit_counts - new.visit_counts))),
        "max_value_diff": float(np.max(np.abs(old.value - new.value))),
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--old-rev", required=True)
    p.add_argument("--runs", nargs="*", default=["1/100", "16/100", "64/100"], help="B/sims")
    p.add_argument("--rounds", type=int, default=5)
    args = p.parse_args(argv)
    bundle, source = load_bundle(PRETRAINED)
    fns = bundle.stochastic_fns(32)
    old_policy = old_modules(args.old_rev)["policies"].stochastic_muzero_policy
    print(json.dumps(run_header(source)), flush=True)
    for spec in args.runs:
        batch, sims = (int(x) for x in spec.split("/"))
        runs = {
            args.old_rev: build(bundle, fns, batch, sims, old_policy),
            "this checkout": build(bundle, fns, batch, sims, policies.stochastic_muzero_policy),
        }
        row = {"B": batch, "sims": sims, **_agreement(*(run(*a) for run, a in runs.values()))}
        times = {k: [] for k in runs}
        for _ in range(args.rounds):
            for k, (run, a) in runs.items():
                t0 = time.perf_counter()
                jax.block_until_ready(run(*a))
                times[k].append(time.perf_counter() - t0)
        med = {k: statistics.median(v) for k, v in times.items()}
        old, new = med[args.old_rev], med["this checkout"]
        row.update(old_s=round(old, 4), new_s=round(new, 4))
        row["speedup"] = round(old / new, 3)
        row["speedup_rounds"] = [
            round(o / n, 3)
            for o, n in zip(times[args.old_rev], times["this checkout"], strict=True)
        ]
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
