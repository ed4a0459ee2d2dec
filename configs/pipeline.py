"""Program configs for ``python -m pipeline.launch --config configs/pipeline.py:NAME``.

NAME: ``cpu_trunk`` (this 2-core machine, minutes per stage; the VQHybrid path
trained from the pre-trained trunk, ``pretrained/transition_vq_hybrid_cpu_trunk``),
``cpu_small`` (the same with the small first-generation transition model) or
``paper`` (the paper's configs; point ``train_records`` at a dataset of the whole
corpus).
Records come from ``beam_jobs.pgn_to_tfrecord`` (single-player view).
"""

from __future__ import annotations

import ml_collections

from configs.paths import data_path

NAMES = ("cpu_trunk", "cpu_small", "paper")


def get_config(arg: str = "cpu_trunk") -> ml_collections.ConfigDict:
    if arg not in NAMES:
        raise ValueError(f"unknown pipeline config {arg!r}; expected one of {', '.join(NAMES)}")
    small = arg != "paper"
    c = ml_collections.ConfigDict()
    c.name = f"vqm_chess_{arg}"
    c.workdir = f"runs/pipeline_{arg}"
    # Single-view datasets under the data root (configs/paths.py).
    c.train_records = data_path("chess", "single", "train", "trajectories-*.tfrecord.gz")
    c.valid_records = data_path("chess", "single", "validation", "trajectories-*.tfrecord.gz")
    c.num_feeders = 2 if small else 8
    c.feeder_max_items = None  # an int: each feeder inserts that many items, then idles
    c.replay_min_size = 1_000 if small else 50_000
    c.replay_max_size = 50_000 if small else 2_000_000
    c.replay_checkpoint_every_s = 120.0
    c.windows_per_item = 32  # windows per Reverb item (batch sizes must be multiples)
    c.replay_item_format = "columns"  # or "raw": ~3-4x the memory, cheaper sampling
    # Ray placement per node name: {"resources": {NAME: n}} runs it only on Ray nodes
    # started with `ray start --resources '{"NAME": n}'`; "prefer_resources" starts it
    # there and lets a restart after that node is lost go anywhere (NodeSpec)
    c.placement = ml_collections.ConfigDict({})
    c.state_vqvae = ml_collections.ConfigDict(
        dict(
            variant="cpu_small" if small else "paper",
            num_steps=None,
            overrides=ml_collections.ConfigDict({}),
        )
    )
    c.labelling = ml_collections.ConfigDict(
        dict(
            # used when the state_vqvae stage is not part of the run
            checkpoint="pretrained/state_vqvae_cpu_small" if small else "runs/state_vqvae_paper",
            beam_args=[],
        )
    )
    c.transition = ml_collections.ConfigDict(
        dict(
            config_name=f"vq_hybrid_{arg}",
            records="",  # "": the labelled records (VQ paths) or train_records
            unroll_steps=10,
            num_steps=None,
            overrides=ml_collections.ConfigDict({}),
        )
    )
    c.evaluator = ml_collections.ConfigDict(
        dict(
            agent_template="imitation,checkpoint={checkpoint}",
            opponents=["stockfish:0", "random"],
            games_per_opponent=2 if small else 20,
            max_plies=300,
            poll_s=60.0,
            report_windows=256 if small else 4096,  # model report on validation windows
        )
    )
    return c
