"""Train a transition model (any planning path) from trajectory TFRecords; resumable.

    python -m learners.transition --config configs/transition.py:vq_hybrid_cpu_small \
        --workdir DIR [--config.data.train_records=GLOB] [--config.max_train_seconds=900]

Rerunning the same command on the same ``--workdir`` resumes from the latest
checkpoint (parameters, optimiser state and step; the data order after a resume
is seeded by the resumed step). VQ paths read code-labelled records
(``python -m pipeline.label_codes``). In the full program the same learner is fed
from Reverb instead (``pipeline.nodes.transition_learner_node``).
"""

from __future__ import annotations

import logging

from absl import app, flags
from ml_collections import config_flags

from learners.transition import data
from learners.transition.learner import TransitionLearner

_CONFIG = config_flags.DEFINE_config_file("config", None, "transition-model config file.")
_WORKDIR = flags.DEFINE_string("workdir", None, "checkpoints and logs")
flags.mark_flags_as_required(["config", "workdir"])


def _weights(text: str) -> list[float] | None:
    """ "0.8,0.2" -> [0.8, 0.2]; "" -> None (config ``data.mix_weights``)."""
    if not text:
        return None
    try:
        return [float(w) for w in str(text).split(",")]
    except ValueError:
        raise ValueError(f"data.mix_weights {text!r}: expected comma-separated numbers") from None


def main(argv):
    del argv
    logging.getLogger().setLevel(logging.INFO)
    config = _CONFIG.value
    learner = TransitionLearner(config)
    m = config.model.num_codebooks
    d = config.data

    def make_iterator(start_step):
        return data.record_batches(
            d.train_records,
            config.batch_size,
            config.unroll_steps,
            m,
            seed=config.seed + start_step,
            shuffle_buffer=d.shuffle_buffer,
            end_fraction=d.get("end_fraction", 0.0),
            mix_weights=_weights(d.mix_weights),
        )

    make_valid = None
    if d.valid_records:
        valid = data.fixed_windows(
            d.valid_records, d.valid_windows, config.batch_size, config.unroll_steps, m
        )
        make_valid = lambda: valid  # noqa: E731
    state = learner.train(make_iterator, _WORKDIR.value, make_valid=make_valid)
    print(f"trained to step {int(state.step)} in {_WORKDIR.value}", flush=True)


if __name__ == "__main__":
    app.run(main)
