"""Configs of the maze state VQVAE and transition prior (3-D maze track, stages 2-3).

Variants (``--config configs/maze_vq.py:VARIANT``):

* ``paper``: M = 32 latents per step, each with its own codebook of 512 codes x
  64 dims (paper); 16x16 frame-code grids of a 512-code frame VQVAE; windows of
  16 steps; prior: an 8-layer, 512-wide causal Transformer over the
  ``16 * 33 = 528`` path tokens (the widths are our reading, the paper gives
  the codebooks).
* ``cpu_small``: still M = 32 codebooks, smaller ones (128 codes x 32 dims),
  8-step windows, narrow convs / LSTMs and a 2-layer, 128-wide prior; sized for
  a shared 2-core CPU.

Blocks: ``data`` (shared by both stages: grid, frame codebook size, actions,
window length, discount), ``state`` and ``prior`` (each a full learner config:
seed, batch size, steps, model, optimiser, logging, checkpointing).
"""

from __future__ import annotations

import ml_collections

VARIANTS = ("cpu_small", "paper")


def _learner_block(batch_size: int, num_steps: int, learning_rate: float):
    c = ml_collections.ConfigDict()
    c.seed = 0
    c.batch_size = batch_size
    c.num_steps = num_steps
    c.optim = ml_collections.ConfigDict()
    c.optim.learning_rate = learning_rate
    c.optim.decay_rate = 0.9
    c.optim.decay_steps = 100_000
    c.optim.staircase = True
    c.optim.grad_clip = 1.0  # 0 disables global-norm clipping
    c.checkpoint_every = 5_000
    c.keep_checkpoints = 3
    c.log_every = 100
    c.eval_every = 5_000
    c.valid_batch_size = batch_size
    c.tensorboard = True
    c.prefetch = 4
    c.usage_window = 1_000  # steps over which "fraction of codes used" is counted
    # > 0: stop after this many seconds of budget_clock ("wall" or "process" CPU
    # seconds), counted across resumes (learners.common.training).
    c.max_train_seconds = 0.0
    c.budget_clock = "wall"
    return c


def _base() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.data = ml_collections.ConfigDict()
    c.data.codes = ""  # glob of code-episode .npz files (--codes overrides)
    c.data.grid_size = 16  # h = w of the frame VQVAE's code grid
    c.data.num_frame_codes = 512  # K_frame
    c.data.num_actions = 6  # envs.maze.NUM_ACTIONS; token 6 = START
    c.data.seq_len = 16  # T steps per training window
    c.data.discount = 0.99  # value target = discounted return from each frame
    c.data.valid_fraction = 0.05  # last files held out
    c.data.max_episodes = 0  # 0: all files

    s = c.state = _learner_block(batch_size=32, num_steps=200_000, learning_rate=3e-4)
    s.model = ml_collections.ConfigDict()
    s.model.embed_dim = 64
    s.model.hidden = 128
    s.model.num_res_blocks = 2
    s.model.res_bottleneck = 32
    s.model.num_downsamples = 2
    s.model.torso_dim = 512
    s.model.lstm_hidden = 512
    s.model.bidirectional = False  # True: the encoder also sees the window's future
    s.vq = ml_collections.ConfigDict()
    s.vq.num_codebooks = 32  # M latents per step, one codebook each
    s.vq.num_codes = 512
    s.vq.code_dim = 64
    s.vq.beta = 0.25
    s.vq.decay = 0.99
    s.vq.epsilon = 1e-5
    s.vq.dead_threshold = 0.01  # counts are EMA assignments per step out of B * T
    s.vq.restart_count = 1.0
    s.vq.kmeans_iters = 0

    p = c.prior = _learner_block(batch_size=32, num_steps=200_000, learning_rate=3e-4)
    p.model = ml_collections.ConfigDict()
    p.model.d_model = 512
    p.model.num_layers = 8
    p.model.num_heads = 8
    p.model.mlp_dim = 2048
    p.model.head_hidden = 256
    p.value_weight = 0.25
    p.reward_weight = 1.0
    p.state_checkpoint = ""  # state VQVAE run; default WORKDIR/state
    p.temperature = 1.0  # sampling temperature (<= 0: greedy)
    p.num_samples = 4  # k samples per prefix
    p.prefix_steps = 4  # T0 ground-truth steps when sampling
    return c


def get_config(variant: str = "cpu_small") -> ml_collections.ConfigDict:
    c = _base()
    if variant == "paper":
        pass
    elif variant == "cpu_small":
        c.data.seq_len = 8
        s = c.state
        s.batch_size, s.num_steps, s.optim.learning_rate = 16, 4_000, 1e-3
        s.model.embed_dim, s.model.hidden, s.model.res_bottleneck = 32, 64, 32
        s.model.torso_dim, s.model.lstm_hidden = 256, 256
        s.vq.num_codes, s.vq.code_dim = 128, 32
        p = c.prior
        p.batch_size, p.num_steps, p.optim.learning_rate = 16, 4_000, 1e-3
        p.model.d_model, p.model.num_layers, p.model.num_heads = 128, 2, 4
        p.model.mlp_dim, p.model.head_hidden = 512, 64
        p.prefix_steps = 2
        for b in (s, p):
            b.checkpoint_every, b.log_every, b.eval_every = 500, 50, 1_000
            b.usage_window = 500
    else:
        raise ValueError(f"unknown maze_vq config variant {variant!r} (known: {VARIANTS})")
    c.variant = variant
    return c
