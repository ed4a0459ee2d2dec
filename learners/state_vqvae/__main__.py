"""Train the state VQVAE (resumable).

    python -m learners.state_vqvae --config configs/state_vqvae.py:cpu_small \
        --workdir DIR [--config.num_steps=...]

Rerunning the same command on the same ``--workdir`` resumes from the latest
checkpoint. With ``config.data.source == "pgn"`` transitions are parsed from PGN
into memory (cached as ``.npz`` under ``config.data.cache_dir``).
"""

from __future__ import annotations

import hashlib
import os
import sys

from absl import app, flags
from ml_collections import config_flags

from learners.state_vqvae import data as data_lib
from learners.state_vqvae.learner import StateVQVAELearner

_CONFIG = config_flags.DEFINE_config_file("config", None, "state VQVAE config file.")
_WORKDIR = flags.DEFINE_string("workdir", None, "checkpoints and logs")
flags.mark_flags_as_required(["config", "workdir"])


def _log(msg: str) -> None:
    print(msg, flush=True)


def _cache_path(cache_dir: str, pattern: str, max_games: int) -> str | None:
    if not cache_dir:
        return None
    tag = hashlib.sha1(f"{pattern}|{max_games}".encode()).hexdigest()[:10]
    return os.path.join(cache_dir, f"transitions_{tag}.npz")


def load_pgn_data(config):
    """(train Transitions, valid Transitions) for ``data.source == "pgn"``."""
    d = config.data
    train = data_lib.cached_pgn_transitions(
        d.train_pgn,
        d.train_max_games or None,
        _cache_path(d.cache_dir, d.train_pgn, d.train_max_games),
    )
    valid = data_lib.cached_pgn_transitions(
        d.valid_pgn,
        d.valid_max_games or None,
        _cache_path(d.cache_dir, d.valid_pgn, d.valid_max_games),
    )
    if d.valid_max_samples:
        valid = valid.slice(d.valid_max_samples)
    return train, valid


def main(argv):
    del argv
    config = _CONFIG.value
    if config.data.source != "pgn":
        sys.exit(
            f"data.source={config.data.source!r}: only 'pgn' is wired here; feed other "
            "iterators through StateVQVAELearner.train(make_iterator=...) and data.adapt_iterator"
        )
    _log(f"loading transitions from {config.data.train_pgn} ...")
    train, valid = load_pgn_data(config)
    _log(f"train transitions {len(train)}, valid transitions {len(valid)}")
    learner = StateVQVAELearner(config)

    def make_iterator(start_step):
        return data_lib.random_batches(train, config.batch_size, config.seed, start_step)

    learner.train(
        make_iterator,
        _WORKDIR.value,
        make_valid_batches=lambda: data_lib.sequential_batches(valid, 1024),
        log_fn=_log,
    )


if __name__ == "__main__":
    app.run(main)
