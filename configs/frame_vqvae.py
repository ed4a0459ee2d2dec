"""Configs of the maze frame VQVAE (stage one of the 3-D maze track).

Variants (``--config configs/frame_vqvae.py:VARIANT``):

* ``paper``: one codebook of 512 codes x 64 dims (paper), 64x64 frames to a
  16x16 code grid (two stride-2 stages), the classic VQ-VAE widths (128
  hiddens, 2 residual blocks of 32 bottleneck channels; the paper gives the
  codebook, these widths are our reading of its "standard VQVAE"), batch 64,
  Adam 3e-4.
* ``cpu_small``: the same 512 x 64 codebook and 16x16 grid with narrower convs
  (64 hiddens, 2 residual blocks of 32), batch 32, Adam 1e-3, 4k steps; sized to
  train on a shared 2-core CPU in about an hour (measured ~1 step/s at batch 32
  with other jobs on the machine).

Both: dead-code restarts with ``vq.dead_threshold`` 0.5 and ``vq.restart_count``
2.0 (see the comment in ``_base``), MSE on [0, 1] pixels (``loss.reconstruction``
"mse" or "l1").

Data: ``data.frames`` is a glob of maze episode ``.npz`` files (key ``frames``
uint8 [T+1, S, S, 3], ``envs.maze.recording``), loaded into memory up to
``data.max_frames`` frames; the last ``data.valid_fraction`` of the files (of
the frames, with a single file) is held out for validation PSNR.
"""

from __future__ import annotations

import ml_collections


def _base() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.seed = 0
    c.batch_size = 64
    c.num_steps = 200_000

    c.model = ml_collections.ConfigDict()
    c.model.frame_size = 64
    c.model.num_downsamples = 2  # code grid = frame_size / 2**num_downsamples = 16x16
    c.model.hidden = 128
    c.model.num_res_blocks = 2
    c.model.res_bottleneck = 32

    c.vq = ml_collections.ConfigDict()
    c.vq.num_codebooks = 1  # ONE codebook shared by every grid position
    c.vq.num_codes = 512
    c.vq.code_dim = 64
    c.vq.beta = 0.25
    c.vq.decay = 0.99
    c.vq.epsilon = 1e-5
    # Counts are EMA assignments per step out of B * h * w grid vectors (8192 at
    # batch 32): a code under 0.5 is dead; a restarted code starts at 2.0, so an
    # unused one is restarted again after ~140 steps (decay 0.99). With the chess
    # defaults (0.01 / 1.0) a collapsed codebook waited ~460 steps; on maze frames
    # these values took cpu_small from ~8 used codes to ~98% usage by step 200.
    c.vq.dead_threshold = 0.5
    c.vq.restart_count = 2.0
    c.vq.kmeans_iters = 0  # >0: k-means initialisation on the first batch

    c.loss = ml_collections.ConfigDict()
    c.loss.reconstruction = "mse"  # "mse" or "l1", on [0, 1] pixels
    c.loss.reconstruction_weight = 1.0

    c.optim = ml_collections.ConfigDict()
    c.optim.learning_rate = 3e-4
    c.optim.decay_rate = 0.9
    c.optim.decay_steps = 100_000
    c.optim.staircase = True
    c.optim.grad_clip = 0.0  # 0 disables global-norm clipping

    c.checkpoint_every = 5_000
    c.keep_checkpoints = 3
    c.log_every = 100
    c.eval_every = 5_000
    c.usage_window = 1_000  # steps over which "fraction of codes used" is counted
    c.tensorboard = True
    c.prefetch = 4
    c.valid_batch_size = 64
    # > 0: stop after this many seconds of budget_clock ("wall" or "process" CPU
    # seconds), counted across resumes (learners.common.training).
    c.max_train_seconds = 0.0
    c.budget_clock = "wall"

    c.data = ml_collections.ConfigDict()
    c.data.frames = ""  # glob of episode .npz files (--frames overrides)
    c.data.max_frames = 200_000  # 0: all frames
    c.data.valid_fraction = 0.05
    c.data.valid_max_frames = 2_048
    return c


def get_config(variant: str = "cpu_small") -> ml_collections.ConfigDict:
    c = _base()
    if variant == "paper":
        pass
    elif variant == "cpu_small":
        c.batch_size = 32
        c.num_steps = 4_000
        c.optim.learning_rate = 1e-3
        c.model.hidden = 64
        c.checkpoint_every = 500
        c.log_every = 50
        c.eval_every = 1_000
        c.data.max_frames = 50_000
        c.data.valid_max_frames = 1_024
    else:
        raise ValueError(f"unknown frame_vqvae config variant {variant!r}")
    c.variant = variant
    return c
