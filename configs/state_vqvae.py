"""Configs of the chess state VQVAE (stage one), as ml_collections data.

Variants (``--config configs/state_vqvae.py:VARIANT``):

* ``paper``: the paper's appendix: residual stacks of 16 blocks, 256 hiddens,
  64 bottleneck hiddens; 2 codebooks x 64 codes x 256 dims.
* ``paper_main_text``: as ``paper`` with the main text's 2 x 128 codes x 64 dims.
* ``cpu_small``: sized to train a useful model on a 2-core CPU in about an hour
  (6 blocks x 64 hiddens x 32 bottleneck, global pooling, after-state input
  planes, 2 x 64 x 64 codes, batch 128, learning rate 1e-3).
* ``paper_factorised`` / ``cpu_small_factorised``: ``paper`` / ``cpu_small`` plus
  the agent latent set of the VQPure path (``agent_vq``: 2 codebooks x 64 codes,
  code_dim as the env set) and the action decoder; the decoder of s_{t+1} then
  no longer sees a_t. The agent encoder and action decoder have
  ``model.agent_num_blocks`` residual blocks (16 for paper, 3 for cpu_small).

Whether a config is factorised: it has a non-None ``agent_vq`` block
(``config.get("agent_vq") is not None``); env codebooks ``vq.num_codebooks``,
agent codebooks ``agent_vq.num_codebooks``. Non-factorised variants have no
``agent_vq`` key at all (so old ``config.json`` files load unchanged).

All variants: Adam, learning rate decayed by 0.9 every 100k steps (3e-4 except
``cpu_small``).
"""

from __future__ import annotations

import ml_collections

from configs.paths import chess_corpus, data_path


def _base() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.seed = 0
    c.batch_size = 256
    c.num_steps = 1_000_000
    c.init_from = ""  # a state VQVAE run/pretrained dir: warm start from its matching arrays

    c.model = ml_collections.ConfigDict()
    c.model.num_blocks = 16
    c.model.hidden = 256
    c.model.bottleneck = 64
    c.model.global_pooling = False
    c.model.action_encoding = "plane"  # "plane" (8x8x73 + from/to) or "embedding"
    c.model.latent_channels = 32
    c.model.field_head_hidden = 256
    c.model.afterstate = False  # feed the board after the own move (see networks)

    c.vq = ml_collections.ConfigDict()
    c.vq.num_codebooks = 2
    c.vq.num_codes = 64
    c.vq.code_dim = 256
    c.vq.beta = 0.25
    c.vq.decay = 0.99
    c.vq.epsilon = 1e-5
    c.vq.dead_threshold = 0.01  # EMA assignments per step below which a code is dead
    c.vq.restart_count = 1.0  # EMA count given to a restarted code
    c.vq.kmeans_iters = 0  # >0: k-means initialisation on the first batch

    c.optim = ml_collections.ConfigDict()
    c.optim.learning_rate = 3e-4
    c.optim.decay_rate = 0.9
    c.optim.decay_steps = 100_000
    c.optim.staircase = True
    c.optim.drops = ""  # "STEP:SCALE,...": extra learning-rate drops (see learner)
    c.optim.grad_clip = 0.0  # 0 disables global-norm clipping

    c.checkpoint_every = 10_000
    c.keep_checkpoints = 3
    c.log_every = 100
    c.eval_every = 10_000
    c.usage_window = 1_000  # steps over which "fraction of codes used" is counted
    c.tensorboard = True
    c.prefetch = 4  # batches prefetched by a background thread (0: none)
    # > 0: stop after this many seconds of budget_clock ("wall" or "process" CPU
    # seconds), counted across resumes (learners.common.training).
    c.max_train_seconds = 0.0
    c.budget_clock = "wall"

    c.data = ml_collections.ConfigDict()
    c.data.source = "pgn"  # "pgn": in-memory transitions parsed from PGN
    c.data.train_pgn = chess_corpus("train-00[0-3].pgn.xz")  # under the data root
    c.data.train_max_games = 0  # 0: all games
    c.data.valid_pgn = chess_corpus("valid-000.pgn.xz")
    c.data.valid_max_games = 500
    c.data.valid_max_samples = 16_384
    c.data.cache_dir = data_path("cache", "state_vqvae")  # "" disables the .npz cache
    return c


def _add_agent_set(c: ml_collections.ConfigDict, agent_num_blocks: int) -> None:
    """Turns ``c`` into the factorised model: agent set of 2 x 64 codes, env code_dim."""
    c.agent_vq = ml_collections.ConfigDict(c.vq.to_dict())
    c.agent_vq.num_codebooks = 2
    c.agent_vq.num_codes = 64
    c.model.agent_num_blocks = agent_num_blocks
    c.action_loss_weight = 1.0  # weight of the action cross entropy in the loss


def get_config(variant: str = "cpu_small") -> ml_collections.ConfigDict:
    c = _base()
    factorised = variant.endswith("_factorised")
    base_variant = variant.removesuffix("_factorised")
    if factorised and base_variant not in ("paper", "cpu_small"):
        raise ValueError(f"unknown state_vqvae config variant {variant!r}")
    if base_variant == "paper":
        pass
    elif base_variant == "paper_main_text":
        c.vq.num_codes = 128
        c.vq.code_dim = 64
    elif base_variant == "cpu_small":
        # Budget: ~1 h on a shared 2-core CPU (~1-1.5 steps/s at batch 128), so a
        # smaller batch and a higher learning rate than the paper's 3e-4.
        c.batch_size = 128
        c.optim.learning_rate = 1e-3
        c.num_steps = 6_000
        c.model.num_blocks = 6
        c.model.hidden = 64
        c.model.bottleneck = 32
        c.model.global_pooling = True
        c.model.latent_channels = 16
        c.model.field_head_hidden = 128
        c.model.afterstate = True
        c.vq.code_dim = 64
        c.checkpoint_every = 500
        c.log_every = 50
        c.eval_every = 1_000
        c.data.train_pgn = chess_corpus("train-00[23].pgn.xz")
        c.data.train_max_games = 25_000
        c.data.valid_max_games = 300
        c.data.valid_max_samples = 8_192
    else:
        raise ValueError(f"unknown state_vqvae config variant {variant!r}")
    if factorised:
        _add_agent_set(c, agent_num_blocks=c.model.num_blocks if base_variant == "paper" else 3)
    c.variant = variant
    return c
