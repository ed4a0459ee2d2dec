"""Trunk pre-training configs (representation + prediction + heads on single positions).

    python -m learners.trunk --config configs/trunk.py:cpu_6x64 --workdir DIR

PGN files: ``train-000..003``, ``valid-000`` and ``valid-fics-000`` of
``chess/`` under the data root (``configs/paths.py``, ``VQM_DATA_ROOT``).

The trunk is the ``TransitionModel``'s representation, prediction stack and
heads (``TransitionModel.evaluate_position``), trained on single positions of
human games: policy = the move played, value = the game's result for the side
to move. Its parameters have the transition model's names, so every planning
path can start from it (``learners.transition`` ``init_from``).

Variants:
  cpu_6x64   6 AlphaZero-style blocks of 64 channels (two 3x3 convolutions each,
             ~0.18 GFLOP per training sample), 1 bottleneck prediction block,
             batch 256, Adam with warm-up and cosine decay.
  tiny       2 blocks of 16 channels, for tests and smoke runs.
"""

from __future__ import annotations

import ml_collections

from configs.paths import chess_corpus


def _base() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.kind = "trunk"  # how model bundles tell a trunk run from a transition run
    c.seed = 0
    c.batch_size = 256
    c.num_steps = 100_000  # the cosine schedule's length; the budget may stop first
    c.model = ml_collections.ConfigDict(
        dict(
            hidden=64,
            bottleneck=32,
            repr_blocks=6,
            action_blocks=2,
            code_blocks=2,
            pred_blocks=1,
            head_hidden=128,
            num_codebooks=0,
            codebook_size=64,
            code_head="factorised",
            global_pooling=True,
            trunk_block="basic",
        )
    )
    c.loss = ml_collections.ConfigDict(dict(value_weight=0.5, label_smoothing=0.0))
    c.optim = ml_collections.ConfigDict(
        dict(
            peak_learning_rate=2e-3,
            warmup_steps=1_000,
            final_learning_rate_fraction=0.02,
            weight_decay=1e-4,
            grad_clip=1.0,
        )
    )
    # > 0: stop after this many seconds of budget_clock, counted across resumes.
    c.max_train_seconds = 0.0
    c.budget_clock = "process"  # CPU seconds of the learner process
    c.log_every = 100
    c.eval_every = 2_000
    c.checkpoint_every = 1_000
    c.keep_checkpoints = 3
    c.tensorboard = True
    c.prefetch = 8
    # Peak FLOP/s of the machine, for the logged utilisation (2 AVX2/FMA cores).
    c.peak_flops = 2.0e11
    c.log_flops = True  # count a train step's FLOPs once (one extra compile)
    c.data = ml_collections.ConfigDict(
        dict(
            # The corpus under the data root (configs/paths.py); "" skips a valid set.
            train_pgn=",".join(chess_corpus(f"train-00{i}.pgn.xz") for i in range(4)),
            valid_pgn=chess_corpus("valid-000.pgn.xz"),
            valid_fics_pgn=chess_corpus("valid-fics-000.pgn.xz"),
            valid_positions=8_192,
            valid_game_stride=10,
            shuffle_buffer=200_000,
        )
    )
    return c


def get_config(arg: str = "cpu_6x64") -> ml_collections.ConfigDict:
    c = _base()
    if arg == "cpu_6x64":
        return c
    if arg == "tiny":
        c.model.update(hidden=16, bottleneck=8, repr_blocks=2, head_hidden=16)
        c.batch_size = 32
        c.num_steps = 20
        c.optim.warmup_steps = 5
        c.log_every = c.eval_every = c.checkpoint_every = 10
        c.prefetch = 0
        c.tensorboard = False
        c.log_flops = False
        c.data.valid_positions = 256
        c.data.valid_game_stride = 1
        c.data.shuffle_buffer = 2_000
        return c
    raise ValueError(f"unknown trunk config {arg!r}; expected cpu_6x64 or tiny")
