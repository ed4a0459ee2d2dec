"""Train the maze frame VQVAE (resumable).

    python -m learners.frame_vqvae --config configs/frame_vqvae.py:cpu_small \
        --workdir DIR --frames 'EPISODES/*.npz' [--config.num_steps=...]

``--frames`` (or ``config.data.frames``) is a glob of maze episode npz files
with key ``frames`` uint8 [T+1, S, S, 3] (``python -m envs.maze`` writes them);
other inputs are refused with a message. Rerunning the same command on the same
``--workdir`` resumes from the latest checkpoint.
"""

from __future__ import annotations

import sys

from absl import app, flags
from ml_collections import config_flags

from learners.frame_vqvae import data as data_lib
from learners.frame_vqvae.learner import FrameVQVAELearner

_CONFIG = config_flags.DEFINE_config_file("config", None, "frame VQVAE config file.")
_WORKDIR = flags.DEFINE_string("workdir", None, "checkpoints and logs")
_FRAMES = flags.DEFINE_string("frames", None, "glob of episode .npz files (key 'frames')")
flags.mark_flags_as_required(["config", "workdir"])


def _log(msg: str) -> None:
    print(msg, flush=True)


def main(argv):
    del argv
    config = _CONFIG.value
    pattern = _FRAMES.value or config.data.frames
    d = config.data
    try:
        train, valid = data_lib.train_valid_frames(
            pattern, d.max_frames, d.valid_fraction, d.valid_max_frames
        )
    except (ValueError, FileNotFoundError) as e:
        sys.exit(str(e))
    s = config.model.frame_size
    if train.shape[1:] != (s, s, 3):
        sys.exit(
            f"frames: {pattern!r} holds {train.shape[1:]} frames, the config wants ({s}, {s}, 3)"
        )
    _log(f"train frames {len(train)}, valid frames {len(valid)} from {pattern}")
    learner = FrameVQVAELearner(config)

    def make_iterator(start_step):
        return data_lib.random_batches(train, config.batch_size, config.seed, start_step)

    make_valid = None
    if len(valid):
        make_valid = lambda: data_lib.sequential_batches(valid, config.valid_batch_size)  # noqa: E731
    learner.train(make_iterator, _WORKDIR.value, make_valid_batches=make_valid, log_fn=_log)


if __name__ == "__main__":
    app.run(main)
