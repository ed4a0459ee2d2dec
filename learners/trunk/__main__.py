"""Pre-train the trunk on single positions of PGN games; resumable.

    python -m learners.trunk --config configs/trunk.py:cpu_6x64 --workdir DIR \
        [--config.max_train_seconds=21600] [--config.data.train_pgn=A.pgn,B.pgn.xz]

Rerunning the same command on the same ``--workdir`` resumes from the latest
checkpoint (parameters, optimiser state, step and the CPU-second budget); the
position stream then passes over the rows earlier steps consumed, so the
resumed run trains on positions it has not seen. SIGTERM saves and stops.
Logs: ``DIR/metrics.jsonl`` (and TensorBoard), one line per ``log_every`` steps
with samples/s, data-wait fraction and FLOP utilisation against
``config.peak_flops``; validation top-1 / top-5 / value on fixed positions of
``data.valid_pgn`` and ``data.valid_fics_pgn`` every ``eval_every`` steps.
"""

from __future__ import annotations

import json
import os

from absl import app, flags
from ml_collections import config_flags

from learners.common.training import timing_note, train_learner
from learners.trunk import positions
from learners.trunk.learner import TrunkLearner

_CONFIG = config_flags.DEFINE_config_file("config", None, "trunk config file.")
_WORKDIR = flags.DEFINE_string("workdir", None, "checkpoints and logs")
flags.mark_flags_as_required(["config", "workdir"])


def _paths(spec: str, field: str) -> list[str]:
    paths = [p for p in spec.split(",") if p]
    missing = [p for p in paths if not os.path.isfile(p)]
    if not paths or missing:
        raise SystemExit(f"config.data.{field}: no such PGN file(s) {missing or spec!r}")
    return paths


def _log_line(step, scalars, elapsed) -> str:
    util = scalars.get("flop_utilisation")
    extra = f" util {util:.3f}" if util is not None else ""
    return (
        f"step {step} loss {scalars['loss']:.4f} top1 {scalars['policy_top1']:.3f} "
        f"value_mse {scalars['value_mse']:.3f} lr {scalars['learning_rate']:.2e} "
        f"samples/s {scalars.get('samples_per_sec', 0):.0f}{extra} {timing_note(scalars, elapsed)}"
    )


def train(config, workdir: str, log_fn=print):
    """Trains (or resumes) the trunk in ``workdir``; returns the final state."""
    d = config.data
    train_paths = _paths(d.train_pgn, "train_pgn")
    learner = TrunkLearner(config)
    buffer = max(d.shuffle_buffer, config.batch_size)

    def make_iterator(start_step: int):
        skip = start_step * config.batch_size + (buffer if start_step else 0)
        return positions.PositionStream(
            train_paths,
            config.batch_size,
            buffer,
            seed=config.seed + start_step,
            skip_positions=skip,
        )

    sets = {}
    for name, field in (("main", "valid_pgn"), ("fics", "valid_fics_pgn")):
        spec = d[field]
        if spec:
            rows = positions.fixed_positions(
                _paths(spec, field), d.valid_positions, d.valid_game_stride, seed=config.seed
            )
            sets[name] = positions.batches_of(rows, 1024)
    flops = None
    if config.log_flops:
        # One batch of the first games: shapes and dtypes for XLA's FLOP count.
        probe = next(positions.PositionStream(train_paths, config.batch_size, config.batch_size))
        flops = learner.flops_per_step(probe)
    os.makedirs(workdir, exist_ok=True)
    with open(os.path.join(workdir, "flops.json"), "w") as f:
        json.dump({"flops_per_step": flops, "batch_size": config.batch_size}, f)
    return train_learner(
        learner,
        make_iterator,
        workdir,
        make_valid_batches=(lambda: sets) if sets else None,
        format_log=_log_line,
        samples_per_step=config.batch_size,
        flops_per_step=flops,
        log_fn=log_fn,
    )


def main(argv):
    del argv
    state = train(_CONFIG.value, _WORKDIR.value, log_fn=lambda s: print(s, flush=True))
    print(f"trained to step {int(state.step)} in {_WORKDIR.value}", flush=True)


if __name__ == "__main__":
    app.run(main)
