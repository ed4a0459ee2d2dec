"""Search speed with a real transition model: actors.mcts vs mctx, and batched acting.

Uses the cpu_small VQHybrid network (``configs/transition.py:vq_hybrid_cpu_small``;
the committed checkpoint when it exists, else random parameters: speed does not
depend on the weights) on real chess positions (seeded random games).

* Search: simulations/s for B roots x S simulations, ``actors.mcts.
  stochastic_muzero_policy`` (chance candidates, ``--chance_top_k``) and
  ``mctx.stochastic_muzero_policy`` (dense K**M = 4096 joint chance outcomes, as
  mctx needs), same network and budget, plus the network alone (the recurrent
  calls the search made, on the same batch, every output computed, without a search) and the share of
  time outside the network. Every executable (both searches and the network
  alone) is compiled by ``actors.mcts.cpu.BatchJit`` for the XLA:CPU runtime it
  picks for the search's B, as the agents do; ``--cpu-runtime default|legacy``
  forces one. Each row has every round's seconds and the CPU time the host stole
  from this VM.
* Acting: moves/s of the MCTS agent playing G games at once
  (``actors.batched_acting``) against one game at a time.

    python bench/bench_mcts_model.py [--batch 1 16 64] [--sims 100 800] [--skip-mctx]
        [--mctx-max-work 6400] [--acting-games 16] [--acting-sims 50]
        [--cpu-runtime auto|default|legacy]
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

from actors.mcts.cpu.top_k_logsumexp import native_status  # noqa: E402
from bench.machine import describe, steal_seconds  # noqa: E402

PRETRAINED = "pretrained/transition_vq_hybrid_cpu_small"


def load_bundle(checkpoint: str | None):
    from actors.agents.model_bundle import ModelBundle
    from configs import transition
    from learners.transition.learner import TransitionLearner

    if checkpoint and os.path.exists(checkpoint):
        return ModelBundle.load(checkpoint), checkpoint
    config = transition.get_config("vq_hybrid_cpu_small")
    learner = TransitionLearner(config)
    state = learner.init(learner.dummy_batch())
    return ModelBundle(learner, state.params, 0, "random-init"), "random-init vq_hybrid_cpu_small"


def positions(batch: int, seed: int = 0):
    import random

    import chess

    from envs.chess import actions, observation

    rng, boards = random.Random(seed), []
    while len(boards) < batch:  # positions 10-40 plies into seeded random games
        board = chess.Board()
        for _ in range(rng.randrange(10, 40)):
            if board.is_game_over():
                break
            board.push(rng.choice(list(board.legal_moves)))
        if not board.is_game_over():
            boards.append(board)
    obs = np.stack([observation.encode_observation(b) for b in boards])
    legal = np.stack([actions.legal_mask(b) for b in boards])
    return boards, obs, legal


def _consume(acc, *trees):
    """``acc`` plus one element of every leaf of ``trees``, behind an optimisation
    barrier: a search uses every output of the recurrent functions (values,
    rewards, priors, code candidates, the next embedding), so the reference must
    compute all of them (XLA drops an unused output as dead code: a reference
    that read only the values skipped the policy and code heads), but should not
    add work of its own (summing every leaf adds a pass over each output)."""
    leaves = jax.lax.optimization_barrier(jax.tree_util.tree_leaves(trees))
    return acc + sum(x.reshape(-1)[0].astype(jnp.float32) for x in leaves)


def call_plan(policy_output) -> list[tuple[int, int, int]]:
    """``(batch size, decision calls, chance calls)`` for each sub-batch size a search of
    ``actors.mcts`` evaluated (its ``call_histogram``), sizes without calls left out."""
    hist = jax.device_get(policy_output.call_histogram)
    return [
        (int(size), int(d), int(c))
        for size, d, c in zip(hist["sizes"], hist["decision"], hist["chance"], strict=True)
        if size > 0 and (d or c)
    ]


def network_alone_fn(fns, key, size: int, nd: int, nc: int, runtime: str):
    """Compiled ``(params, root_embedding) -> scalar`` on XLA runtime ``runtime``: ``nd``
    decision then ``nc`` chance calls on ``size`` rows, the work a search's call plan
    asks of the network (every output computed, see :func:`_consume`)."""
    from actors.mcts import cpu

    def network_alone(params, state):
        emb = fns.root_embedding(state[:size])

        def dec(i, carry):
            e, acc = carry
            act = (jnp.arange(size) * 97 + i) % 4672
            o, after = fns.decision_fn(params, key, act, e)
            acc = _consume(acc, o, after)
            e = jax.tree_util.tree_map(lambda a, b: a + 0 * b, e, after)
            return e, acc

        def ch(i, carry):
            e, acc = carry
            o, nxt = fns.chance_fn(params, key, jnp.zeros(size, jnp.int32) + i % 2, e)
            acc = _consume(acc, o, nxt)
            e = jax.tree_util.tree_map(lambda a, b: a + 0 * b, e, nxt)
            return e, acc

        carry = jax.lax.fori_loop(0, nd, dec, (emb, 0.0))
        carry = jax.lax.fori_loop(0, nc, ch, carry)
        return carry[1]

    return cpu.BatchJit(network_alone, batch_of=lambda *_: size, runtime=runtime)


def run_header(source: str) -> dict:
    """The first JSON line of the search benchmarks: machine, jax, model and which
    child-slot kernel CPU compiles use."""
    return {
        "machine": describe(),
        "jax": jax.__version__,
        "model": source,
        "top_k_kernel": native_status(),
    }


def search_fn(
    fns,
    sims: int,
    policy=None,
    runtime: str | None = None,
    **extra,
):
    """Compiled ``(params, key, prior, value, root state, invalid) -> policy output`` of
    ``policy`` (default ``actors.mcts.stochastic_muzero_policy``; or mctx's) over the
    bundle's stochastic fns ``fns`` with ``sims`` simulations and ``extra`` options, on
    XLA runtime ``runtime`` (None: ``actors.mcts.cpu.runtime_for``'s choice for B)."""
    from actors import mcts
    from actors.mcts import cpu

    policy = policy or mcts.stochastic_muzero_policy
    ours = policy is mcts.stochastic_muzero_policy

    def run(params, key, prior, value, state, invalid):
        r = mcts.RootFnOutput(prior_logits=prior, value=value, embedding=fns.root_embedding(state))
        if not ours:
            import mctx

            r = mctx.RootFnOutput(prior_logits=prior, value=value, embedding=r.embedding)
        return policy(
            params,
            key,
            r,
            decision_recurrent_fn=fns.decision_fn,
            chance_recurrent_fn=fns.chance_fn,
            num_simulations=sims,
            invalid_actions=invalid,
            **extra,
        )

    batch_of = lambda *args: args[5].shape[0]  # noqa: E731
    return cpu.BatchJit(run, batch_of=batch_of, runtime=runtime)


def side_by_side(run, args, alone, params, root_embedding, repeats: int):
    """``(search seconds, network-alone seconds, steal seconds)`` lists of ``repeats``
    rounds, each round timing ``run(*args)`` then every function of ``alone``
    (compiled first, untimed). Steal is the CPU time the host took from this VM
    during each round's two timed parts (``bench.machine.steal_seconds``)."""
    for fn in alone:
        jax.block_until_ready(fn(params, root_embedding))
    walls, nets, steals = [], [], []
    for _ in range(repeats):
        s0 = steal_seconds()
        t0 = time.perf_counter()
        jax.block_until_ready(run(*args))
        walls.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        for fn in alone:
            jax.block_until_ready(fn(params, root_embedding))
        nets.append(time.perf_counter() - t0)
        steals.append(steal_seconds() - s0)
    return walls, nets, steals


def search_rows(
    bundle,
    batch,
    sims,
    top_k,
    repeats,
    with_mctx,
    mctx_max_work,
    runtime=None,
):
    from actors import mcts
    from actors.mcts import cpu

    runtime = runtime or cpu.runtime_for(batch, jax.default_backend())

    _, obs, legal = positions(batch)
    root = bundle.root(obs)
    invalid = jnp.asarray(~legal)
    key = jax.random.PRNGKey(0)
    rows = []
    impls = {"actors.mcts": bundle.stochastic_fns(top_k)}
    if with_mctx and batch * sims <= mctx_max_work:
        impls["mctx"] = bundle.stochastic_fns(None)
    for name, fns in impls.items():
        if name == "mctx":
            import mctx

            policy = mctx.stochastic_muzero_policy
            extra = {}
        else:
            policy = mcts.stochastic_muzero_policy
            extra = {"chance_mode": "neutral", "dirichlet_fraction": 0.0}

        run = search_fn(fns, sims, policy, runtime, **extra)

        args = (bundle.params, key, root.prior_logits, root.value, root.embedding, invalid)
        out = jax.block_until_ready(run(*args))  # compile; the call plan comes from this run
        if name == "mctx":
            n_dec = n_ch = sims
        else:
            n_dec, n_ch = int(out.num_decision_calls), int(out.num_chance_calls)

        if name == "mctx":  # every call on the whole batch
            plan = [(batch, n_dec, n_ch)]
        else:  # the sub-batch sizes the search actually evaluated
            plan = call_plan(out)
        alone = [network_alone_fn(fns, key, size, nd, nc, runtime) for size, nd, nc in plan]
        walls, nets, steals = side_by_side(run, args, alone, bundle.params, root.embedding, repeats)
        wall, net = statistics.median(walls), statistics.median(nets)
        outside = statistics.median(max(0.0, 1 - n / w) for w, n in zip(walls, nets, strict=True))
        rows.append(
            {
                "impl": name,
                "B": batch,
                "sims": sims,
                "wall_s": round(wall, 4),
                "sims_per_s": round(batch * sims / wall, 1),
                "network_alone_s": round(net, 4),
                "outside_network": round(outside, 3),
                "outside_network_rounds": [
                    round(max(0.0, 1 - n / w), 3) for w, n in zip(walls, nets, strict=True)
                ],
                "search_s_rounds": [round(w, 3) for w in walls],
                "network_alone_s_rounds": [round(n, 3) for n in nets],
                "steal_s_rounds": [round(x, 2) for x in steals],
                "decision_calls": n_dec,
                "chance_calls": n_ch,
                "chance_outcomes": None if name == "mctx" else top_k,
                "xla_runtime": runtime,
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    return rows


def acting_rows(checkpoint_spec: str, games: int, sims: int, plies: int):
    from actors.agents import make_agent
    from actors.batched_acting import play_games

    rows = []
    for mode, group in (("batched", games), ("sequential", 1)):
        agent = make_agent(f"vq_hybrid,{checkpoint_spec},simulations={sims},seed=0")
        opponent = make_agent("random,seed=1")
        for _ in range(games // group):  # warm-up: compiles every padded batch size
            play_games(agent, opponent, group, max_plies=plies)
        t0 = time.perf_counter()
        moves = 0
        for _ in range(games // group):
            done = play_games(agent, opponent, group, max_plies=plies)
            moves += sum((g.game.plies + (g.agent_color == 1)) // 2 for g in done)
        wall = time.perf_counter() - t0
        rows.append(
            {
                "acting": mode,
                "games": games,
                "games_at_once": group,
                "sims": sims,
                "agent_moves": moves,
                "wall_s": round(wall, 2),
                "moves_per_s": round(moves / wall, 2),
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default=PRETRAINED)
    p.add_argument("--batch", type=int, nargs="*", default=[1, 16, 64])
    p.add_argument("--sims", type=int, nargs="*", default=[100, 800])
    p.add_argument("--chance_top_k", type=int, default=32)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--skip-mctx", action="store_true")
    p.add_argument(
        "--mctx-max-work", type=int, default=6400, help="skip mctx where B * sims exceeds this"
    )
    p.add_argument("--acting-games", type=int, default=16)
    p.add_argument("--acting-sims", type=int, default=50)
    p.add_argument("--acting-plies", type=int, default=40)
    p.add_argument("--skip-acting", action="store_true")
    p.add_argument(
        "--cpu-runtime",
        choices=["auto", "default", "legacy"],
        default="auto",
        help="XLA:CPU runtime of every executable (auto: actors.mcts.cpu.runtime_for's choice)",
    )
    args = p.parse_args(argv)
    bundle, source = load_bundle(args.checkpoint)
    print(json.dumps(run_header(source)), flush=True)
    rows = []
    for sims in args.sims:
        for batch in args.batch:
            rows += search_rows(
                bundle,
                batch,
                sims,
                args.chance_top_k,
                args.repeats,
                not args.skip_mctx,
                args.mctx_max_work,
                None if args.cpu_runtime == "auto" else args.cpu_runtime,
            )
    if not args.skip_acting and args.acting_games > 0:
        if not os.path.exists(args.checkpoint):
            print("acting rows need a checkpoint; skipped")
        else:
            rows += acting_rows(
                f"checkpoint={args.checkpoint}",
                args.acting_games,
                args.acting_sims,
                args.acting_plies,
            )
    return rows


if __name__ == "__main__":
    main()
