"""Train the state VQVAE (resumable).

    python -m learners.state_vqvae --config configs/state_vqvae.py:cpu_small \
        --workdir DIR [--config.num_steps=...]

Rerunning the same command on the same ``--workdir`` resumes from the latest
checkpoint. With ``config.data.source == "pgn"`` transitions are parsed from PGN
into memory (cached as ``.npz`` under ``config.data.cache_dir``).
"""

from __future__ import annotations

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


def main(argv):
    del argv
    config = _CONFIG.value
    if config.data.source != "pgn":
        sys.exit(
            f"data.source={config.data.source!r}: only 'pgn' is wired here; feed other "
            "iterators through StateVQVAELearner.train(make_iterator=...) and data.adapt_iterator"
        )
    _log(f"loading transitions from {config.data.train_pgn} ...")
    train, valid = data_lib.load_pgn_data(config)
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
