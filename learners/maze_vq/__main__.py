"""Train the maze state VQVAE or prior on code episodes (resumable), or write them.

    python -m learners.maze_vq --stage state --config configs/maze_vq.py:cpu_small \
        --workdir W --codes 'CODES/*.npz'          # trains in W/state
    python -m learners.maze_vq --stage prior --config configs/maze_vq.py:cpu_small \
        --workdir W --codes 'CODES/*.npz'          # trains in W/prior from W/state
    python -m learners.maze_vq --stage codes --frames 'EPISODES/*.npz' \
        --frame_checkpoint FRAME_RUN --codes_out CODES

Code episodes: see ``learners.maze_vq.data``. The last ``data.valid_fraction``
of the files is held out for validation. Rerunning a command on the same
workdir resumes from its latest checkpoint.
"""

from __future__ import annotations

import os
import sys

from absl import app, flags
from ml_collections import config_flags

from learners.maze_vq import data as data_lib
from runstore.runs import find_run_dir

_CONFIG = config_flags.DEFINE_config_file("config", None, "maze_vq config file.")
_STAGE = flags.DEFINE_enum("stage", None, ["state", "prior", "codes"], "what to run")
_WORKDIR = flags.DEFINE_string("workdir", None, "run directory (state/ and prior/ inside)")
_CODES = flags.DEFINE_string("codes", None, "glob of code-episode .npz files")
_FRAMES = flags.DEFINE_string("frames", None, "--stage codes: glob of maze episode .npz files")
_FRAME_CKPT = flags.DEFINE_string("frame_checkpoint", None, "--stage codes: frame VQVAE run")
_CODES_OUT = flags.DEFINE_string("codes_out", None, "--stage codes: output directory")
flags.mark_flags_as_required(["stage"])


def _log(msg: str) -> None:
    print(msg, flush=True)


def _split(episodes: list, fraction: float) -> tuple[list, list]:
    n_valid = int(round(len(episodes) * fraction)) if len(episodes) > 1 else 0
    n_valid = min(n_valid, len(episodes) - 1)
    return episodes[: len(episodes) - n_valid], episodes[len(episodes) - n_valid :]


def _write_codes() -> None:
    from learners.frame_vqvae.encoding import FrameCoder

    if not (_FRAMES.value and _FRAME_CKPT.value and _CODES_OUT.value):
        sys.exit("--stage codes needs --frames, --frame_checkpoint and --codes_out")
    paths = data_lib.encode_episodes_to_codes(
        FrameCoder(_FRAME_CKPT.value).load(), _FRAMES.value, _CODES_OUT.value
    )
    _log(f"{len(paths)} code episodes in {_CODES_OUT.value}")


def _state_run(config, state_dir: str):
    from learners.maze_vq.state_learner import restore_state

    return restore_state(*find_run_dir(state_dir, "maze_vq state run"))


def main(argv):
    del argv
    if _STAGE.value == "codes":
        return _write_codes()
    config = _CONFIG.value
    if config is None or not _WORKDIR.value:
        sys.exit(f"--stage {_STAGE.value} needs --config and --workdir")
    d = config.data
    pattern = _CODES.value or d.codes
    try:
        episodes = data_lib.load_code_episodes(
            pattern, d.num_actions, d.discount, d.seq_len, d.grid_size, d.max_episodes
        )
    except (ValueError, FileNotFoundError) as e:
        sys.exit(str(e))
    train, valid = _split(episodes, d.valid_fraction)
    _log(f"{len(train)} train / {len(valid)} valid episodes from {pattern}")
    if _STAGE.value == "state":
        from learners.maze_vq.state_learner import MazeStateLearner

        block, learner = config.state, MazeStateLearner(config)

        def make_iterator(start):
            return data_lib.random_windows(train, block.batch_size, d.seq_len, block.seed, start)

        valid_rows = data_lib.all_windows(valid, d.seq_len) if valid else None
        workdir = os.path.join(_WORKDIR.value, "state")
    else:
        from learners.maze_vq.prior_learner import MazePriorLearner, latent_windows

        state_dir = config.prior.state_checkpoint or os.path.join(_WORKDIR.value, "state")
        state_learner, state = _state_run(config, state_dir)
        _log(f"state VQVAE {state_dir} at step {int(state.step)}")
        block, learner = config.prior, MazePriorLearner(config)
        rows = latent_windows(state_learner, state, data_lib.all_windows(train, d.seq_len))
        valid_rows = (
            latent_windows(state_learner, state, data_lib.all_windows(valid, d.seq_len))
            if valid
            else None
        )

        def make_iterator(start):
            return data_lib.random_rows(rows, block.batch_size, block.seed, start)

        workdir = os.path.join(_WORKDIR.value, "prior")
    make_valid = None
    if valid_rows is not None:
        make_valid = lambda: data_lib.sequential_rows(valid_rows, block.valid_batch_size)  # noqa: E731
    learner.train(make_iterator, workdir, make_valid_batches=make_valid, log_fn=_log)


if __name__ == "__main__":
    app.run(main)
