"""Configs of the MBRE evaluator (``python -m evaluators.mbre --config configs/mbre.py:VARIANT``).

Variants:

* ``paper``: k = 1000 samples per prefix, T0 = 16 given frames, T_max = 128
  frames scored (128-step maze episodes), all test episodes.
* ``cpu_small``: the same T0 / T_max with k = 16 and 8 test episodes.

Fields: ``episodes`` glob of maze episode npz files of the TEST split
(``envs.maze.episode_files``; override with ``--set episodes=GLOB``),
``max_episodes`` (0: all), ``t0``, ``t_max``, ``k``, ``samplers`` (spec strings,
``evaluators.mbre.samplers.make_sampler``), ``seed``; ``sample_chunk`` (samples
drawn and scored at a time), ``rollout_samples`` / ``rollout_every`` (rollout
strip: rollouts per stochastic model, column stride), ``log_y`` (MBRE panels),
``tensorboard`` / ``step`` (summaries under ``DIR/tensorboard`` at that step),
``reconstruction`` (also score each trained model's reconstruction of the whole
test episodes: ``evaluators.mbre.reconstruction``).
"""

from __future__ import annotations

import ml_collections


def get_config(variant: str = "cpu_small") -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.episodes = "runs/maze/episodes/test/*.npz"
    c.max_episodes = 0
    c.t0 = 16
    c.t_max = 128
    c.k = 1000
    c.samplers = ["repeat_last"]
    c.seed = 0
    c.sample_chunk = 50
    c.rollout_samples = 3
    c.rollout_every = 8
    c.log_y = True
    c.tensorboard = True  # DIR/tensorboard: final MBRE scalars + rollout strip image
    c.reconstruction = True  # models with ``reconstruct``: PSNR of the episodes seen whole
    c.step = 0  # TensorBoard step of those summaries (e.g. the evaluated checkpoint step)
    if variant == "paper":
        pass
    elif variant == "cpu_small":
        c.k = 16
        c.max_episodes = 8
        c.sample_chunk = 16
    else:
        raise ValueError(f"unknown mbre config variant {variant!r}")
    c.variant = variant
    return c
