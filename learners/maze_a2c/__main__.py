"""Train the maze A2C agent and log every episode its actors play (resumable).

    python -m learners.maze_a2c --config configs/maze_a2c.py:cpu_small \
        --workdir W --episodes_dir D [--config.total_env_steps=...]

Rerunning the same command resumes from the latest checkpoint in ``W`` and
continues each env seed's episode numbering from the files in ``D``.

Through Reverb (parallel actors: one such process per disjoint ``env_base_seed``
range, all into one table; one drain writes ``D``):

    python -m pipeline.replay.maze_episodes --out_dir D --port 8000
    python -m learners.maze_a2c --config configs/maze_a2c.py:cpu_small \
        --config.sink=reverb --config.reverb_address=localhost:8000 --workdir W --episodes_dir D

With the Reverb sink the episode numbering also follows the index ledger
``W/episode_index`` (covers episodes still queued; see ``actors.maze_reverb_sink``).

The actors are the ``module:function`` that ``config.collector`` names
(``actors.maze_collection.collector_from_config``): the learner package imports
no actor module.
"""

from __future__ import annotations

import importlib
import os

from absl import app, flags
from ml_collections import config_flags

from learners.maze_a2c.learner import train

_CONFIG = config_flags.DEFINE_config_file("config", None, "maze A2C config file.")
_WORKDIR = flags.DEFINE_string("workdir", None, "checkpoints and logs")
_EPISODES_DIR = flags.DEFINE_string("episodes_dir", None, "where episode .npz files go")
flags.mark_flags_as_required(["config", "workdir", "episodes_dir"])


def _log(msg: str) -> None:
    print(msg, flush=True)


def collector_factory(target: str):
    """The function ``"module:function"`` names (``config.collector``)."""
    module, sep, name = target.partition(":")
    if not sep:
        raise ValueError(f"config.collector {target!r} is not 'module:function'")
    return getattr(importlib.import_module(module), name)


def main(argv):
    del argv
    config = _CONFIG.value
    collector_from_config = collector_factory(config.collector)
    train(
        config,
        lambda apply_fn: collector_from_config(
            config,
            _EPISODES_DIR.value,
            apply_fn,
            index_dir=os.path.join(_WORKDIR.value, "episode_index"),
        ),
        _WORKDIR.value,
        log_fn=_log,
    )


if __name__ == "__main__":
    app.run(main)
