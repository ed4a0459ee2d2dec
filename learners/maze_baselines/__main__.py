"""Train a maze baseline (resumable).

    python -m learners.maze_baselines --config configs/maze_baselines.py:lstm_cpu_small \
        --workdir W --episodes 'EPISODES/*.npz' [--config.num_steps=...]

``--episodes`` (or ``config.data.episodes``) is a glob of maze episode npz files
(``envs.maze.episode_files``); random windows of ``config.window_length`` steps
are drawn from them. Rerunning on the same ``--workdir`` resumes.
"""

from __future__ import annotations

import sys

from absl import app, flags
from ml_collections import config_flags

from learners.maze_baselines import data as data_lib
from learners.maze_baselines.learner import MazeBaselineLearner

_CONFIG = config_flags.DEFINE_config_file("config", None, "maze baselines config file.")
_WORKDIR = flags.DEFINE_string("workdir", None, "checkpoints and logs")
_EPISODES = flags.DEFINE_string("episodes", None, "glob of maze episode .npz files")
flags.mark_flags_as_required(["config", "workdir"])


def _log(msg: str) -> None:
    print(msg, flush=True)


def main(argv):
    del argv
    c = _CONFIG.value
    pattern = _EPISODES.value or c.data.episodes
    L = c.window_length
    try:
        files = data_lib.episode_files(pattern)
        train_files, valid_files = data_lib.split_files(files, c.data.valid_fraction)
        train = data_lib.load_episodes(train_files, L, c.data.max_episodes)
        valid = data_lib.load_episodes(valid_files, L) if valid_files else []
    except (ValueError, FileNotFoundError) as e:
        sys.exit(str(e))
    s = c.model.frame_size
    if train[0].frames.shape[1:] != (s, s, 3):
        sys.exit(
            f"episodes: {pattern!r} holds {train[0].frames.shape[1:]} frames, "
            f"the config wants ({s}, {s}, 3)"
        )
    _log(f"{len(train)} train / {len(valid)} valid episodes from {pattern}")
    learner = MazeBaselineLearner(c)

    def make_iterator(start_step):
        return data_lib.random_windows(train, c.batch_size, L, c.seed, start_step)

    make_valid = None
    if valid:
        make_valid = lambda: data_lib.sequential_windows(  # noqa: E731
            valid, c.valid_batch_size, L, c.data.valid_max_windows
        )
    learner.train(make_iterator, _WORKDIR.value, make_valid_batches=make_valid, log_fn=_log)


if __name__ == "__main__":
    app.run(main)
