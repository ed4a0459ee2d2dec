"""The search's own cost per simulation, measured with a near-free stand-in network.

``bench_mcts_model.py`` gives the share of time outside the network as search minus
network alone; on this host that share moves by several points between runs because
the network's speed drifts (BENCHMARKS.md, "MCTS search", sessions 12-13). Here the
cpu_small VQHybrid network is replaced by :class:`StandInFns`: recurrent functions of
the same input and output shapes (16 KB states, 32 chance candidates of 2 codes, 4,672
move logits drawn from fixed Gaussian tables, values from a hash of the edge) that cost
almost nothing, so ``(search - stand-in alone) / simulations`` is the machinery's own
time per simulation: traversal, expansion gathers and buckets, child slots, node
writes, backup, tree allocation. Tree shapes differ from the real network's (other
values and priors); the call plan is printed.

    python bench/bench_mcts_machinery.py [--batch 16 64] [--sims 800] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from actors.mcts import base  # noqa: E402
from bench import bench_mcts_model as model  # noqa: E402


class StandInFns:
    """Recurrent functions with the shapes of ``ModelBundle.stochastic_fns(32)``'s, at
    almost no cost: chance logits ``[B, 32]`` and move logits ``[B, 4672]`` are rows of
    fixed Gaussian tables picked by a hash of the edge, values ``[B]`` in [-0.3, 0.3]."""

    def __init__(self, real, seed: int = 0):
        rng = np.random.default_rng(seed)
        self.real = real
        self.code_logits = jnp.asarray(1.5 * rng.normal(size=(64, 32)), jnp.float32)
        self.codes = jnp.asarray(rng.integers(0, 8, size=(64, 32, 2)), jnp.int32)
        self.move_logits = jnp.asarray(2.5 * rng.normal(size=(16, 4672)), jnp.float32)

    def root_embedding(self, state):
        return self.real.root_embedding(state)

    def decision_fn(self, params, key, action, emb):
        state = emb["state"]
        h = (action * 40503 + 17) % 64
        value = 0.3 * jnp.sin(h.astype(jnp.float32) + state[:, 0, 0, 0])
        out = base.DecisionRecurrentFnOutput(
            chance_logits=self.code_logits[h], afterstate_value=value
        )
        return out, dict(emb, state=state * 0.999, codes=self.codes[h])

    def chance_fn(self, params, key, slot, emb):
        state = emb["state"]
        codes = emb["codes"][jnp.arange(slot.shape[0]), slot]
        h = (slot * 7 + codes[:, 0]) % 16
        value = 0.3 * jnp.cos(1.7 * h.astype(jnp.float32) + state[:, 0, 0, 1])
        out = base.ChanceRecurrentFnOutput(
            action_logits=self.move_logits[h],
            value=value,
            reward=jnp.zeros_like(value),
            discount=jnp.ones_like(value),
        )
        nxt = state * 0.999 + 1e-3 * codes[:, :1, None, None].astype(state.dtype)
        return out, dict(emb, state=nxt, codes=jnp.zeros_like(emb["codes"]))


def machinery_row(bundle, fns, batch: int, sims: int, repeats: int) -> dict:
    """Search with ``fns`` and the stand-in calls alone, in alternating rounds."""
    from actors import mcts
    from actors.mcts import cpu

    _, obs, legal = model.positions(batch)
    root = bundle.root(obs)
    key = jax.random.PRNGKey(0)
    run = model.search_fn(
        fns,
        sims,
        mcts.stochastic_muzero_policy,
        chance_mode="neutral",
        dirichlet_fraction=0.0,
    )
    args = (bundle.params, key, root.prior_logits, root.value, root.embedding, jnp.asarray(~legal))
    plan = model.call_plan(jax.block_until_ready(run(*args)))
    runtime = cpu.runtime_for(batch, jax.default_backend())
    alone = [model.network_alone_fn(fns, key, size, nd, nc, runtime) for size, nd, nc in plan]
    walls, nets, steals = model.side_by_side(
        run, args, alone, bundle.params, root.embedding, repeats
    )
    per_sim = [(w - n) / sims * 1e3 for w, n in zip(walls, nets, strict=True)]
    return {
        "B": batch,
        "sims": sims,
        "search_s": round(statistics.median(walls), 4),
        "stand_in_alone_s": round(statistics.median(nets), 4),
        "machinery_ms_per_sim": round(statistics.median(per_sim), 3),
        "machinery_ms_per_sim_rounds": [round(x, 3) for x in per_sim],
        "steal_s_rounds": [round(x, 2) for x in steals],
        "call_plan": plan,
        "xla_runtime": runtime,
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--batch", type=int, nargs="*", default=[16, 64])
    p.add_argument("--sims", type=int, nargs="*", default=[800])
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args(argv)
    for name in ("batch", "sims"):
        bad = [v for v in getattr(args, name) if v < 1]
        if bad or not getattr(args, name):
            p.error(f"--{name} needs values >= 1, got {getattr(args, name)}")
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")
    bundle, source = model.load_bundle(model.PRETRAINED)
    print(
        json.dumps(model.run_header(source + " (shapes only: a stand-in network runs)")), flush=True
    )
    fns = StandInFns(bundle.stochastic_fns(32))
    rows = []
    for sims in args.sims:
        for batch in args.batch:
            rows.append(machinery_row(bundle, fns, batch, sims, args.repeats))
            print(json.dumps(rows[-1]), flush=True)
    return rows


if __name__ == "__main__":
    main()
