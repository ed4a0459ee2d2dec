"""Search benchmarks: ``actors.mcts`` against mctx, its overhead, its parts and its options.

    python -m bench.search model [--batch 1 16] [--sims 100] [--repeats 3]        # headline
    python -m bench.search acting [--games 8 --sims 50 --plies 30]
    python -m bench.search ab --old-rev REV [--runs 16/100 64/800]
    python -m bench.search breakdown [--batch 64 --sims 100]
    python -m bench.search machinery [--batch 16 64 --sims 800]
    python -m bench.search memory [--batch 1024 --sims 800]
    python -m bench.search conditionals [--batch 16 64]
    python -m bench.search top-k [--rows 16 48 64]
    python -m bench.search xla-runtime [--runs 1/100 16/100 64/100]

Every search runs the committed cpu_small VQHybrid network
(``pretrained/transition_vq_hybrid_cpu_small``: 64-channel state, 2-block g and g',
1-block f, 4,672 move logits, 2 x 64 factorised codes) on positions 10-40 plies into
seeded random games, compiled by ``actors.mcts.cpu.compile_search``'s batch-size
rule (``BatchJit``), as the agents do. The one stand-in network (``machinery``) has
that network's shapes and costs almost nothing. Search options:
neutral chance mode, no Dirichlet noise, 32 chance candidates (``--chance_top_k``).
"""

from __future__ import annotations

import functools
import importlib.util
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time

from bench import machine

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PRETRAINED = os.path.join(REPO_ROOT, "pretrained", "transition_vq_hybrid_cpu_small")
CHANCE_CANDIDATES = 32
SEARCH_OPTIONS = {"chance_mode": "neutral", "dirichlet_fraction": 0.0}


# ------------------------------------------------------------------ shared parts


def load_bundle(checkpoint: str = PRETRAINED):
    from actors.agents.model_bundle import ModelBundle

    return ModelBundle.load(checkpoint)


def header(what: str, mode: str, checkpoint: str = PRETRAINED) -> None:
    from actors.mcts.cpu.top_k_logsumexp import native_status

    rel = os.path.relpath(checkpoint, REPO_ROOT)
    machine.header(f"search {what}", f"{mode}; network {rel}; child slots {native_status()}", True)


def positions(batch: int, seed: int = 0):
    """``(boards, obs int32 [B, 72], legal bool [B, 4672])`` of seeded random games."""
    import random

    import chess
    import numpy as np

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
    barrier: a search uses every output of the recurrent functions, so the reference
    must compute all of them (XLA drops an unused output as dead code) without adding
    work of its own (summing every leaf would add a pass over each output)."""
    import jax
    import jax.numpy as jnp

    leaves = jax.lax.optimization_barrier(jax.tree_util.tree_leaves(trees))
    return acc + sum(x.reshape(-1)[0].astype(jnp.float32) for x in leaves)


def call_plan(policy_output) -> list[tuple[int, int, int]]:
    """``(batch size, decision calls, chance calls)`` for each sub-batch size a search of
    ``actors.mcts`` evaluated (its ``call_histogram``), sizes without calls left out."""
    import jax

    hist = jax.device_get(policy_output.call_histogram)
    return [
        (int(size), int(d), int(c))
        for size, d, c in zip(hist["sizes"], hist["decision"], hist["chance"], strict=True)
        if size > 0 and (d or c)
    ]


def network_alone_fn(fns, key, size: int, nd: int, nc: int, runtime: str):
    """Compiled ``(params, root state) -> scalar`` on XLA runtime ``runtime``: ``nd``
    decision then ``nc`` chance calls on ``size`` rows, the work a search's call plan
    asks of the network (every output computed, see :func:`_consume`)."""
    import jax
    import jax.numpy as jnp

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


def search_callable(fns, sims: int, policy=None, **extra):
    """``(params, key, prior, value, root state, invalid) -> policy output`` of ``policy``
    (default ``actors.mcts.stochastic_muzero_policy``; or mctx's) over the stochastic
    fns ``fns`` with ``sims`` simulations and ``extra`` options (not compiled)."""
    from actors import mcts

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

    return run


def search_fn(fns, sims: int, policy=None, runtime: str | None = None, **extra):
    """:func:`search_callable` compiled by ``actors.mcts.cpu.BatchJit`` on XLA runtime
    ``runtime`` (None: ``actors.mcts.cpu.runtime_for``'s choice for B)."""
    from actors.mcts import cpu

    run = search_callable(fns, sims, policy, **extra)
    return cpu.BatchJit(run, batch_of=lambda *args: args[5].shape[0], runtime=runtime)


def search_args(bundle, batch: int):
    import jax
    import jax.numpy as jnp

    _, obs, legal = positions(batch)
    root = bundle.root(obs)
    key = jax.random.PRNGKey(0)
    return (bundle.params, key, root.prior_logits, root.value, root.embedding, jnp.asarray(~legal))


def side_by_side(run, args, alone, params, root_embedding, repeats: int):
    """``(search seconds, network-alone seconds, steal seconds)`` lists of ``repeats``
    rounds, each round timing ``run(*args)`` then every function of ``alone``
    (compiled first, untimed). Steal: CPU time the host took from this VM during the
    round's two timed parts (``bench.machine.steal_seconds``)."""
    import jax

    for fn in alone:
        jax.block_until_ready(fn(params, root_embedding))
    walls, nets, steals = [], [], []
    for _ in range(repeats):
        s0 = machine.steal_seconds()
        t0 = time.perf_counter()
        jax.block_until_ready(run(*args))
        walls.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        for fn in alone:
            jax.block_until_ready(fn(params, root_embedding))
        nets.append(time.perf_counter() - t0)
        steals.append(machine.steal_seconds() - s0)
    return walls, nets, steals


def _runs(specs: list[str]) -> list[tuple[int, int]]:
    return [tuple(int(x) for x in s.split("/")) for s in specs]


class StandInFns:
    """Recurrent functions with the shapes of ``ModelBundle.stochastic_fns(32)``'s, at
    almost no cost: chance logits ``[B, 32]`` and move logits ``[B, 4672]`` are rows of
    fixed Gaussian tables picked by a hash of the edge, values ``[B]`` in [-0.3, 0.3].
    The search benchmarks' one stand-in network (``machinery``)."""

    def __init__(self, real, seed: int = 0):
        import jax.numpy as jnp
        import numpy as np

        rng = np.random.default_rng(seed)
        self.real = real
        self.code_logits = jnp.asarray(1.5 * rng.normal(size=(64, 32)), jnp.float32)
        self.codes = jnp.asarray(rng.integers(0, 8, size=(64, 32, 2)), jnp.int32)
        self.move_logits = jnp.asarray(2.5 * rng.normal(size=(16, 4672)), jnp.float32)

    def root_embedding(self, state):
        return self.real.root_embedding(state)

    def decision_fn(self, params, key, action, emb):
        import jax.numpy as jnp

        from actors.mcts import base

        state = emb["state"]
        h = (action * 40503 + 17) % 64
        value = 0.3 * jnp.sin(h.astype(jnp.float32) + state[:, 0, 0, 0])
        out = base.DecisionRecurrentFnOutput(
            chance_logits=self.code_logits[h], afterstate_value=value
        )
        return out, dict(emb, state=state * 0.999, codes=self.codes[h])

    def chance_fn(self, params, key, slot, emb):
        import jax.numpy as jnp

        from actors.mcts import base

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


# ------------------------------------------------------------------------ model


def _model_args(p):
    p.add_argument("--checkpoint", default=PRETRAINED)
    p.add_argument("--batch", type=int, nargs="+", default=[1, 16])
    p.add_argument("--sims", type=int, nargs="+", default=[100])
    p.add_argument("--chance_top_k", type=int, default=CHANCE_CANDIDATES)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--skip-mctx", action="store_true")
    p.add_argument(
        "--mctx-max-work", type=int, default=100, help="run mctx only where B * sims <= this"
    )
    p.add_argument("--cpu-runtime", choices=["auto", "default", "legacy"], default="auto")


def model(args) -> list[dict]:
    """Simulations/s of actors.mcts and mctx 0.0.5, and the share outside the network.

    Same network, positions and budget for both; actors.mcts keeps ``--chance_top_k``
    chance candidates, mctx needs the dense K**M = 4096 joint outcomes. Rounds alternate
    a search and the "network alone" (the recurrent calls the search made, on the same
    sub-batch sizes, every output computed, no search); ``outside_network`` is the
    median over rounds of 1 - network / search. Every executable is compiled for the
    XLA:CPU runtime ``actors.mcts.cpu.runtime_for`` picks for B (``--cpu-runtime``
    forces one). Each row has every round's seconds and the host's steal."""
    import jax

    from actors import mcts
    from actors.mcts import cpu

    header("model", f"batch {args.batch}, sims {args.sims}, {args.repeats} rounds", args.checkpoint)
    bundle = load_bundle(args.checkpoint)
    rows = []
    for sims in args.sims:
        for batch in args.batch:
            runtime = (
                cpu.runtime_for(batch, jax.default_backend())
                if args.cpu_runtime == "auto"
                else args.cpu_runtime
            )
            sargs = search_args(bundle, batch)
            key = sargs[1]
            impls = {"actors.mcts": bundle.stochastic_fns(args.chance_top_k)}
            if not args.skip_mctx and batch * sims <= args.mctx_max_work:
                impls["mctx"] = bundle.stochastic_fns(None)
            by_impl = {}
            for name, fns in impls.items():
                if name == "mctx":
                    import mctx

                    run = search_fn(fns, sims, mctx.stochastic_muzero_policy, runtime)
                else:
                    run = search_fn(
                        fns, sims, mcts.stochastic_muzero_policy, runtime, **SEARCH_OPTIONS
                    )
                out = jax.block_until_ready(run(*sargs))  # compile; gives the call plan
                plan = [(batch, sims, sims)] if name == "mctx" else call_plan(out)
                alone = [network_alone_fn(fns, key, m, nd, nc, runtime) for m, nd, nc in plan]
                walls, nets, steals = side_by_side(
                    run, sargs, alone, bundle.params, sargs[4], args.repeats
                )
                wall, net = statistics.median(walls), statistics.median(nets)
                shares = [max(0.0, 1 - n / w) for w, n in zip(walls, nets, strict=True)]
                row = {
                    "impl": name,
                    "B": batch,
                    "sims": sims,
                    "wall_s": round(wall, 4),
                    "sims_per_s": round(batch * sims / wall, 1),
                    "network_alone_s": round(net, 4),
                    "outside_network": round(statistics.median(shares), 3),
                    "outside_network_rounds": [round(s, 3) for s in shares],
                    "search_s_rounds": [round(w, 3) for w in walls],
                    "steal_s_rounds": [round(x, 2) for x in steals],
                    "decision_calls": sum(d for _, d, _ in plan),
                    "chance_calls": sum(c for _, _, c in plan),
                    "xla_runtime": runtime,
                }
                by_impl[name] = row
                rows.append(row)
                print(json.dumps(row), flush=True)
            if "mctx" in by_impl:
                ratio = by_impl["actors.mcts"]["sims_per_s"] / by_impl["mctx"]["sims_per_s"]
                print(
                    json.dumps({"B": batch, "sims": sims, "actors.mcts_over_mctx": round(ratio, 2)})
                )
    return rows


# ----------------------------------------------------------------------- acting


def _acting_args(p):
    p.add_argument("--checkpoint", default=PRETRAINED)
    p.add_argument("--games", type=int, default=8)
    p.add_argument("--sims", type=int, default=50)
    p.add_argument("--plies", type=int, default=30)


def acting(args) -> list[dict]:
    """Moves/s of the VQHybrid MCTS agent playing G games at once against one at a time.

    ``actors.batched_acting.play_games`` against the random agent, after a warm-up run
    of the same workload (compiles every padded batch size)."""
    from actors.agents import make_agent
    from actors.batched_acting import play_games

    header(
        "acting",
        f"{args.games} games, {args.sims} simulations, {args.plies} plies",
        args.checkpoint,
    )
    rows = []
    for mode, group in (("batched", args.games), ("sequential", 1)):
        agent = make_agent(f"vq_hybrid,checkpoint={args.checkpoint},simulations={args.sims},seed=0")
        opponent = make_agent("random,seed=1")
        for _ in range(args.games // group):  # warm-up
            play_games(agent, opponent, group, max_plies=args.plies)
        t0 = time.perf_counter()
        moves = 0
        for _ in range(args.games // group):
            done = play_games(agent, opponent, group, max_plies=args.plies)
            moves += sum((g.game.plies + (g.agent_color == 1)) // 2 for g in done)
        wall = time.perf_counter() - t0
        rows.append(
            {
                "acting": mode,
                "games_at_once": group,
                "agent_moves": moves,
                "wall_s": round(wall, 2),
                "moves_per_s": round(moves / wall, 2),
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    ratio = rows[0]["moves_per_s"] / rows[1]["moves_per_s"]
    print(json.dumps({"batched_over_sequential": round(ratio, 2)}), flush=True)
    return rows


# --------------------------------------------------------------------------- ab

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
    """``actors.mcts`` modules of ``rev`` by name (those in ``_MODULES`` that ``rev`` has),
    each importing the others' old copies (loaded from files, found in ``sys.modules``)."""
    tmp = tempfile.mkdtemp(prefix="mcts_ab_")
    tag = re.sub(r"\W", "_", rev)
    loaded = {}
    for name in _MODULES:
        try:
            src = subprocess.check_output(
                ["git", "-C", REPO_ROOT, "show", f"{rev}:actors/mcts/{name}.py"],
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


def _ab_args(p):
    p.add_argument("--old-rev", required=True)
    p.add_argument("--runs", nargs="+", default=["16/100"], help="B/sims")
    p.add_argument("--rounds", type=int, default=5)


def ab(args) -> list[dict]:
    """Search time of this checkout's actors.mcts against an older revision's, one process.

    Loads the ``actors/mcts`` modules of ``--old-rev`` (``git show``) as stand-in
    modules, builds the same compiled search with both policies and times them in
    alternating rounds. Prints medians, each round's ratio, and how far the outputs
    are apart (same action, largest visit and value difference)."""
    import jax
    import numpy as np

    from actors.mcts import policies

    header("ab", f"--old-rev {args.old_rev}, runs {args.runs}, {args.rounds} rounds")
    bundle = load_bundle()
    fns = bundle.stochastic_fns(CHANCE_CANDIDATES)
    old_policy = old_modules(args.old_rev)["policies"].stochastic_muzero_policy
    rows = []
    for batch, sims in _runs(args.runs):
        sargs = search_args(bundle, batch)
        runs = {}
        for name, policy in (
            (args.old_rev, old_policy),
            ("this checkout", policies.stochastic_muzero_policy),
        ):
            runs[name] = search_fn(fns, sims, policy, **SEARCH_OPTIONS)
            jax.block_until_ready(runs[name](*sargs))  # compiles with its modules
        old, new = jax.device_get([run(*sargs) for run in runs.values()])
        row = {
            "B": batch,
            "sims": sims,
            "same_action": float(np.mean(old.action == new.action)),
            "max_visit_diff": int(np.max(np.abs(old.visit_counts - new.visit_counts))),
            "max_value_diff": float(np.max(np.abs(old.value - new.value))),
        }
        times = {k: [] for k in runs}
        for _ in range(args.rounds):
            for k, run in runs.items():
                t0 = time.perf_counter()
                jax.block_until_ready(run(*sargs))
                times[k].append(time.perf_counter() - t0)
        o, n = (statistics.median(v) for v in times.values())
        row.update(old_s=round(o, 4), new_s=round(n, 4), speedup=round(o / n, 3))
        row["speedup_rounds"] = [round(a / b, 3) for a, b in zip(*times.values(), strict=True)]
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


# -------------------------------------------------------------------- breakdown


def _recorded_plan(tree):
    """Per-simulation ``[S, B]`` arrays from a finished search tree: roots that expanded
    a chance node (decision call), a decision node (chance call), their parents and the
    expanded edge's action or code (node ``i + 1`` was created by simulation ``i``)."""
    import jax.numpy as jnp
    import numpy as np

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
    import jax
    import jax.numpy as jnp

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


def _replay_fn(fns, batch: int, sims: int, stub_slots: bool):
    """Jitted ``(params, root state, plan) -> scalar``: the plan's calls through
    ``expansion.expand`` (the policy's buckets for B)."""
    import jax
    import jax.numpy as jnp

    from actors.mcts import expansion, policies
    from actors.mcts.cpu import runtime as cpu_runtime

    top_k = 16  # stochastic_muzero_policy's default
    slots = max(top_k, CHANCE_CANDIDATES)
    buckets = policies.default_num_buckets(batch, None)
    if stub_slots:
        dec_fn = functools.partial(_stub_slots, fns.decision_fn, True, slots)
        ch_fn = functools.partial(_stub_slots, fns.chance_fn, False, slots)
    else:
        dec_fn = functools.partial(
            expansion.decision_edge_to_chance, fns.decision_fn, num_slots=slots
        )
        ch_fn = functools.partial(
            expansion.chance_edge_to_decision, fns.chance_fn, num_slots=slots, top_k=top_k
        )

    def replay(params, state, plan):
        emb = fns.root_embedding(state)
        key = jax.random.PRNGKey(0)

        def nodes(x):
            return jnp.zeros((batch, sims + 1) + x.shape[1:], x.dtype).at[:, 0].set(x)

        buf = jax.tree_util.tree_map(nodes, emb)

        def body(i, carry):
            buf, rows, acc = carry
            a = (params, key, plan["action"][i], plan["parent"][i], buf)
            d, _, rows = expansion.expand(plan["need_dec"][i], dec_fn, *a, rows, buckets)
            h, _, rows = expansion.expand(plan["need_ch"][i], ch_fn, *a, rows, buckets)

            def put(x, r):
                return jax.lax.dynamic_update_index_in_dim(x, r, i + 1, 1)

            buf = jax.tree_util.tree_map(put, buf, rows)
            for node in (d, h):  # the search reads every field
                acc += jnp.sum(node.value + node.reward + node.discount)
                acc += jnp.sum(node.prior) + jnp.sum(node.action).astype(acc.dtype)
            return buf, rows, acc

        _, _, acc = jax.lax.fori_loop(0, sims, body, (buf, emb, jnp.zeros((), jnp.float32)))
        return acc

    return jax.jit(cpu_runtime.with_cpu_primitives(replay))  # the search's CPU primitives


def _breakdown_args(p):
    p.add_argument("--batch", type=int, nargs="+", default=[64])
    p.add_argument("--sims", type=int, nargs="+", default=[100])
    p.add_argument("--rounds", type=int, default=5)


def breakdown(args) -> list[dict]:
    """Where a search's time outside the network goes, measured by subtraction.

    Runs one search and records, per simulation, which roots expanded with which
    function, from which parent, by which action; then times, rounds alternating:
    ``search``; ``replay`` (the recorded calls alone through the same
    ``expansion.expand``: gathers, buckets, child slots, node writes; no traversal or
    backup); ``replay_stub_slots`` (child slots stubbed); ``network_alone``.
    search - replay = traversal, backup, node writes and once-per-search work; replay
    - replay_stub_slots = child slots; replay_stub_slots - network_alone = the
    expansion's own gathers and buckets."""
    import jax

    from actors.mcts.cpu import runtime as cpu_runtime

    header("breakdown", f"batch {args.batch}, sims {args.sims}, {args.rounds} rounds")
    bundle = load_bundle()
    fns = bundle.stochastic_fns(CHANCE_CANDIDATES)
    rows = []
    for sims in args.sims:
        for batch in args.batch:
            runtime = cpu_runtime.runtime_for(batch, jax.default_backend())
            options = cpu_runtime.LEGACY_OPTIONS if runtime == "legacy" else {}
            sargs = search_args(bundle, batch)
            search = search_fn(fns, sims, None, runtime, **SEARCH_OPTIONS)
            out = jax.block_until_ready(search(*sargs))
            plan = _recorded_plan(out.search_tree)
            alone = [
                network_alone_fn(fns, sargs[1], m, nd, nc, runtime) for m, nd, nc in call_plan(out)
            ]
            replay_args = (bundle.params, sargs[4], plan)
            timed = {"search": functools.partial(search, *sargs)}
            for name, stub in (("replay", False), ("replay_stub_slots", True)):
                lowered = _replay_fn(fns, batch, sims, stub).lower(*replay_args)
                compiled = (
                    lowered.compile(compiler_options=options) if options else lowered.compile()
                )
                timed[name] = functools.partial(compiled, *replay_args)
            timed["network_alone"] = functools.partial(
                lambda a, e: [fn(bundle.params, e) for fn in a], alone, sargs[4]
            )
            for fn in timed.values():  # compile and warm up
                jax.block_until_ready(fn())
            times = {name: [] for name in timed}
            for _ in range(args.rounds):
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
            row = {
                "B": batch,
                "sims": sims,
                "xla_runtime": runtime,
                **{f"{k}_s": round(v, 4) for k, v in med.items()},
                "outside_network": round(1 - med["network_alone"] / total, 3),
                **{f"{k}_share": round(v / total, 3) for k, v in parts.items()},
            }
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


# -------------------------------------------------------------------- machinery


def _machinery_args(p):
    p.add_argument("--batch", type=int, nargs="+", default=[16, 64])
    p.add_argument("--sims", type=int, nargs="+", default=[800])
    p.add_argument("--repeats", type=int, default=5)


def machinery(args) -> list[dict]:
    """The search's own cost per simulation, with the near-free stand-in network.

    The cpu_small network replaced by :class:`StandInFns` (same input and output
    shapes, almost no cost), so ``(search - stand-in calls alone) / simulations`` is
    the machinery's own time per simulation: traversal, expansion gathers and
    buckets, child slots, node writes, backup, tree allocation. Tree shapes differ
    from the real network's; the call plan is printed."""
    import jax

    from actors.mcts import cpu

    header(
        "machinery",
        f"stand-in network; batch {args.batch}, sims {args.sims}, {args.repeats} rounds",
    )
    bundle = load_bundle()
    fns = StandInFns(bundle.stochastic_fns(CHANCE_CANDIDATES))
    rows = []
    for sims in args.sims:
        for batch in args.batch:
            sargs = search_args(bundle, batch)
            run = search_fn(fns, sims, None, **SEARCH_OPTIONS)
            plan = call_plan(jax.block_until_ready(run(*sargs)))
            runtime = cpu.runtime_for(batch, jax.default_backend())
            alone = [network_alone_fn(fns, sargs[1], m, nd, nc, runtime) for m, nd, nc in plan]
            walls, nets, steals = side_by_side(
                run, sargs, alone, bundle.params, sargs[4], args.repeats
            )
            per_sim = [(w - n) / sims * 1e3 for w, n in zip(walls, nets, strict=True)]
            row = {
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
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


# ----------------------------------------------------------------------- memory


def _memory_args(p):
    p.add_argument("--batch", type=int, default=1024)
    p.add_argument("--sims", type=int, default=800)
    p.add_argument("--skip-mctx", action="store_true")


def memory(args) -> dict:
    """Search-tree bytes of actors.mcts and of mctx's dense tree, from ``jax.eval_shape``.

    Nothing is allocated or run: both searches over the cpu_small network are only
    traced (8x8x64 f32 state, 4,672 actions; actors.mcts keeps 32 chance candidates,
    mctx's chance nodes have the dense 64 x 64 = 4096 joint codes)."""
    import jax
    import mctx

    from actors.mcts import tree as tree_lib

    header("memory", f"B {args.batch}, {args.sims} simulations, eval_shape only")
    bundle = load_bundle()
    sargs = search_args(bundle, 1)
    shapes = [
        jax.tree_util.tree_map(
            lambda x: jax.ShapeDtypeStruct((args.batch, *x.shape[1:]), x.dtype), a
        )
        for a in sargs[2:]
    ]
    result = {"B": args.batch, "sims": args.sims}
    impls = {"actors.mcts": (bundle.stochastic_fns(CHANCE_CANDIDATES), None)}
    if not args.skip_mctx:
        impls["mctx"] = (bundle.stochastic_fns(None), mctx.stochastic_muzero_policy)
    for name, (fns, policy) in impls.items():
        extra = SEARCH_OPTIONS if policy is None else {}
        run = search_callable(fns, args.sims, policy, **extra)
        tree = jax.eval_shape(run, bundle.params, sargs[1], *shapes).search_tree
        gib = 2.0**30
        result[f"{name}_total_gib"] = round(tree_lib.nbytes(tree) / gib, 2)
        emb = tree.embeddings
        if hasattr(tree, "afterstate_embeddings"):
            emb = (emb, tree.afterstate_embeddings)
        result[f"{name}_embeddings_gib"] = round(tree_lib.nbytes(emb) / gib, 2)
    print(json.dumps(result), flush=True)
    return result


# ----------------------------------------------------------------- conditionals


def _calls_fn(fns, size: int, calls: int, mode: str):
    """Jitted ``(params, state) -> scalar``: ``calls`` chained decision calls."""
    import jax
    import jax.numpy as jnp

    from actors.mcts.cpu import control_flow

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


def _conditionals_args(p):
    p.add_argument("--batch", type=int, nargs="+", default=[16, 64])
    p.add_argument("--calls", type=int, default=100)
    p.add_argument("--rounds", type=int, default=5)


def conditionals(args) -> list[dict]:
    """A network call under ``jax.lax.cond`` against ``actors.mcts.cpu.control_flow.run_if``.

    XLA:CPU (jax 0.4.34) runs convolutions inside ``cond`` branches without its intra-op
    thread pool; ``run_if`` (a while loop of zero or one trips) keeps it. Times R chained
    decision calls on B rows inline, under ``lax.cond`` and under ``run_if``, rounds
    alternating. With ``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false`` the three take
    the same time."""
    import jax

    header(
        "conditionals",
        f"batch {args.batch}, {args.calls} calls, XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}",
    )
    bundle = load_bundle()
    fns = bundle.stochastic_fns(CHANCE_CANDIDATES)
    rows = []
    for batch in args.batch:
        _, obs, _ = positions(batch)
        state = bundle.root(obs).embedding
        modes = ("inline", "lax.cond", "run_if")
        fn = {m: _calls_fn(fns, batch, args.calls, m) for m in modes}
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


# ------------------------------------------------------------------------ top-k

RUNTIMES = {"default": {}, "legacy": {"xla_cpu_use_thunk_runtime": False}}


def _top_k_args(p):
    p.add_argument("--rows", type=int, nargs="+", default=[16, 48, 64])
    p.add_argument("--m", type=int, default=4672)
    p.add_argument("--k", type=int, default=16)
    p.add_argument("--calls", type=int, default=50, help="calls per timed round")
    p.add_argument("--rounds", type=int, default=9)


def top_k(args) -> list[dict]:
    """The child-slot kernel alone: C++ ``top_k_logsumexp`` against XLA's TopK + normaliser.

    For each row count, the same ``[rows, M]`` float32 logits go through
    ``actors.mcts.expansion.slots_from_logits`` compiled with the C++ kernel and with
    ``VQM_NATIVE_KERNELS=0`` (``jax.lax.top_k`` and the log-sum-exp), on both XLA:CPU
    runtimes; rounds alternate. Medians in ms, the speed-up, and whether both gave
    the same slots."""
    import jax
    import numpy as np

    from actors.mcts import expansion
    from actors.mcts.cpu.runtime import with_cpu_primitives

    def compiled(logits, native: bool, options: dict):
        os.environ["VQM_NATIVE_KERNELS"] = "1" if native else "0"
        fn = jax.jit(with_cpu_primitives(lambda x: expansion.slots_from_logits(x, 32, args.k)))
        return fn.lower(logits).compile(compiler_options=options or None)

    machine.header("search top-k", f"rows {args.rows}, M {args.m}, k {args.k}", jax_info=True)
    rng = np.random.default_rng(0)
    rows_out = []
    previous = os.environ.get("VQM_NATIVE_KERNELS")
    try:
        for rows in args.rows:
            logits = (3 * rng.normal(size=(rows, args.m))).astype(np.float32)
            for runtime, options in RUNTIMES.items():
                fns = {n: compiled(logits, n == "native", options) for n in ("native", "xla")}
                outs = {n: jax.block_until_ready(fn(logits)) for n, fn in fns.items()}
                times = {n: [] for n in fns}
                for _ in range(args.rounds):
                    for n, fn in fns.items():
                        t0 = time.perf_counter()
                        for _ in range(args.calls):
                            out = fn(logits)
                        jax.block_until_ready(out)
                        times[n].append((time.perf_counter() - t0) / args.calls * 1e3)
                med = {n: statistics.median(v) for n, v in times.items()}
                row = {"rows": rows, "M": args.m, "k": args.k, "runtime": runtime}
                row.update({f"{n}_ms": round(v, 4) for n, v in med.items()})
                row["speedup"] = round(med["xla"] / med["native"], 2)
                row["same_actions"] = bool((outs["native"][1] == outs["xla"][1]).all())
                a, b = np.asarray(outs["native"][0]), np.asarray(outs["xla"][0])
                row["max_prior_rel_diff"] = float(np.max(np.abs(a - b) / np.maximum(b, 1e-30)))
                rows_out.append(row)
                print(json.dumps(row), flush=True)
    finally:
        if previous is None:
            os.environ.pop("VQM_NATIVE_KERNELS", None)
        else:
            os.environ["VQM_NATIVE_KERNELS"] = previous
    return rows_out


# ------------------------------------------------------------------ xla-runtime


def _xla_runtime_args(p):
    p.add_argument("--runs", nargs="+", default=["1/100", "16/100", "64/100"], help="B/sims")
    p.add_argument("--rounds", type=int, default=3)


def xla_runtime(args) -> list[dict]:
    """Search and network alone on XLA:CPU's two runtimes, side by side in one process.

    For each B / S the search and the network-alone replay of its calls are compiled
    on the default (thunk) runtime and on the legacy one
    (``actors.mcts.cpu.runtime.LEGACY_OPTIONS``) and timed in alternating rounds:
    medians, the legacy speed-up, whether both chose the same actions, and what
    ``actors.mcts.cpu.runtime_for`` picks for that B."""
    import jax
    import numpy as np

    from actors.mcts import cpu

    header("xla-runtime", f"runs {args.runs}, {args.rounds} rounds")
    bundle = load_bundle()
    fns = bundle.stochastic_fns(CHANCE_CANDIDATES)
    names = ("default", "legacy")
    rows = []
    for batch, sims in _runs(args.runs):
        sargs = search_args(bundle, batch)
        searches, nets, outs = {}, {}, {}
        for rt in names:
            searches[rt] = search_fn(fns, sims, None, rt, **SEARCH_OPTIONS)
            outs[rt] = jax.block_until_ready(searches[rt](*sargs))  # compile
        plan = call_plan(outs["default"])
        for rt in names:
            nets[rt] = [network_alone_fn(fns, sargs[1], *p, rt) for p in plan]
            for fn in nets[rt]:
                jax.block_until_ready(fn(bundle.params, sargs[4]))
        times = {rt: {"search": [], "net": []} for rt in names}
        for _ in range(args.rounds):
            for rt in names:
                t0 = time.perf_counter()
                jax.block_until_ready(searches[rt](*sargs))
                times[rt]["search"].append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                for fn in nets[rt]:
                    jax.block_until_ready(fn(bundle.params, sargs[4]))
                times[rt]["net"].append(time.perf_counter() - t0)
        row = {
            "B": batch,
            "sims": sims,
            "same_actions": bool(np.array_equal(outs["default"].action, outs["legacy"].action)),
            "picked": cpu.runtime_for(batch, jax.default_backend()),
        }
        for rt, t in times.items():
            search, net = statistics.median(t["search"]), statistics.median(t["net"])
            shares = [1 - n / s for s, n in zip(t["search"], t["net"], strict=True)]
            row[rt] = {
                "search_s": round(search, 4),
                "sims_per_s": round(batch * sims / search, 1),
                "network_alone_s": round(net, 4),
                "outside_network": round(statistics.median(shares), 3),
            }
        row["legacy_speedup"] = round(row["default"]["search_s"] / row["legacy"]["search_s"], 3)
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


COMMANDS = {
    "model": (_model_args, model),
    "acting": (_acting_args, acting),
    "ab": (_ab_args, ab),
    "breakdown": (_breakdown_args, breakdown),
    "machinery": (_machinery_args, machinery),
    "memory": (_memory_args, memory),
    "conditionals": (_conditionals_args, conditionals),
    "top-k": (_top_k_args, top_k),
    "xla-runtime": (_xla_runtime_args, xla_runtime),
}


def main(argv=None):
    return machine.cli("python -m bench.search", __doc__.split("\n\n")[0], COMMANDS, "model", argv)


if __name__ == "__main__":
    main()
