"""Throughput of the state VQVAE learner: steps/s, samples/s, data-wait fraction.

    python bench/bench_state_vqvae.py --variant cpu_small --steps 100 \
        [--pgn data/chess/valid-000.pgn.xz --games 200] [--no-prefetch]

Feeds in-memory PGN transitions through the same iterator + prefetch thread as
the learner and times ``train_step`` after a warm-up (compilation excluded).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402

from bench.machine import describe  # noqa: E402
from configs import state_vqvae as configs  # noqa: E402
from configs.paths import chess_corpus  # noqa: E402
from learners.common.loop import Prefetcher, StepTimer  # noqa: E402
from learners.state_vqvae import data as data_lib  # noqa: E402
from learners.state_vqvae.learner import StateVQVAELearner, _to_device_batch  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--variant", default="cpu_small")
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--batch-size", type=int, default=0, help="0: the config's")
    p.add_argument("--pgn", default=chess_corpus("valid-000.pgn.xz"))
    p.add_argument("--games", type=int, default=200)
    p.add_argument("--no-prefetch", action="store_true")
    args = p.parse_args()

    config = configs.get_config(args.variant)
    if args.batch_size:
        config.batch_size = args.batch_size
    data = data_lib.read_pgn_transitions(args.pgn, args.games)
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
        "seconds": time.perf_counter() - t0,
        "steps_per_sec": s["steps_per_sec"],
        "samples_per_sec": s["steps_per_sec"] * config.batch_size,
        "data_wait_fraction": s["data_wait_fraction"],
        "prefetch": not args.no_prefetch,
        "device": str(jax.devices()[0]),
        "machine": describe(),
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
