"""Transition-model configs: ``<path>_<scale>`` for the four planning paths.

    python -m learners.transition --config configs/transition.py:vq_hybrid_cpu_small

Paths: vq_hybrid, vq_pure, muzero_two_player, muzero_single_player.
Scales:
  paper      the paper's sizes (20-block 1024-hidden / 256-bottleneck stacks, 30
             blocks for g', head hiddens 256, batch 2048; 200k steps for MuZero
             and VQHybrid, 400k for VQPure; ``muzero_*_paper600k`` is the 3x-compute
             control).
  cpu_small  sized for a 2-core CPU: a 64-channel state, 2-block g and g', a
             1-block f; every variant gets the same wall-clock budget.
  cpu_trunk  cpu_small's g and g' on the pre-trained trunk's representation,
             f and heads (``configs/trunk.py:cpu_6x64``: 6 basic blocks of 64
             channels), warm-started from ``pretrained/trunk_cpu_6x64``
             (``init_from``): every path starts from the same trunk and trains
             its dynamics with the same budget.
"""

from __future__ import annotations

import ml_collections

from configs.paths import data_path

PATHS = ("vq_hybrid", "vq_pure", "muzero_two_player", "muzero_single_player")
SCALES = ("cpu_small", "cpu_trunk", "paper")


TRUNK_RUN = "pretrained/trunk_cpu_6x64"
# Other root moves whose reward the loss trains towards 0 (loss.negative_moves).
NEGATIVE_MOVES = {"cpu_trunk": 8}


def _model(scale: str, path: str) -> ml_collections.ConfigDict:
    uses_codes = path.startswith("vq_")
    if scale == "cpu_trunk":
        from configs import trunk as trunk_configs

        m = trunk_configs.get_config("cpu_6x64").model.to_dict()
        m.pop("num_codebooks")
    elif scale == "paper":
        m = dict(
            hidden=1024,
            bottleneck=256,
            repr_blocks=1,
            action_blocks=20,
            code_blocks=30,
            pred_blocks=2,
            head_hidden=256,
        )
    else:
        m = dict(
            hidden=64,
            bottleneck=32,
            repr_blocks=1,
            action_blocks=2,
            code_blocks=2,
            pred_blocks=1,
            head_hidden=128,
        )
    m.update(
        # VQPure's latents carry the environment's 2 codebooks and the agent's 2
        # (the factorised state VQVAE, ``configs/state_vqvae.py:*_factorised``).
        num_codebooks=(4 if path == "vq_pure" else 2) if uses_codes else 0,
        codebook_size=64,
        code_head="factorised",
        global_pooling=True,
    )
    return ml_collections.ConfigDict(m)


def make(path: str, scale: str, steps: int | None = None) -> ml_collections.ConfigDict:
    if path not in PATHS:
        raise ValueError(f"unknown path {path!r}; expected one of {PATHS}")
    if scale not in SCALES:
        raise ValueError(f"unknown scale {scale!r}; expected one of {SCALES}")
    c = ml_collections.ConfigDict()
    c.path = path
    c.scale = scale
    c.seed = 0
    c.model = _model(scale, path)
    c.unroll_steps = 10  # M agent steps per window (the paper's 10)
    c.batch_size = 2048 if scale == "paper" else 64
    c.num_steps = steps or (
        (400_000 if path == "vq_pure" else 200_000) if scale == "paper" else 20_000
    )
    # > 0: stop once the run has trained this long, counted across resumes
    # (WORKDIR/budget.json): equal budgets make the variants comparable.
    c.max_train_seconds = 0.0
    # "wall": seconds of wall clock; "process": CPU seconds of the learner process
    # (fair between variants trained while the machine is shared).
    c.budget_clock = "wall"
    # A run dir (trunk or transition) to copy matching parameters from on a fresh start.
    c.init_from = TRUNK_RUN if scale == "cpu_trunk" else ""
    c.loss = ml_collections.ConfigDict(
        dict(
            value_weight=1.0,
            reward_weight=1.0,
            # > 0: the reward of this many other root moves (the policy's most
            # probable) is trained towards 0, so the reward head tells the mating
            # move from the rest of a position (learners/transition/losses.py).
            negative_moves=NEGATIVE_MOVES.get(scale, 0),
            negative_weight=1.0,
        )
    )
    c.optim = ml_collections.ConfigDict(
        dict(
            learning_rate=3e-4 if scale == "paper" else 1e-3,  # cpu_*: short budgets
            warmup_steps=100 if scale == "cpu_trunk" else 0,
            # cpu_trunk: the trunk's modules (``init_from``; of the heads only the
            # policy and value ones, the trunk never trains the reward head) stay
            # frozen while g and g' learn to drive its prediction stack and heads,
            # then fine-tune slowly
            # (training everything from the start, at up to 1.5e-4 during the warm-up,
            # cost the root policy 0.08-0.13 top-1 within 100 steps).
            pretrained_modules=(
                "repr_fields,repr_in,repr_norm,repr_stack,pred_stack,"
                "heads/policy_conv,heads/value_hidden,heads/value_out"
                if scale == "cpu_trunk"
                else ""
            ),
            freeze_pretrained_steps=300,
            pretrained_lr_scale=0.05,
            decay_steps=100_000,
            decay_rate=0.9,
            staircase=False,
            grad_clip=1.0,
        )
    )
    c.checkpoint_every = 5_000 if scale == "paper" else 500
    c.keep_checkpoints = 3
    c.tensorboard = True
    c.log_every = 100 if scale == "paper" else 50
    c.eval_every = 5_000 if scale == "paper" else 1_000
    c.eval_batches = 20
    view = "two" if path == "muzero_two_player" else "single"
    labelled = {"vq_hybrid": "labelled/", "vq_pure": "labelled_factorised/"}.get(path, "")
    c.data = ml_collections.ConfigDict(
        dict(
            # Globs of trajectory TFRecords under the data root (configs/paths.py):
            # beam_jobs.pgn_to_tfrecord's output; VQ paths need the code-labelled
            # copy written by pipeline.label_codes.
            train_records=data_path(
                "chess", view, f"{labelled}train", "trajectories-*.tfrecord.gz"
            ),
            valid_records=data_path(
                "chess", view, f"{labelled}validation", "trajectories-*.tfrecord.gz"
            ),
            valid_windows=2048,  # fixed validation windows (sampled once, seed 0)
            # Share of training windows that hold the game's last step (its terminal
            # reward); cpu_trunk oversamples game ends so the reward head sees mates.
            end_fraction=0.25 if scale == "cpu_trunk" else 0.0,
            # "": the globs of train_records are read together; "0.8,0.2": one
            # weight per glob, each glob its own endless stream (a fixed share of
            # mate examples beside the games, beam_jobs.readers.window_dataset).
            mix_weights="",
            shuffle_buffer=2048,
            prefetch=4,
        )
    )
    return c


def get_config(arg: str = "vq_hybrid_cpu_small") -> ml_collections.ConfigDict:
    if arg.endswith("_paper600k"):
        return make(arg[: -len("_paper600k")], "paper", steps=600_000)
    for scale in SCALES:
        if arg.endswith("_" + scale):
            return make(arg[: -len(scale) - 1], scale)
    raise ValueError(
        f"config {arg!r} must be <path>_<scale> ({', '.join(SCALES)}) or <path>_paper600k"
    )
