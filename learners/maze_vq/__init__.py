"""Stages two and three of the 3-D maze track, on frame codes (not pixels).

Public API:

* ``data``: the code-episode format (npz ``codes`` int32 [T+1, h, w], ``actions``
  int32 [T], ``rewards`` float32 [T]), ``encode_episodes_to_codes(frame_coder,
  episode_glob, out_dir)``, training windows and batch iterators.
* ``state_learner.MazeStateLearner(config)``: the maze state VQVAE
  (``networks.maze_state_vqvae``, M = 32 codebooks), resumable ``train``.
* ``prior_learner.MazePriorLearner(config)``: the causal Transformer prior over
  action / latent tokens with value and reward heads
  (``networks.maze_transformer``), resumable ``train``; ``latent_windows``.
* ``sampling``: ``sample_latents`` (KV-cached, jitted), ``rollout`` (encode
  prefix -> sample -> decode to frame codes), ``codes_to_frames`` (pixels).

Entry point: ``python -m learners.maze_vq --stage state|prior --config
configs/maze_vq.py:cpu_small --workdir W --codes 'CODES/*.npz'`` (the state
stage trains in ``W/state``, the prior stage in ``W/prior`` from ``W/state``);
``--stage codes --frames 'EPISODES/*.npz' --frame_checkpoint F --codes_out D``
writes the code episodes.
"""

from learners.maze_vq.data import encode_episodes_to_codes

__all__ = ["encode_episodes_to_codes"]
