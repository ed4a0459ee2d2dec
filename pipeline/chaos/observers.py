"""What the chaos runner can see of each node: its kind and how to read its progress.

An ``Observer`` belongs to a node target (``module:function``). Its ``kind``
(replay, feeder, learner, evaluator, job, service) decides how kills are spread
(every kind at least once) and what is checked after the run; its functions
take the node's kwargs:

* learner: ``progress`` (latest step reached, or None), ``checkpoint`` (latest
  complete checkpoint step, or None), ``target`` (steps the stage trains to),
  ``interval`` (steps between checkpoints), ``restores`` (loads the final
  checkpoint, returns its step; raises when it does not load), optionally
  ``saving`` (the step of a checkpoint still being written, or None: a kill
  loses it, so that kill may lose the steps since the one before);
* evaluator: ``finished`` (ids of the finished games, in file order; an id
  twice is a game played twice);
* replay: ``client_timeout_s`` (seconds its clients wait on a lost server
  before they look it up again).

Observers of the chess nodes are built in (``BUILT_IN``); a module of other
node functions may define ``CHAOS_OBSERVERS = {"function": Observer(...)}``.
Nodes without one are of kind "job" or "service" (their role).
"""

from __future__ import annotations

import dataclasses
import glob
import importlib
import json
import os
from collections.abc import Callable

from pipeline.program import JOB, NodeSpec

KINDS = ("replay", "feeder", "learner", "evaluator", "job", "service")
Kwargs = dict


@dataclasses.dataclass(frozen=True)
class Observer:
    """The kind of a node and its readers (see the module docstring)."""

    kind: str
    progress: Callable[[Kwargs], int | None] | None = None
    checkpoint: Callable[[Kwargs], int | None] | None = None
    target: Callable[[Kwargs], int] | None = None
    interval: Callable[[Kwargs], int] | None = None
    restores: Callable[[Kwargs], int] | None = None
    saving: Callable[[Kwargs], int | None] | None = None
    finished: Callable[[Kwargs], list[str]] | None = None
    client_timeout_s: Callable[[Kwargs], float] | None = None

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"observer kind {self.kind!r} is not one of {KINDS}")
        needs = {
            "learner": ("progress", "checkpoint", "target", "interval", "restores"),
            "evaluator": ("finished",),
            "replay": ("client_timeout_s",),
        }.get(self.kind, ())
        missing = [n for n in needs if getattr(self, n) is None]
        if missing:
            raise ValueError(f"a {self.kind} observer needs {missing}")


def observer_for(spec: NodeSpec) -> Observer:
    """The node's observer: built in, its module's ``CHAOS_OBSERVERS``, or its role."""
    if spec.target in BUILT_IN:
        return BUILT_IN[spec.target]
    module_name, _, fn_name = spec.target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise ValueError(f"node {spec.name!r}: cannot import {module_name!r}: {e}") from e
    found = getattr(module, "CHAOS_OBSERVERS", {}).get(fn_name)
    return found or Observer("job" if spec.role == JOB else "service")


# ---------------------------------------------------------------- chess nodes


def last_jsonl_step(path: str) -> int | None:
    """``step`` of the last complete line of a JSON-lines file (None: no such line)."""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 65536))
            lines = f.read().split(b"\n")[:-1]  # the part after the last newline may be torn
    except FileNotFoundError:
        return None
    for line in reversed(lines):
        try:
            return int(json.loads(line)["step"])
        except (ValueError, KeyError, TypeError):
            continue
    return None


def orbax_steps(directory: str) -> list[int]:
    """Complete Orbax checkpoint steps in ``directory`` (temporary folders skipped)."""
    if not os.path.isdir(directory):
        return []
    return sorted(int(d) for d in os.listdir(directory) if d.isdigit())


def orbax_saving(directory: str) -> int | None:
    """The largest step Orbax is still writing (a ``STEP.orbax-checkpoint-tmp-*`` folder)."""
    if not os.path.isdir(directory):
        return None
    steps = [d.partition(".orbax-checkpoint-tmp-") for d in os.listdir(directory)]
    return max((int(head) for head, sep, _ in steps if sep and head.isdigit()), default=None)


def restore_orbax(directory: str) -> int:
    """Restores the latest checkpoint of ``directory`` as saved; returns its step."""
    import orbax.checkpoint as ocp

    steps = orbax_steps(directory)
    if not steps:
        raise FileNotFoundError(f"no checkpoint in {directory}")
    manager = ocp.CheckpointManager(os.path.abspath(directory))
    try:
        state = manager.restore(steps[-1], args=ocp.args.StandardRestore())
    finally:
        manager.close()
    saved = int(state["step"])
    if saved != steps[-1]:
        raise ValueError(f"{directory}/{steps[-1]} holds step {saved}")
    return saved


def _learner_config(target: str, kw: Kwargs):
    from pipeline.nodes import _flatten

    if target.endswith("transition_learner_node"):
        from configs import transition

        config = transition.get_config(kw.get("config_name", "muzero_single_player_cpu_small"))
    else:
        from configs import state_vqvae

        config = state_vqvae.get_config(kw.get("variant", "cpu_small"))
    if kw.get("overrides"):
        config.update_from_flattened_dict(_flatten(kw["overrides"]))
    return config


def _learner(target: str) -> Observer:
    def target_steps(kw):
        steps = kw.get("num_steps")
        return int(steps if steps is not None else _learner_config(target, kw).num_steps)

    return Observer(
        "learner",
        progress=lambda kw: last_jsonl_step(os.path.join(kw["workdir"], "metrics.jsonl")),
        checkpoint=lambda kw: (orbax_steps(os.path.join(kw["workdir"], "checkpoints")) or [None])[
            -1
        ],
        target=target_steps,
        interval=lambda kw: int(_learner_config(target, kw).checkpoint_every),
        restores=lambda kw: restore_orbax(os.path.join(kw["workdir"], "checkpoints")),
        saving=lambda kw: orbax_saving(os.path.join(kw["workdir"], "checkpoints")),
    )


def suite_games(logdir: str) -> list[str]:
    """Ids ``step_N/PAIRING/INDEX`` of the games in ``LOGDIR/suites/*/games.jsonl``."""
    ids = []
    for path in sorted(glob.glob(os.path.join(logdir, "suites", "*", "games.jsonl"))):
        suite = os.path.basename(os.path.dirname(path))
        with open(path, encoding="utf-8") as f:
            for line in f:
                try:
                    rec = json.loads(line)
                    ids.append(f"{suite}/{rec['pairing']}/{rec['index']}")
                except (ValueError, KeyError, TypeError):
                    continue  # a torn last line: an unfinished write
    return ids


def _replay_client_timeout_s(kw: Kwargs) -> float:
    """The learners' wait before they check the server (``ReverbBatchIterator``) plus
    one ``ServerInfo`` probe (5 s)."""
    from pipeline.nodes import data_config

    replay = data_config(kw.get("data")).replay
    return min(replay.get("wait_log_s", 10.0), replay.get("sample_timeout_s", 30.0)) + 5.0


BUILT_IN = {
    "pipeline.nodes:replay_server_node": Observer(
        "replay", client_timeout_s=_replay_client_timeout_s
    ),
    "pipeline.nodes:feeder_node": Observer("feeder"),
    "pipeline.nodes:transition_learner_node": _learner("transition_learner_node"),
    "pipeline.nodes:state_vqvae_learner_node": _learner("state_vqvae_learner_node"),
    "evaluators.continuous:continuous_evaluator_node": Observer(
        "evaluator", finished=lambda kw: suite_games(kw["logdir"])
    ),
}
