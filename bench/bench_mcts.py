"""Benchmark of the batched stochastic MCTS (actors.mcts) against mctx.stochastic_muzero_policy.

Both searches use the same stand-in chess-sized network (a 9-block 64-channel
residual conv stack over an 8x8x64 latent; policy head 1x1 conv to 73 planes ->
4672 logits, code head over 64 VQ codes, value and reward heads) and the same
simulation budget. Reports simulations/s (B * num_simulations / wall time), the
time of the network alone (the same recurrent calls on batch B, without the
search), the share of time outside the network, and tree memory for B=1024,
800 simulations (from ``jax.eval_shape``, nothing is allocated).

    python bench/bench_mcts.py            # quick grid: B in {1, 16, 64}, 100 simulations
    python bench/bench_mcts.py --full     # B in {1, 16, 64} x simulations in {100, 800}
    python bench/bench_mcts.py --batch 64 --sims 100 --repeats 5
"""

from __future__ import annotations

import argparse
import functools
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import flax.linen as nn  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from actors import mcts  # noqa: E402
from actors.mcts import tree as tree_lib  # noqa: E402
from actors.mcts.cpu import compile_search  # noqa: E402
from bench.machine import describe  # noqa: E402

NUM_ACTIONS = 4672  # 8 x 8 x 73 chess moves
PLANES = 73
NUM_CODES = 64
CHANNELS = 64
BLOCKS = 9


class ResBlock(nn.Module):
    @nn.compact
    def __call__(self, x):
        y = nn.relu(nn.Conv(CHANNELS, (3, 3))(x))
        y = nn.Conv(CHANNELS, (3, 3))(y)
        return nn.relu(x + y)


class Trunk(nn.Module):
    """``[B, 8, 8, 64]`` latent + ``[B, 8, 8, P]`` input planes -> new latent and heads."""

    policy_planes: int  # 73 (state: move logits) or 0 (afterstate: code logits)

    @nn.compact
    def __call__(self, latent, planes):
        x = nn.relu(nn.Conv(CHANNELS, (1, 1))(jnp.concatenate([latent, planes], axis=-1)))
        for _ in range(BLOCKS):
            x = ResBlock()(x)
        pooled = jnp.mean(x, axis=(1, 2))
        value = jnp.tanh(nn.Dense(1)(pooled))[:, 0]
        reward = jnp.tanh(nn.Dense(1)(pooled))[:, 0]
        if self.policy_planes:
            logits = nn.Conv(self.policy_planes, (1, 1))(x).reshape(x.shape[0], -1)
        else:
            logits = nn.Dense(NUM_CODES)(pooled)
        return x, logits, value, reward


afterstate_net = Trunk(policy_planes=0)  # (state, action) -> afterstate, code logits
state_net = Trunk(policy_planes=PLANES)  # (afterstate, code) -> state, move logits


def decision_recurrent_fn(params, rng_key, action, embedding):
    del rng_key
    planes = jax.nn.one_hot(action, NUM_ACTIONS, dtype=embedding.dtype).reshape(-1, 8, 8, PLANES)
    after, code_logits, value, _ = afterstate_net.apply(params["after"], embedding, planes)
    return mcts.DecisionRecurrentFnOutput(chance_logits=code_logits, afterstate_value=value), after


def chance_recurrent_fn(params, rng_key, code, embedding):
    del rng_key
    onehot = jax.nn.one_hot(code, NUM_CODES, dtype=embedding.dtype)
    planes = jnp.broadcast_to(onehot[:, None, None, :], embedding.shape[:3] + (NUM_CODES,))
    state, logits, value, reward = state_net.apply(params["state"], embedding, planes)
    out = mcts.ChanceRecurrentFnOutput(
        action_logits=logits, value=value, reward=reward, discount=jnp.ones_like(value)
    )
    return out, state


def make_params(seed=0):
    k1, k2 = jax.random.split(jax.random.PRNGKey(seed))
    latent = jnp.zeros((1, 8, 8, CHANNELS))
    return {
        "after": afterstate_net.init(k1, latent, jnp.zeros((1, 8, 8, PLANES))),
        "state": state_net.init(k2, latent, jnp.zeros((1, 8, 8, NUM_CODES))),
    }


def make_root(batch, seed=0, num_legal=40):
    rng = np.random.default_rng(seed)
    invalid = np.ones((batch, NUM_ACTIONS), bool)
    for b in range(batch):
        invalid[b, rng.choice(NUM_ACTIONS, num_legal, replace=False)] = False
    root = mcts.RootFnOutput(
        prior_logits=jnp.asarray(rng.normal(size=(batch, NUM_ACTIONS)), jnp.float32),
        value=jnp.zeros((batch,), jnp.float32),
        embedding=jnp.asarray(rng.normal(size=(batch, 8, 8, CHANNELS)), jnp.float32),
    )
    return root, jnp.asarray(invalid)


def policy_fns(num_simulations, top_k):
    ours = functools.partial(
        mcts.stochastic_muzero_policy,
        decision_recurrent_fn=decision_recurrent_fn,
        chance_recurrent_fn=chance_recurrent_fn,
        num_simulations=num_simulations,
        top_k=top_k,
    )
    fns = {"actors.mcts": ours}
    try:
        import mctx

        fns["mctx"] = functools.partial(
            mctx.stochastic_muzero_policy,
            decision_recurrent_fn=decision_recurrent_fn,
            chance_recurrent_fn=chance_recurrent_fn,
            num_simulations=num_simulations,
        )
    except ImportError:
        pass

    def wrap(fn):  # as the agents compile (the XLA:CPU layer on CPU, else jax.jit)
        return compile_search(
            lambda p, k, r, inv: fn(p, k, r, invalid_actions=inv),
            batch_of=lambda *args: args[-1].shape[0],
        )

    return {name: wrap(fn) for name, fn in fns.items()}


@functools.partial(jax.jit, static_argnums=(3, 4))
def network_alone(params, key, embedding, num_decision, num_chance):
    """Calls each recurrent fn the given number of times on batch B (carried, not dead code)."""
    batch = embedding.shape[0]

    def dec_body(i, carry):
        emb, acc = carry
        action = (jnp.arange(batch) * 97 + i) % NUM_ACTIONS
        out, after = decision_recurrent_fn(params, key, action, emb)
        return emb + 1e-3 * after, acc + out.chance_logits.sum()

    def ch_body(i, carry):
        emb, acc = carry
        out, state = chance_recurrent_fn(params, key, (jnp.arange(batch) + i) % NUM_CODES, emb)
        return emb + 1e-3 * state, acc + out.action_logits.sum()

    carry = (embedding, jnp.zeros(()))
    carry = jax.lax.fori_loop(0, num_decision, dec_body, carry)
    carry = jax.lax.fori_loop(0, num_chance, ch_body, carry)
    return carry


def timed(fn, *args, repeats):
    times = []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def machine_info():
    return {
        "machine": describe(),
        "jax": jax.__version__,
        "device": str(jax.devices()[0]),
    }


def memory_report(batch=1024, num_simulations=800, top_k=16):
    """Tree bytes (actors.mcts vs the dense mctx tree) via eval_shape; nothing is allocated."""
    params = make_params()
    root = mcts.RootFnOutput(
        prior_logits=jax.ShapeDtypeStruct((batch, NUM_ACTIONS), jnp.float32),
        value=jax.ShapeDtypeStruct((batch,), jnp.float32),
        embedding=jax.ShapeDtypeStruct((batch, 8, 8, CHANNELS), jnp.float32),
    )
    key = jax.random.PRNGKey(0)
    ours = jax.eval_shape(
        lambda r: (
            mcts.stochastic_muzero_policy(
                params,
                key,
                r,
                decision_recurrent_fn,
                chance_recurrent_fn,
                num_simulations,
                top_k=top_k,
            ).search_tree
        ),
        root,
    )
    emb_bytes = tree_lib.nbytes(ours.embeddings) + tree_lib.nbytes(ours.afterstate_embeddings)
    result = {"ours_total": tree_lib.nbytes(ours), "ours_embeddings": emb_bytes}
    try:
        import mctx
        from mctx._src import base as mctx_base
        from mctx._src import search as mctx_search

        def dense(r):
            padded = r.replace(
                prior_logits=jnp.zeros((batch, NUM_ACTIONS + NUM_CODES)),
                embedding=mctx_base.StochasticRecurrentState(
                    state_embedding=r.embedding,
                    afterstate_embedding=r.embedding,
                    is_decision_node=jnp.ones((batch,), bool),
                ),
            )
            return mctx_search.instantiate_tree_from_root(
                mctx.RootFnOutput(
                    prior_logits=padded.prior_logits, value=r.value, embedding=padded.embedding
                ),
                num_simulations,
                root_invalid_actions=jnp.zeros((batch, NUM_ACTIONS + NUM_CODES)),
                extra_data=None,
            )

        tree = jax.eval_shape(dense, root)
        result["mctx_total"] = tree_lib.nbytes(tree)
        result["mctx_embeddings"] = tree_lib.nbytes(tree.embeddings)
    except ImportError:
        pass
    return result


def main(argv=None):
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--full", action="store_true", help="simulations in {100, 800}")
    parser.add_argument("--batch", type=int, nargs="*", default=[1, 16, 64])
    parser.add_argument("--sims", type=int, nargs="*", default=None)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--mctx-repeats", type=int, default=3)
    parser.add_argument("--top-k", type=int, default=16)
    parser.add_argument("--skip-mctx", action="store_true")
    parser.add_argument("--skip-memory", action="store_true")
    args = parser.parse_args(argv)
    sims_grid = args.sims or ([100, 800] if args.full else [100])

    info = machine_info()
    for k, v in info.items():
        print(f"{k}: {v}")
    params = make_params()
    rows = []
    print(
        "\n| impl | B | sims | wall s (median) | sims/s | network-alone s | outside network "
        "| dec/chance calls | rows evaluated per root-simulation |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for num_sims in sims_grid:
        fns = policy_fns(num_sims, args.top_k)
        if args.skip_mctx:
            fns.pop("mctx", None)
        for batch in args.batch:
            root, invalid = make_root(batch)
            key = jax.random.PRNGKey(1)
            for name, fn in fns.items():
                jax.block_until_ready(fn(params, key, root, invalid))  # compile
                reps = args.mctx_repeats if name == "mctx" else args.repeats
                wall, out = timed(fn, params, key, root, invalid, repeats=reps)
                if name == "mctx":
                    # mctx evaluates both functions on the whole batch every simulation
                    plan = [(batch, num_sims, num_sims)]
                else:
                    hist = {k: np.asarray(v) for k, v in out.call_histogram.items()}
                    plan = [
                        (int(m), int(d), int(c))
                        for m, d, c in zip(
                            hist["sizes"], hist["decision"], hist["chance"], strict=True
                        )
                        if m > 0 and d + c > 0
                    ]
                n_dec = sum(d for _, d, _ in plan)
                n_ch = sum(c for _, _, c in plan)
                net = 0.0
                for m, d, c in plan:
                    net_args = (params, key, root.embedding[:m], d, c)
                    jax.block_until_ready(network_alone(*net_args))
                    net += timed(network_alone, *net_args, repeats=args.repeats)[0]
                evaluated = sum(m * (d + c) for m, d, c in plan) / (batch * num_sims)
                row = dict(
                    impl=name,
                    batch=batch,
                    sims=num_sims,
                    wall=wall,
                    sps=batch * num_sims / wall,
                    net=net,
                    outside=max(0.0, 1 - net / wall),
                    calls=f"{n_dec}/{n_ch}",
                )
                rows.append(row)
                print(
                    f"| {name} | {batch} | {num_sims} | {wall:.3f} | {row['sps']:.0f} | {net:.3f} | "
                    f"{100 * row['outside']:.0f}% | {row['calls']} | {evaluated:.2f} |",
                    flush=True,
                )
    for num_sims in sims_grid:
        for batch in args.batch:
            sel = {r["impl"]: r for r in rows if r["batch"] == batch and r["sims"] == num_sims}
            if "mctx" in sel and "actors.mcts" in sel:
                ratio = sel["actors.mcts"]["sps"] / sel["mctx"]["sps"]
                print(f"speed-up B={batch} sims={num_sims}: {ratio:.1f}x")
    if not args.skip_memory:
        mem = memory_report(top_k=args.top_k)
        gib = 2.0**30
        print("\ntree memory, B=1024, 800 simulations, 4672 actions, 64 codes, 8x8x64 f32 latent:")
        for k, v in mem.items():
            print(f"  {k}: {v / gib:.2f} GiB")
    print(f"\nuptime after: {machine_info()['uptime']}")


if __name__ == "__main__":
    main()
