"""The chess stages, and the program (node graph) of those that are programs.

``STAGES`` is the one set of chess stage names, in order, shared by the program
graph (``pipeline.launch --stage``) and the chess track (``pipeline.run chess``,
``pipeline.chess_steps``): ``dataset`` (the Beam job, PGN -> trajectories), the
program stages, ``report`` (the model report) and ``suite`` (games of the
trained checkpoint). The program stages (``PROGRAM_STAGES``), in order:
``state_vqvae`` (replay server + feeders over the raw trajectories + the
state-VQVAE learner), ``labelling`` (the Beam job that adds the trained
encoder's codes to the trajectories; only for VQ planning paths),
``transition`` (its own replay server and feeders over the labelled records +
the transition learner), and a continuous ``evaluator`` watching the
transition learner's checkpoints. ``build_program(config, stages)`` keeps only
the named stages (their services included); ``config.placement`` names the Ray
resources a node needs or prefers (``NodeSpec.resources``, ``prefer_resources``).
"""

from __future__ import annotations

import dataclasses
import os

import ml_collections

from pipeline.program import JOB, SERVICE, NodeSpec, Program

STAGES = ("dataset", "state_vqvae", "labelling", "transition", "report", "suite", "evaluator")
PROGRAM_STAGES = ("state_vqvae", "labelling", "transition", "evaluator")


def _replay_nodes(
    prefix: str,
    config,
    records: str,
    window_length: int,
    after: tuple[str, ...],
    num_codebooks: int = 0,
) -> list[NodeSpec]:
    data = {
        "windows": {"length": window_length, "num_codebooks": num_codebooks},
        "replay": {
            "rate_limiter": {"min_size_to_sample": config.replay_min_size},
            "max_size": config.replay_max_size,
            "windows_per_item": config.windows_per_item,
            "item_format": config.replay_item_format,
        },
    }
    nodes = [
        NodeSpec(
            f"{prefix}_replay",
            "pipeline.nodes:replay_server_node",
            {
                "checkpoint_dir": os.path.join(config.workdir, prefix, "replay_ckpt"),
                "data": data,
                "checkpoint_every_s": config.replay_checkpoint_every_s,
            },
            role=SERVICE,
            after=after,
        )
    ]
    for i in range(config.num_feeders):
        nodes.append(
            NodeSpec(
                f"{prefix}_feeder_{i}",
                "pipeline.nodes:feeder_node",
                {
                    "records": records,
                    "replay": f"{prefix}_replay",
                    "worker_index": i,
                    "num_workers": config.num_feeders,
                    "data": data,
                    "max_items": config.feeder_max_items,
                },
                role=SERVICE,
                after=after,
            )
        )
    return nodes, data


def build_program(
    config: ml_collections.ConfigDict, stages: tuple[str, ...] = PROGRAM_STAGES
) -> Program:
    unknown = set(stages) - set(PROGRAM_STAGES)
    if unknown:
        raise ValueError(f"unknown stage(s) {sorted(unknown)}; expected some of {PROGRAM_STAGES}")
    nodes: list[NodeSpec] = []
    wd = config.workdir
    if "state_vqvae" in stages:
        replay, data = _replay_nodes("vqvae", config, config.train_records, 2, ())
        nodes += replay
        nodes.append(
            NodeSpec(
                "state_vqvae_learner",
                "pipeline.nodes:state_vqvae_learner_node",
                {
                    "workdir": os.path.join(wd, "state_vqvae"),
                    "replay": "vqvae_replay",
                    "variant": config.state_vqvae.variant,
                    "overrides": config.state_vqvae.overrides.to_dict(),
                    "data": data,
                    "valid_records": config.valid_records,
                    "num_steps": config.state_vqvae.num_steps,
                },
                role=JOB,
            )
        )
    after = ("state_vqvae_learner",) if "state_vqvae" in stages else ()
    from configs import transition as transition_configs

    tcfg = transition_configs.get_config(config.transition.config_name)
    num_codebooks = tcfg.model.num_codebooks
    labelled = os.path.join(wd, "labelled")
    records = config.transition.records
    if num_codebooks and not records:
        records = f"{labelled}/train/trajectories-*.tfrecord.gz"
    if "labelling" in stages and num_codebooks:
        checkpoint = (
            os.path.join(wd, "state_vqvae")
            if "state_vqvae" in stages
            else config.labelling.checkpoint
        )
        nodes.append(
            NodeSpec(
                "code_labeller",
                "pipeline.nodes:code_labelling_node",
                {
                    "checkpoint": checkpoint,
                    "records": [config.train_records, config.valid_records],
                    "output_dir": labelled,
                    "beam_args": list(config.labelling.beam_args),
                },
                role=JOB,
                after=after,
            )
        )
        after = ("code_labeller",)
    if "transition" in stages:
        replay, data = _replay_nodes(
            "transition",
            config,
            records or config.train_records,
            config.transition.unroll_steps,
            after,
            num_codebooks,
        )
        nodes += replay
        nodes.append(
            NodeSpec(
                "transition_learner",
                "pipeline.nodes:transition_learner_node",
                {
                    "workdir": os.path.join(wd, "transition"),
                    "replay": "transition_replay",
                    "config_name": config.transition.config_name,
                    "overrides": config.transition.overrides.to_dict(),
                    "data": data,
                    "num_steps": config.transition.num_steps,
                },
                role=JOB,
                after=after,
            )
        )
    if "evaluator" in stages:
        nodes.append(
            NodeSpec(
                "evaluator",
                "evaluators.continuous:continuous_evaluator_node",
                {
                    "checkpoint_dir": os.path.join(wd, "transition", "checkpoints"),
                    "logdir": os.path.join(wd, "eval"),
                    "agent_template": config.evaluator.agent_template,
                    "opponents": list(config.evaluator.opponents),
                    "games_per_opponent": config.evaluator.games_per_opponent,
                    "max_plies": config.evaluator.max_plies,
                    "poll_s": config.evaluator.poll_s,
                    "report_records": (
                        f"{labelled}/validation/trajectories-*.tfrecord.gz"
                        if num_codebooks
                        else config.valid_records
                    ),
                    "report_windows": config.evaluator.report_windows,
                },
                role=SERVICE,
            )
        )
    return Program(config.name, tuple(_placed(nodes, config, stages)), wd)


_PLACEMENT_KEYS = ("resources", "prefer_resources")


def _placed(nodes: list[NodeSpec], config, stages: tuple[str, ...]) -> list[NodeSpec]:
    """``nodes`` with the Ray placement of ``config.placement``.

    ``config.placement``: node name -> {"resources": {NAME: amount},
    "prefer_resources": {NAME: amount}} (see ``NodeSpec``); a name of a node of
    a stage not run here is skipped, one of no stage is an error.
    """
    placement = config.placement.to_dict()
    names = {n.name for n in nodes}
    if set(placement) - names and stages != PROGRAM_STAGES:
        names |= {n.name for n in build_program(config, PROGRAM_STAGES).nodes}
    unknown = sorted(set(placement) - names)
    if unknown:
        raise ValueError(f"placement names unknown node(s) {unknown}; nodes: {sorted(names)}")
    placed = []
    for node in nodes:
        fields = placement.get(node.name, {})
        bad = sorted(set(fields) - set(_PLACEMENT_KEYS))
        if bad:
            raise ValueError(
                f"placement.{node.name}: unknown key(s) {bad}; expected {_PLACEMENT_KEYS}"
            )
        placed.append(dataclasses.replace(node, **fields))
    return placed
