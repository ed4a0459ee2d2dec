"""Configs of the two maze baselines (Ozair et al. 2021, section 5.2): the
deterministic LSTM next-frame predictor and the sequential GECO VAE.

    python -m learners.maze_baselines --config configs/maze_baselines.py:VARIANT \
        --workdir W --episodes 'EPISODES/*.npz'

Variants:

* ``lstm_cpu_small``, ``geco25_cpu_small``, ``geco33_cpu_small``: 64x64 frames,
  the frame VQVAE ``cpu_small`` torso (64 hiddens, 2 residual blocks of 32,
  two stride-2 stages to a 16x16 grid of 16 channels), 256-unit LSTM, 32-dim
  latent, windows of 16 steps, batch 8, Adam 1e-3, 5k steps. Measured on the
  2-core CPU: the LSTM ~0.28 steps/s sharing it with one other job, LSTM and
  both GECO VAEs 0.09-0.12 steps/s each when all three train at once (each step
  runs the torso over 8 x 17 frames), so 5k steps are ~5 h alone per model:
  a budget for several sessions (resume) or a GPU.
* ``lstm_paper``, ``geco25_paper``, ``geco33_paper``: the frame VQVAE ``paper``
  torso (128 hiddens), 1024-unit LSTM, 64-dim latent, windows of 32 steps,
  batch 32, Adam 3e-4, 200k steps. The paper does not list these widths; they
  are our reading of "the same torso" at its scale.

GECO: ``geco.target_psnr`` 25 or 33 dB gives the tolerance ``10 ** (-psnr / 10)``
per-pixel MSE on [0, 1] pixels (3.16e-3 and 5.01e-4); the multiplier starts at
``lambda_init`` and follows ``lambda <- lambda * exp(lambda_lr * C_ma)`` (see
``learners.maze_baselines.geco``). For the lstm variants the ``geco`` block is
unused.

Data: ``data.episodes`` is a glob of maze episode npz files
(``envs.maze.episode_files``), at most ``data.max_episodes`` are loaded; the
last ``data.valid_fraction`` of the files are validation windows.
"""

from __future__ import annotations

import ml_collections

VARIANTS = (
    "lstm_cpu_small",
    "geco25_cpu_small",
    "geco33_cpu_small",
    "lstm_paper",
    "geco25_paper",
    "geco33_paper",
)


def _base() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.seed = 0
    c.batch_size = 32
    c.window_length = 32  # L steps: windows hold L+1 frames and L actions
    c.num_steps = 200_000

    c.model = ml_collections.ConfigDict()
    c.model.kind = "lstm"  # "lstm" or "geco_vae"
    c.model.frame_size = 64
    c.model.num_downsamples = 2
    c.model.hidden = 128
    c.model.num_res_blocks = 2
    c.model.res_bottleneck = 32
    c.model.grid_channels = 16
    c.model.embed_dim = 512
    c.model.lstm_size = 1024
    c.model.num_actions = 6  # envs.maze.NUM_ACTIONS
    c.model.latent_dim = 64
    c.model.dist_hidden = 512
    c.model.min_std = 1e-3

    c.geco = ml_collections.ConfigDict()
    c.geco.target_psnr = 25.0  # dB; tolerance = 10 ** (-target_psnr / 10)
    c.geco.lambda_init = 1.0
    c.geco.lambda_lr = 10.0  # per unit of C_ma (per-pixel MSE) per step
    c.geco.ma_decay = 0.99
    c.geco.lambda_min = 1e-6
    c.geco.lambda_max = 1e6
    c.geco.normalise = True  # loss / (1 + lambda): bounded scale (learners.maze_baselines.geco)

    c.optim = ml_collections.ConfigDict()
    c.optim.learning_rate = 3e-4
    c.optim.grad_clip = 1.0  # 0 disables global-norm clipping

    c.eval = ml_collections.ConfigDict()
    c.eval.prefix_frames = 8  # T0 observed frames before the open-loop rollout

    c.checkpoint_every = 5_000
    c.keep_checkpoints = 3
    c.log_every = 100
    c.eval_every = 5_000
    c.tensorboard = True
    c.prefetch = 4
    c.valid_batch_size = 32
    # > 0: stop after this many seconds of budget_clock ("wall" or "process" CPU
    # seconds), counted across resumes (learners.common.training).
    c.max_train_seconds = 0.0
    c.budget_clock = "wall"

    c.data = ml_collections.ConfigDict()
    c.data.episodes = ""  # glob of episode .npz files (--episodes overrides)
    c.data.max_episodes = 2_000  # 0: all
    c.data.valid_fraction = 0.05
    c.data.valid_max_windows = 256
    return c


def _cpu_small(c: ml_collections.ConfigDict) -> None:
    c.batch_size = 8
    c.window_length = 16
    c.num_steps = 5_000
    c.model.hidden = 64
    c.model.embed_dim = 256
    c.model.lstm_size = 256
    c.model.latent_dim = 32
    c.model.dist_hidden = 256
    c.optim.learning_rate = 1e-3
    c.eval.prefix_frames = 4
    c.checkpoint_every = 500
    c.log_every = 50
    c.eval_every = 1_000
    c.valid_batch_size = 16
    c.data.max_episodes = 400
    c.data.valid_max_windows = 64


def get_config(variant: str = "lstm_cpu_small") -> ml_collections.ConfigDict:
    if variant not in VARIANTS:
        raise ValueError(f"unknown maze_baselines config variant {variant!r} (known: {VARIANTS})")
    c = _base()
    model, scale = variant.split("_", 1)
    if scale == "cpu_small":
        _cpu_small(c)
    if model != "lstm":
        c.model.kind = "geco_vae"
        c.geco.target_psnr = {"geco25": 25.0, "geco33": 33.0}[model]
    c.variant = variant
    return c
