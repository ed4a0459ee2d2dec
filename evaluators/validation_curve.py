"""Validation accuracy against training time: the model report at every kept checkpoint.

    python -m evaluators.validation_curve \\
        --run vq_hybrid=runs/vq_hybrid --records 'vq_hybrid=eval/labelled/*.tfrecord.gz' \\
        --run muzero_two_player=runs/mz2p --records 'muzero_two_player=eval/two/*.tfrecord.gz' \\
        --out DIR [--windows 4096] [--seed 0] [--goal 0.5] [--anchor maia=0.51]

For each run (a transition learner workdir, or any folder laid out like one:
``config.json``, ``checkpoints/<step>/``, optionally ``budget.json`` and
``metrics.jsonl``), every checkpoint is scored by ``evaluators.model_report`` on the
same windows: the first ``--windows`` windows of the run's ``--records`` (one per
trajectory, drawn once with ``--seed`` and kept in memory), so points of one run
differ only by the checkpoint.

Training seconds of a checkpoint come from ``budget.json`` (the learner's budget
clock, e.g. CPU seconds, counted across resumes). A step the budget file does not
name is placed by linear interpolation in steps between the recorded points
(step 0 at 0 s) and flagged ``interpolated``; a run without ``budget.json`` uses
the seconds ``evaluators.training_curves`` reads from ``metrics.jsonl`` (logged
budget seconds, else wall seconds of training steps integrated from step rates).

Writes ``DIR/curves.json`` ({run: {clock, points: [{step, seconds, interpolated,
root: {...}}]}}), ``DIR/validation_top1.png`` (root top-1 and top-5 among legal
moves against training seconds; hollow markers where the seconds are interpolated;
the ``--goal`` and ``--anchor`` lines on the top-1 panel) and each checkpoint's report under ``DIR/reports/<run>/<step>.json``.
Reports already there are reused when they were scored on the same records, seed
and window count, so rerunning while training goes on scores only the new checkpoints.
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

from actors.agents.model_bundle import ModelBundle
from evaluators import model_report, training_curves
from runstore import runs
from runstore.checkpoints import write_json

PLOTTED = (("policy_top1_legal", "root top-1 (legal)"), ("policy_top5_legal", "root top-5 (legal)"))


def checkpoint_steps(workdir: str) -> list[int]:
    """Steps of the finished checkpoints in ``workdir/checkpoints`` (ascending)."""
    if not os.path.isdir(os.path.join(workdir, "checkpoints")):
        raise FileNotFoundError(f"--run {workdir!r}: no checkpoints/ folder")
    steps = runs.checkpoint_steps(workdir)
    if not steps:
        raise FileNotFoundError(f"--run {workdir!r}: checkpoints/ holds no step folders")
    return steps


def training_seconds(workdir: str, steps: list[int]) -> tuple[str, list[tuple[float, bool]]]:
    """(clock, [(seconds, interpolated)] per step) of a run (see the module docstring)."""
    budget_path = os.path.join(workdir, "budget.json")
    if os.path.exists(budget_path):
        with open(budget_path) as f:
            budget = json.load(f)
        recorded = {int(s): float(v) for s, v in budget.get("seconds_by_step", {}).items()}
        known = sorted({0: 0.0, **recorded}.items())
        xs, ys = [k for k, _ in known], [v for _, v in known]
        if len(xs) < 2:
            raise ValueError(f"{budget_path!r} records no step to place checkpoints by")
        out = []
        for s in steps:
            if s in recorded:
                out.append((recorded[s], False))
            elif s > xs[-1]:
                raise ValueError(
                    f"{budget_path!r} ends at step {xs[-1]}, before checkpoint {s}: "
                    "cannot place it in training time"
                )
            else:
                out.append((float(np.interp(s, xs, ys)), True))
        return f"budget ({budget.get('clock', '?')})", out
    clock, by_step = training_curves.seconds_at_steps(training_curves.read_metrics(workdir))
    if not by_step:
        raise ValueError(f"--run {workdir!r}: neither budget.json nor step rates in metrics.jsonl")
    return clock, [(training_curves.seconds_at(by_step, s), False) for s in steps]


def score_run(
    name: str,
    workdir: str,
    records: str,
    out_dir: str,
    num_windows: int,
    seed: int,
    batch_size: int = 256,
) -> dict:
    """{clock, points} of one run; each checkpoint's report cached in out_dir/reports."""
    steps = checkpoint_steps(workdir)
    clock, seconds = training_seconds(workdir, steps)
    report_dir = os.path.join(out_dir, "reports", name)
    windows = None
    points = []
    for step, (secs, interpolated) in zip(steps, seconds, strict=True):
        cached = os.path.join(report_dir, f"{step}.json")
        report = None
        if os.path.exists(cached):
            with open(cached) as f:
                report = json.load(f)
            settings = (report.get("records"), report.get("seed"), report.get("windows_requested"))
            if settings != (records, seed, num_windows):
                report = None  # scored on other windows: score again
        if report is None:
            bundle = ModelBundle.load(os.path.join(workdir, "checkpoints", str(step)))
            if windows is None:
                model_report.check_records(records, bundle.path)
                windows = list(
                    model_report.record_windows(bundle, records, num_windows, batch_size, seed)
                )
            report = model_report.compute_report(bundle, windows, batch_size=batch_size)
            report.update(step=step, records=records, seed=seed, windows_requested=num_windows)
            write_json(cached, report)
        points.append(
            {
                "step": step,
                "seconds": secs,
                "interpolated": interpolated,
                "windows": report["windows"],
                "root": report["root"],
            }
        )
    return {
        "workdir": os.path.abspath(workdir),
        "records": records,
        "clock": clock,
        "points": points,
    }


def _pairs(items: list[str] | None, flag: str, what: str) -> dict[str, str]:
    out = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep or not name or not value:
            raise ValueError(f"{flag} {item!r} must be NAME={what}")
        out[name] = value
    return out


def plot(curves: dict, path: str, goal: float | None, anchors: dict[str, float]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(PLOTTED), figsize=(11, 4.2), sharey=True)
    for ax, (key, label) in zip(axes, PLOTTED, strict=True):
        for name, run in curves.items():
            pts = [p for p in run["points"] if p["root"].get(key) is not None]
            (line,) = ax.plot(
                [p["seconds"] for p in pts],
                [p["root"][key] for p in pts],
                "-",
                label=f"{name} ({run['clock']})",
            )
            for hollow in (False, True):  # interpolated training times: hollow markers
                sub = [p for p in pts if p["interpolated"] == hollow]
                ax.plot(
                    [p["seconds"] for p in sub],
                    [p["root"][key] for p in sub],
                    "o",
                    ms=4,
                    color=line.get_color(),
                    mfc="white" if hollow else line.get_color(),
                )
        ax.set_xlabel("training seconds")
        ax.set_title(label)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    # The goal and the anchors are top-1 figures: drawn on that panel only.
    if goal is not None:
        axes[0].axhline(goal, color="k", ls="--", lw=1, label=f"goal {goal:g}")
    for anchor, value in anchors.items():
        axes[0].axhline(value, color="grey", ls=":", lw=1, label=f"{anchor} {value:g}")
    for ax in axes:
        ax.legend(fontsize=7)
    axes[0].set_ylabel("validation accuracy")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", action="append", required=True, help="NAME=WORKDIR (repeat)")
    p.add_argument("--records", action="append", required=True, help="NAME=GLOB, one per run")
    p.add_argument("--out", required=True)
    p.add_argument("--windows", type=int, default=4096, help="windows per run (at most)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch_size", type=int, default=256)
    p.add_argument("--goal", type=float, default=None, help="draw a goal line (e.g. 0.5)")
    p.add_argument("--anchor", action="append", default=None, help="LABEL=VALUE line (repeat)")
    args = p.parse_args(argv)
    runs = _pairs(args.run, "--run", "WORKDIR")
    records = _pairs(args.records, "--records", "GLOB")
    if set(records) != set(runs):
        raise ValueError(
            f"--records must name exactly the runs {sorted(runs)}; got {sorted(records)}"
        )
    anchors = {k: float(v) for k, v in _pairs(args.anchor, "--anchor", "VALUE").items()}
    os.makedirs(args.out, exist_ok=True)
    curves = {
        name: score_run(
            name, workdir, records[name], args.out, args.windows, args.seed, args.batch_size
        )
        for name, workdir in runs.items()
    }
    write_json(os.path.join(args.out, "curves.json"), curves)
    plot(curves, os.path.join(args.out, "validation_top1.png"), args.goal, anchors)
    for name, run in curves.items():
        for pt in run["points"]:
            r = pt["root"]
            print(
                f"{name}\tstep {pt['step']}\t{pt['seconds']:.0f} s"
                f"{' (interpolated)' if pt['interpolated'] else ''}\t"
                f"top-1 {r['policy_top1_legal']}\ttop-5 {r['policy_top5_legal']}"
            )
    return curves


if __name__ == "__main__":
    main()
