"""Training benchmarks: the trunk's train step and the state VQVAE learner's throughput.

    python -m bench.training trunk-step [--config cpu_6x64] [--batches 256] \
        [--runtimes default] [--steps 5] [--rounds 3]                          # headline
    python -m bench.training state-vqvae [--variant cpu_small] [--steps 30] [--games 50]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

from bench import machine

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIXTURE = os.path.join(REPO_ROOT, "fixtures", "chess", "games.pgn")
RUNTIME_OPTIONS = {"default": {}, "legacy": {"xla_cpu_use_thunk_runtime": False}}


def _positive(text):
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _trunk_args(p):
    p.add_argument("--config", default="cpu_6x64")
    p.add_argument("--batches", type=_positive, nargs="+", default=[256])
    p.add_argument("--runtimes", nargs="+", default=["default"], choices=RUNTIME_OPTIONS)
    p.add_argument("--steps", type=_positive, default=5)
    p.add_argument("--rounds", type=_positive, default=3)
    p.add_argument("--peak", type=float, default=2.0e11, help="peak FLOP/s")


def trunk_step(args) -> list[dict]:
    """Samples/s and FLOP utilisation of ``TrunkLearner.train_step``.

    Fixed batches of fixture-game positions (no data path: the learner's log gives
    ``data_wait_fraction``), each (batch, XLA:CPU runtime) compiled once, rounds
    interleaved; ``default`` is the thunk runtime, ``legacy`` the one-function one
    (``xla_cpu_use_thunk_runtime=False``). FLOPs from XLA's cost analysis; utilisation
    against ``--peak`` FLOP/s. Medians of the rounds."""
    import jax

    from configs import trunk as trunk_configs
    from learners.trunk import positions
    from learners.trunk.learner import TrunkLearner, device_batch

    machine.header(
        "training trunk-step",
        f"config {args.config}, batches {args.batches}, runtimes {args.runtimes}, "
        f"{args.steps} steps x {args.rounds} rounds",
        jax_info=True,
    )
    rows = positions.fixed_positions([FIXTURE], max(args.batches))
    settings = {}
    for b in args.batches:
        config = trunk_configs.get_config(args.config)
        config.batch_size = b
        learner = TrunkLearner(config)
        host = {k: v[:b] for k, v in rows.items()}
        batch = device_batch(host)
        state = learner.init(host)
        flops = learner.flops_per_step(host)
        for rt in args.runtimes:
            fn = jax.jit(learner._train_step).lower(state, batch).compile(RUNTIME_OPTIONS[rt])
            s, _ = fn(state, batch)  # warm
            jax.block_until_ready(s)
            settings[(b, rt)] = (fn, state, batch, flops, [])
    for _ in range(args.rounds):
        for fn, state, batch, _, times in settings.values():
            t0 = time.perf_counter()
            s = state
            for _ in range(args.steps):
                s, m = fn(s, batch)
            jax.block_until_ready(m)
            times.append((time.perf_counter() - t0) / args.steps)
    out = []
    for (b, rt), (_, _, _, flops, times) in settings.items():
        sec = statistics.median(times)
        row = {
            "config": args.config,
            "batch": b,
            "runtime": rt,
            "samples_per_s": round(b / sec),
            "ms_per_step": round(sec * 1e3),
            "mflop_per_sample": round(flops / b / 1e6) if flops else None,
            "gflop_per_s": round(flops / sec / 1e9, 1) if flops else None,
            "utilisation": round(flops / sec / args.peak, 3) if flops else None,
            "samples_per_s_rounds": [round(b / t) for t in times],
        }
        out.append(row)
        print(json.dumps(row), flush=True)
    return out


def _vqvae_args(p):
    from configs.paths import chess_corpus

    p.add_argument("--variant", default="cpu_small")
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--batch-size", type=int, default=0, help="0: the config's")
    p.add_argument(
        "--pgn", default=None, help=f"default {chess_corpus('valid-000.pgn.xz')}, else fixtures"
    )
    p.add_argument("--games", type=int, default=50)
    p.add_argument("--no-prefetch", action="store_true")


def state_vqvae(args) -> dict:
    """Steps/s, samples/s and data-wait fraction of the state VQVAE learner.

    In-memory PGN transitions through the same iterator and prefetch thread as the
    learner; ``train_step`` timed after a warm-up (compilation excluded)."""
    import jax

    from configs import state_vqvae as configs
    from configs.paths import chess_corpus
    from learners.common.loop import Prefetcher, StepTimer
    from learners.state_vqvae import data as data_lib
    from learners.state_vqvae.learner import StateVQVAELearner, _to_device_batch

    pgn = args.pgn or chess_corpus("valid-000.pgn.xz")
    if not args.pgn and not os.path.exists(pgn):
        pgn = FIXTURE
    config = configs.get_config(args.variant)
    if args.batch_size:
        config.batch_size = args.batch_size
    machine.header(
        "training state-vqvae",
        f"variant {args.variant}, batch {config.batch_size}, {args.games} games of "
        f"{os.path.basename(pgn)}, prefetch {not args.no_prefetch}",
        jax_info=True,
    )
    data = data_lib.read_pgn_transitions(pgn, args.games)
    learner = StateVQVAELearner(config)
    it = data_lib.random_batches(data, config.batch_size, 0)
    if not args.no_prefetch:
        it = Prefetcher(it, config.prefetch or 4)
    state = learner.init(next(it))
    for _ in range(args.warmup):
        state, m = learner.train_step(state, _to_device_batch(next(it)))
    jax.block_until_ready(m)
    timer = StepTimer()
    t0 = time.perf_counter()
    for _ in range(args.steps):
        batch = timer.timed_next(it)
        state, m = learner.train_step(state, _to_device_batch(batch))
        timer.step_done()
    jax.block_until_ready(m)
    s = timer.summary()
    out = {
        "variant": args.variant,
        "batch_size": config.batch_size,
        "steps": args.steps,
        "seconds": round(time.perf_counter() - t0, 2),
        "steps_per_s": round(s["steps_per_sec"], 2),
        "samples_per_s": round(s["steps_per_sec"] * config.batch_size, 1),
        "data_wait_fraction": round(s["data_wait_fraction"], 4),
        "load1_after": machine.load1(),
    }
    print(json.dumps(out), flush=True)
    return out


COMMANDS = {"trunk-step": (_trunk_args, trunk_step), "state-vqvae": (_vqvae_args, state_vqvae)}


def main(argv=None):
    return machine.cli(
        "python -m bench.training", __doc__.split("\n\n")[0], COMMANDS, "trunk-step", argv
    )


if __name__ == "__main__":
    main()
