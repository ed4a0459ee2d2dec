"""One chaos run: a program under a launcher while a ``Killer`` SIGKILLs its nodes.

``run_chaos`` gives every node ``kills`` more restarts (so the kills alone never
use them up), runs the program with the local or Ray launcher while the
``Monitor`` watches the learners and the ``Killer`` kills, then checks:

* the run finished: the launcher returned with every job done, and all
  ``kills`` kills were made (every node kind at least once when ``kills`` is at
  least the number of kinds);
* each learner ended at its target step, its final checkpoint restores, and no
  kill lost more learner steps (steps reached at the kill minus the checkpoint
  the restart resumed from) than its checkpoint interval, plus, when the kill
  came while a checkpoint was being written (Orbax saves in the background),
  the steps since that checkpoint's step;
* each evaluator lost no game that was finished before one of its kills, and
  played none twice;
* after each replay-server kill made while the learners stepped, they stepped
  again within the goal ``2 x restored_s + client_timeout_s`` (``restored_s``:
  kill -> table restored and published; reported, not required for ``ok``).

The summary (also ``OUT/summary.json``) holds the kills, these checks, and
``ok``. Times are seconds.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import time
from collections import Counter

from pipeline.chaos.killer import Killer
from pipeline.chaos.observers import observer_for
from pipeline.chaos.progress import Monitor
from pipeline.launchers import make_launcher
from pipeline.program import JOB, FileRegistry, Program

log = logging.getLogger(__name__)


def with_restarts(program: Program, extra: int) -> Program:
    """``program`` with ``extra`` more restarts for every node."""
    nodes = tuple(
        dataclasses.replace(n, max_restarts=n.max_restarts + extra) for n in program.nodes
    )
    return Program(program.name, nodes, program.workdir)


def _registry(launcher):
    if isinstance(launcher.registry, FileRegistry):
        return launcher.registry
    from pipeline.launchers.ray_launcher import _RayRegistry

    return _RayRegistry(launcher.registry)


def _check_fresh(nodes: dict) -> None:
    for name, (kind, observer, kwargs) in nodes.items():
        if kind != "learner":
            continue
        at, target = observer.checkpoint(kwargs), observer.target(kwargs)
        if at is not None and at >= target:
            raise ValueError(
                f"learner {name} is already at step {at} of {target} ({kwargs.get('workdir')}); "
                "a chaos run needs a learner with steps to go: use a fresh workdir"
            )


def run_chaos(
    program: Program,
    launcher: str = "local",
    kills: int = 10,
    seed: int = 0,
    out_dir: str | None = None,
    launcher_kwargs: dict | None = None,
    min_gap_s: float = 1.0,
    max_gap_s: float = 4.0,
    recover_timeout_s: float = 300.0,
) -> dict:
    """Runs ``program`` under ``kills`` SIGKILLs; returns the summary (module docstring)."""
    if kills < 0:
        raise ValueError(f"--kills must be >= 0, got {kills}")
    out_dir = out_dir or os.path.join(program.workdir, f"chaos_{launcher}_seed{seed}")
    program = with_restarts(program, kills)
    nodes = {}
    for spec in program.nodes:
        observer = observer_for(spec)
        nodes[spec.name] = (observer.kind, observer, dict(spec.kwargs))
    _check_fresh(nodes)
    kwargs = dict(launcher_kwargs or {})
    if launcher == "ray" and not kwargs.get("address") and not kwargs.get("num_cpus"):
        # a local Ray instance with a slot for every node (they mostly wait)
        kwargs["num_cpus"] = max(os.cpu_count() or 1, int(sum(n.num_cpus for n in program.nodes)))
    runner = make_launcher(program, launcher, **kwargs)
    learners = {n: (o, kw) for n, (kind, o, kw) in nodes.items() if kind == "learner"}
    monitor = Monitor(learners)
    killer = Killer(
        runner,
        _registry(runner),
        nodes,
        monitor,
        kills,
        seed,
        min_gap_s=min_gap_s,
        max_gap_s=max_gap_s,
        recover_timeout_s=recover_timeout_s,
    )
    began = time.time()
    status, error = None, None
    monitor.start()
    killer.start()
    try:
        status = runner.run()
    except Exception as e:  # noqa: BLE001 - a run that did not finish is a result
        log.exception("chaos run did not finish")
        error = repr(e)
    finally:
        killer.stop()
        monitor.stop()
    monitor.poll()
    summary = summarize(program, launcher, seed, kills, nodes, killer, status, error)
    summary["elapsed_s"] = round(time.time() - began, 1)
    summary["out_dir"] = os.path.abspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)
    return summary


def summarize(program, launcher, seed, kills, nodes, killer, status, error) -> dict:
    """The checks of the module docstring over a finished (or failed) run."""
    failures = []
    jobs = [n.name for n in program.nodes if n.role == JOB]
    finished = status is not None and all(status[j]["status"] == "done" for j in jobs)
    if not finished:
        failures.append(f"the stage did not finish: {error or status}")
    if killer.error is not None:
        failures.append(f"the killer failed: {killer.error!r}")
    records = killer.records
    if len(records) < kills:
        failures.append(f"only {len(records)} of {kills} kills before the stage finished")
    kinds = sorted({kind for kind, _, _ in nodes.values()})
    killed_kinds = Counter(r["kind"] for r in records)
    if kills >= len(kinds) and set(killed_kinds) != set(kinds):
        failures.append(f"kinds never killed: {sorted(set(kinds) - set(killed_kinds))}")

    learners = {}
    for name, (kind, observer, kwargs) in nodes.items():
        if kind != "learner":
            continue
        target, interval = observer.target(kwargs), observer.interval(kwargs)
        entry = {"target": target, "final_step": observer.checkpoint(kwargs)}
        entry["checkpoint_interval"] = interval
        try:
            entry["restored_step"] = observer.restores(kwargs)
        except Exception as e:  # noqa: BLE001 - reported
            entry["restored_step"] = None
            entry["restore_error"] = repr(e)
        kills_of = [r for r in records if r["node"] == name and "lost_steps" in r]
        entry["kills"] = len(kills_of)
        entry["lost_steps_max"] = max((r["lost_steps"] for r in kills_of), default=0)
        entry["kills_losing_a_save_in_flight"] = sum("saving" in r for r in kills_of)
        entry["lost_beyond_allowed"] = [
            r["index"] for r in kills_of if r["lost_steps"] > r["allowed_lost_steps"]
        ]
        entry["ok"] = (
            entry["final_step"] == target
            and entry["restored_step"] == target
            and not entry["lost_beyond_allowed"]
        )
        if not entry["ok"]:
            failures.append(f"learner {name}: {entry}")
        learners[name] = entry

    evaluators = {}
    for name, (kind, observer, kwargs) in nodes.items():
        if kind != "evaluator":
            continue
        games = observer.finished(kwargs)
        before = killer.snapshots.get(name, set())
        entry = {
            "finished_games": len(set(games)),
            "games_finished_before_kills": len(before),
            "lost_games": sorted(before - set(games)),
            "replayed_games": sorted(g for g, c in Counter(games).items() if c > 1),
        }
        entry["ok"] = not entry["lost_games"] and not entry["replayed_games"]
        if not entry["ok"]:
            failures.append(f"evaluator {name}: {entry}")
        evaluators[name] = entry

    recoveries = []
    for r in records:
        if r["kind"] != "replay":
            continue
        rec = {
            k: r.get(k)
            for k in (
                "node",
                "at_s",
                "back_s",
                "restored_s",
                "restore_s",
                "restored_items",
                "client_timeout_s",
                "learners_stepping",
                "learners_resumed_s",
                "learners_stall_s",
            )
        }
        measurable = r.get("learners_stepping") and rec["restored_s"] is not None
        if measurable and rec["learners_resumed_s"] is not None:
            rec["goal_s"] = round(2 * rec["restored_s"] + rec["client_timeout_s"], 3)
            rec["within_goal"] = rec["learners_resumed_s"] <= rec["goal_s"]
        recoveries.append(rec)
    measured = [r for r in recoveries if "within_goal" in r]
    within_goal = all(r["within_goal"] for r in measured) if measured else None
    return {
        "program": program.name,
        "launcher": launcher,
        "seed": seed,
        "kills_requested": kills,
        "kills_done": len(records),
        "kills_by_kind": dict(sorted(killed_kinds.items())),
        "node_kinds": {n: kind for n, (kind, _, _) in nodes.items()},
        "finished": finished,
        "status": status,
        "learners": learners,
        "evaluators": evaluators,
        "replay_recovery": recoveries,
        "replay_recovery_max_s": max((r["learners_resumed_s"] for r in measured), default=None),
        "replay_recovery_within_goal": within_goal,
        "kills": records,
        "failures": failures,
        "ok": not failures,
    }
