"""Configs of the maze A2C agent whose episodes form the maze data set.

    python -m learners.maze_a2c --config configs/maze_a2c.py:cpu_small --workdir W --episodes_dir D

Variants:

* ``cpu_small``: 8 envs x 32-step unrolls (256 env steps per update), RMSProp
  7e-4, entropy 0.01, 384k env steps = 3,000 episodes of 128 steps (1,500
  updates). At ~50-80 env steps/s on the 2-core machine that is 1.3-2.1 hours
  (measured ~35-40 env steps/s while other trainings shared it: ~3 hours).
* ``paper``: 32 envs x 32-step unrolls, 10M env steps (~78k episodes).

``env`` holds ``envs.maze.MazeConfig`` overrides (unknown names are refused).
"""

from __future__ import annotations

import ml_collections


def _base() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.seed = 0  # network init and action sampling
    c.env_base_seed = 0  # env i uses seed env_base_seed + i
    c.env = ml_collections.ConfigDict({"image_size": 64, "episode_steps": 128})
    c.num_envs = 8
    c.unroll_length = 32  # n of the n-step returns
    c.total_env_steps = 384_000
    c.fast_forward_on_resume = True  # see actors.maze_collection
    # Where episodes go: "directory" (npz files in --episodes_dir) or "reverb" (one
    # item per episode into reverb_table at reverb_address; the drain
    # `python -m pipeline.replay.maze_episodes --out_dir D` writes the same files).
    c.sink = "directory"
    c.reverb_address = "localhost:8000"
    c.reverb_table = "maze_episodes"
    c.reverb_timeout_s = 0.0  # while the table is full; 0 waits as long as it takes

    c.discount = 0.99
    c.value_coef = 0.5
    c.entropy_coef = 0.01

    c.optim = ml_collections.ConfigDict()
    c.optim.name = "rmsprop"  # or "adam"
    c.optim.learning_rate = 7e-4
    c.optim.rmsprop_decay = 0.99
    c.optim.eps = 1e-5
    c.optim.max_grad_norm = 0.5  # 0 disables global-norm clipping

    c.model = ml_collections.ConfigDict()
    c.model.channels = (16, 32, 32)
    c.model.kernels = (8, 4, 3)
    c.model.strides = (4, 2, 1)
    c.model.mlp_hidden = 256

    c.checkpoint_every = 50  # updates
    c.keep_checkpoints = 3
    c.log_every = 10
    c.tensorboard = True
    # > 0: save and stop once the run has trained this long, counted across resumes
    # (WORKDIR/budget.json, clock "wall" or "process").
    c.max_train_seconds = 0.0
    c.budget_clock = "wall"
    # The actors (``module:function(config, episodes_dir, apply_fn, index_dir)``)
    # that ``python -m learners.maze_a2c`` trains with; the learner takes any
    # collector, so it imports no actor module itself.
    c.collector = "actors.maze_collection:collector_from_config"
    return c


def get_config(variant: str = "cpu_small") -> ml_collections.ConfigDict:
    c = _base()
    if variant == "cpu_small":
        # 3,000 episodes x 128 steps; at ~50-80 env steps/s on this 2-core machine
        # that is 1.3-2.1 hours (hours, not minutes; ~3 h at the ~35-40 measured
        # while other trainings shared it).
        c.total_env_steps = 3_000 * 128
    elif variant == "paper":
        c.num_envs = 32
        c.total_env_steps = 10_000_000
        c.checkpoint_every = 200
        c.log_every = 50
    else:
        raise ValueError(f"unknown maze_a2c config variant {variant!r}; use cpu_small or paper")
    return c
