"""Where a batched search's time outside the network goes, measured by subtraction.

Runs ``actors.mcts.stochastic_muzero_policy`` once (cpu_small VQHybrid network,
neutral chance mode, 32 chance candidates) and records, per simulation, which
roots expanded with which function, from which parent, by which action. It then
times, in alternating rounds of one process:

* ``search``: the search itself;
* ``replay``: the recorded calls alone, through the same ``expansion.expand`` (inputs
  gathered from a ``[B, N, ...]`` buffer, sub-batch buckets, child slots from the
  logits, outputs written into node ``sim + 1``), without traversal or backup;
* ``replay_stub_slots``: the same with the child slots (top-k of the 4,672 move
  logits, the softmax normaliser) replaced by a stub that keeps every network
  output alive;
* ``network_alone``: the network calls of the plan back to back
  (``bench_mcts_model.network_alone_fn``, the reference of the overhead share).

Differences: ``search - replay`` = traversal, backup, node writes and the work done
once per search (tree initialisation, root summary, sampling); ``replay -
replay_stub_slots`` = child slots; ``replay_stub_slots - network_alone`` = the
expansion's own gathers, buckets and control flow.

    python bench/bench_mcts_breakdown.py --batch 64 --sims 100 --rounds 5
"""

from __future__ import annotations

import argparse
import functools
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

CHANCE_CANDIDATES = 32
TOP_K = 16  # stochastic_muzero_policy's default


def recorded_plan(tree):
    """Per-simulation ``[S, B]`` arrays from a finished search tree: roots that expanded
    a chance node (decision call), a decision node (chance call), their parents and
    the expanded edge's action or code (node ``i + 1`` was created by simulation ``i``)."""
    parents = np.asarray(tree.parents)[:, 1:]
    is_chance = np.asarray(tree.is_chance)[:, 1:]
    expanded = parents >= 0
    return {
        "need_dec": jnp.asarray(expanded & is_chance).T,
        "need_ch": jnp.asarray(expanded & ~is_chance).T,
        "parent": jnp.asarray(np.maximum(parents, 0)).T,
        "action": jnp.asarray(np.maximum(np.asarray(tree.action_from_parent)[:, 1:], 0)).T,
    }


def _stub_slots(fn, is_decision, num_slots, params, key, action, embedding):
    """``fn``'s NewNode with constant child slots; every network output stays computed."""
    from actors.mcts import expansion

    out, nxt = fn(params, key, action, embedding)
    logits = out.chance_logits if is_decision else out.action_logits
    value = out.afterstate_value if is_decision else out.value
    keep = jax.lax.optimization_barrier(logits).reshape(-1)[0]
    rows = logits.shape[0]
    return expansion.NewNode(
        prior=jnp.zeros((rows, num_slots), value.dtype) + 0 * keep,
        action=jnp.zeros((rows, num_slots), jnp.int32),
        value=value,
        reward=jnp.zeros_like(value) if is_decision else out.reward,
        discount=jnp.ones_like(value) if is_decision else out.discount,
        embedding=nxt,
    )


def replay_fn(fns, batch: int, sims: int, stub_slots: bool):
    """Jitted ``(params, root state, plan) -> scalar``: the plan's calls through
    ``expansion.expand`` (four buckets, as the policy picks for B >= 16)."""
    from actors.mcts import expansion, policies

    slots = max(TOP_K, CHANCE_CANDIDATES)
    buckets = policies.default_num_buckets(batch, None)
    if stub_slots:
        dec_fn = functools.partial(_stub_slots, fns.decision_fn, True, slots)
        ch_fn = functools.partial(_stub_slots, fns.chance_fn, False, slots)
    else:
        dec_fn = functools.partial(
            expansion.decision_edge_to_chance, fns.decision_fn, num_slots=slots
        )
        ch_fn = functools.partial(
            expansion.chance_edge_to_decision, fns.chance_fn, num_slots=slots, top_k=TOP_K
        )

    def replay(params, state, plan):
        emb = fns.root_embedding(state)
        key = jax.random.PRNGKey(0)

        def nodes(x):
            return jnp.zeros((batch, sims + 1) + x.shape[1:], x.dtype).at[:, 0].set(x)

        buf = jax.tree_util.tree_map(nodes, emb)

        def body(i, carry):
            buf, rows, acc = carry
            args = (params, key, plan["action"][i], plan["parent"][i], buf)
            d, _, rows = expansion.expand(plan["need_dec"][i], dec_fn, *args, rows, buckets)
            h, _, rows = expansion.expand(plan["need_ch"][i], ch_fn, *args, rows, buckets)

            def put(x, r):
                return jax.lax.dynamic_update_index_in_dim(x, r, i + 1, 1)

            buf = jax.tree_util.tree_map(put, buf, rows)
            for node in (d, h):  # the search reads every field
                acc += jnp.sum(node.value + node.reward + node.discount)
                acc += jnp.sum(node.prior) + jnp.sum(node.action).astype(acc.dtype)
            return buf, rows, acc

        _, _, acc = jax.lax.fori_loop(0, sims, body, (buf, emb, jnp.zeros((), jnp.float32)))
        return acc

    from actors.mcts.cpu import runtime as cpu_runtime

    return jax.jit(cpu_runtime.with_cpu_primitives(replay))  # the search's CPU primitives


def breakdown(bundle, batch: int, sims: int, rounds: int):
    from actors import mcts
    from actors.mcts.cpu import runtime as cpu_runtime

    runtime = cpu_runtime.runtime_for(batch, jax.default_backend())
    options = cpu_runtime.LEGACY_OPTIONS if runtime == "legacy" else {}
    fns = bundle.stochastic_fns(CHANCE_CANDIDATES)
    _, obs, legal = positions(batch)
    root = bundle.root(obs)
    key = jax.random.PRNGKey(0)
    args = (bundle.params, key, root.prior_logits, root.value, root.embedding, jnp.asarray(~legal))
    search = search_fn(
        fns,
        sims,
        mcts.stochastic_muzero_policy,
        runtime,
        chance_mode="neutral",
        dirichlet_fraction=0.0,
    )
    out = jax.block_until_ready(search(*args))
    plan = recorded_plan(out.search_tree)
    calls = call_plan(out)
    alone = [network_alone_fn(fns, key, size, nd, nc, runtime) for size, nd, nc in calls]
    replay_args = (bundle.params, root.embedding, plan)
    timed = {"search": lambda: search(*args)}
    for name, stub in (("replay", False), ("replay_stub_slots", True)):
        lowered = replay_fn(fns, batch, sims, stub).lower(*replay_args)
        compiled = lowered.compile(compiler_options=options) if options else lowered.compile()
        timed[name] = functools.partial(compiled, *replay_args)
    timed["network_alone"] = lambda: [fn(bundle.params, root.embedding) for fn in alone]
    for fn in timed.values():  # compile and warm up
        jax.block_until_ready(fn())
    times = {name: [] for name in timed}
    for _ in range(rounds):
        for name, fn in timed.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn())
            times[name].append(time.perf_counter() - t0)
    med = {name: statistics.median(v) for name, v in times.items()}
    total = med["search"]
    parts = {
        "tree_and_once_per_search": med["search"] - med["replay"],
        "child_slots": med["replay"] - med["replay_stub_slots"],
        "expansion_machinery": med["replay_stub_slots"] - med["network_alone"],
    }
    return {
        "B": batch,
        "sims": sims,
        "xla_runtime": runtime,
        **{f"{k}_s": round(v, 4) for k, v in med.items()},
        "outside_network": round(1 - med["network_alone"] / total, 3),
        **{f"{k}_share": round(v / total, 3) for k, v in parts.items()},
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--batch", type=int, nargs="+", default=[64])
    p.add_argument("--sims", type=int, nargs="+", default=[100])
    p.add_argument("--rounds", type=int, default=5)
    args = p.parse_args(argv)
    bundle, source = load_bundle(PRETRAINED)
    print(json.dumps(run_header(source)), flush=True)
    for sims in args.sims:
        for batch in args.batch:
            print(json.dumps(breakdown(bundle, batch, sims, args.rounds)), flush=True)


if __name__ == "__main__":
    main()
