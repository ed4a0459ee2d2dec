"""The 3-D maze track in one config: every stage's config spec and overrides,
the episode split and the folder layout under one workdir.

    python -m pipeline.maze_track --config configs/maze_track.py:cpu_small --workdir W \
        [--stages collect,dataset,frame,codes,state,prior,baselines,mbre] [--dry_run] \
        [--set STAGE.FIELD=VALUE ...]

Variants:

* ``cpu_small``: every stage at its ``cpu_small`` config (A2C collection of
  3,000 episodes of 128 steps from 8 env seeds, frame VQVAE, state VQVAE and
  prior, the three baselines, MBRE with k = 16 on 8 test episodes). Hours on
  the 2-core machine; see each stage config for its sizing.
* ``paper``: every stage at its ``paper`` config (32 env seeds, 10M env steps).
* ``tiny``: for tests of the driver end to end: 16x16 frames, 16-step episodes
  from 3 env seeds (6 episodes), a few steps of every learner, k = 2. It checks
  that the stages fit together, nothing more.

Fields:

* ``episodes_dir``: an existing directory of episode npz files
  (``envs.maze.episode_files``) to use instead of collecting; ``""``: the
  ``collect`` stage writes ``WORKDIR/episodes``.
* ``test_seeds``: env seeds of the test split; episodes of every other seed are
  train. Learners train on the train split, MBRE evaluates on the test split
  and the TFRecords get the same split (``--test_seeds``).
* ``link``: how split folders hold the episodes: ``symlink`` (relative links),
  ``hardlink`` or ``copy``; a failing kind falls back to the next one.
* One block per stage config: ``config`` is a ``FILE.py:VARIANT`` spec
  (``configs.loading.load_config``) and ``overrides`` are ``key=value`` strings
  (``configs.loading.apply_overrides``, JSON values) applied to it.
  ``collect`` (``configs/maze_a2c.py``), ``frame`` (``configs/frame_vqvae.py``),
  ``maze_vq`` (``configs/maze_vq.py``, shared by the ``state`` and ``prior``
  stages, so both see the same ``data`` block), ``baselines``
  (``configs/maze_baselines.py``; ``{model}`` in the spec is replaced by each
  of ``models``; ``overrides`` apply to all models, ``model_overrides.MODEL``
  to one) and ``mbre`` (``configs/mbre.py``; the driver sets ``episodes`` to the
  test split and ``samplers`` from ``mbre.models`` before the overrides).
* ``dataset.num_shards``: TFRecord files per split.
* ``mbre.models``: ``maze_vq`` (the state VQVAE + prior of this workdir), a
  baseline name (``lstm``, ``geco25``, ``geco33``: its run in this workdir) or
  any other sampler spec string (``repeat_last``, ...), passed as is.

Layout under WORKDIR (``pipeline.maze_track.layout``): ``a2c/`` (agent
checkpoints), ``episodes/``, ``episodes_split/{train,test}/``, ``records/``,
``frame_vqvae/``, ``codes/``, ``maze_vq/{state,prior}/``,
``baselines/{lstm,geco25,geco33}/``, ``mbre/``, ``logs/STAGE.log``.
"""

from __future__ import annotations

import ml_collections

VARIANTS = ("cpu_small", "paper", "tiny")
BASELINES = ("lstm", "geco25", "geco33")


def _block(spec: str, overrides=()) -> ml_collections.ConfigDict:
    return ml_collections.ConfigDict({"config": spec, "overrides": tuple(overrides)})


def _base(scale: str) -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.episodes_dir = ""  # existing episodes (skips collection); "": WORKDIR/episodes
    c.test_seeds = (7,)  # cpu_small collects from env seeds 0..7
    c.link = "symlink"  # symlink | hardlink | copy

    c.collect = _block(f"configs/maze_a2c.py:{scale}")
    c.dataset = ml_collections.ConfigDict({"num_shards": 4})
    c.frame = _block(f"configs/frame_vqvae.py:{scale}")
    c.maze_vq = _block(f"configs/maze_vq.py:{scale}")
    c.baselines = _block(f"configs/maze_baselines.py:{{model}}_{scale}")
    c.baselines.models = BASELINES
    c.baselines.model_overrides = ml_collections.ConfigDict({m: () for m in BASELINES})
    c.mbre = _block(f"configs/mbre.py:{scale}")
    c.mbre.models = ("repeat_last", "maze_vq") + BASELINES
    return c


def _tiny(c: ml_collections.ConfigDict) -> None:
    """16x16 frames (8x8 code grids), 16-step episodes from env seeds 0-2 (2 each)."""
    c.test_seeds = (2,)
    c.collect.overrides = (
        "env.image_size=16",
        "env.episode_steps=16",
        "num_envs=3",
        "unroll_length=8",
        "total_env_steps=96",  # 4 updates; every env plays 2 episodes
        "model.mlp_hidden=32",
        "log_every=1",
        "tensorboard=false",
    )
    c.dataset.num_shards = 1
    learner = ("checkpoint_every=2", "log_every=2", "eval_every=2", "tensorboard=false")
    c.frame.overrides = learner + (
        "num_steps=2",
        "batch_size=4",
        "valid_batch_size=4",
        "prefetch=2",
        "usage_window=4",
        "model.frame_size=16",
        "model.num_downsamples=1",
        "model.hidden=16",
        "model.num_res_blocks=1",
        "model.res_bottleneck=8",
        "vq.num_codes=32",
        "vq.code_dim=8",
        "data.max_frames=0",
        "data.valid_max_frames=16",
    )
    vq = ["data.grid_size=8", "data.num_frame_codes=32", "data.seq_len=4"]
    for block in ("state", "prior"):
        vq += [f"{block}.{o}" for o in learner]
        vq += [f"{block}.num_steps=2", f"{block}.batch_size=4", f"{block}.valid_batch_size=4"]
        vq += [f"{block}.prefetch=2"]
    vq += ["state.usage_window=4", "state.vq.num_codebooks=4", "state.vq.num_codes=16"]
    vq += ["state.vq.code_dim=8", "state.model.embed_dim=8", "state.model.hidden=16"]
    vq += ["state.model.num_res_blocks=1", "state.model.res_bottleneck=8"]
    vq += ["state.model.num_downsamples=1", "state.model.torso_dim=32"]
    vq += ["state.model.lstm_hidden=32", "prior.model.d_model=32", "prior.model.num_layers=1"]
    vq += ["prior.model.num_heads=2", "prior.model.mlp_dim=64", "prior.model.head_hidden=16"]
    vq += ["prior.num_samples=2", "prior.prefix_steps=2"]
    c.maze_vq.overrides = tuple(vq)
    c.baselines.overrides = learner + (
        "num_steps=2",
        "batch_size=4",
        "valid_batch_size=4",
        "window_length=4",
        "prefetch=0",
        "model.frame_size=16",
        "model.num_downsamples=1",
        "model.hidden=8",
        "model.num_res_blocks=1",
        "model.res_bottleneck=4",
        "model.grid_channels=4",
        "model.embed_dim=32",
        "model.lstm_size=32",
        "model.latent_dim=4",
        "model.dist_hidden=32",
        "eval.prefix_frames=2",
        "data.max_episodes=0",
        "data.valid_max_windows=4",
    )
    c.mbre.overrides = (
        "t0=4",
        "t_max=16",
        "k=2",
        "max_episodes=2",
        "sample_chunk=2",
        "rollout_samples=1",
        "rollout_every=4",
    )


def get_config(variant: str = "cpu_small") -> ml_collections.ConfigDict:
    if variant not in VARIANTS:
        raise ValueError(f"unknown maze_track config variant {variant!r} (known: {VARIANTS})")
    c = _base("paper" if variant == "paper" else "cpu_small")
    if variant == "paper":
        c.test_seeds = (28, 29, 30, 31)  # paper collects from env seeds 0..31
        c.dataset.num_shards = 32
    elif variant == "tiny":
        _tiny(c)
    c.variant = variant
    return c
