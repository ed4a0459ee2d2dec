"""Accuracy against training time for several runs (metrics.jsonl of the learners).

    python -m evaluators.training_curves --run vq_hybrid=runs/vq_hybrid \\
        --run muzero_two_player=runs/muzero --metric valid/root_policy_top1 --out DIR

For each run, reads ``WORKDIR/metrics.jsonl`` and places every logged value of
``--metric`` on two time axes: training steps, and training seconds. Seconds come
from ``train/budget_seconds`` when the learner logged it (the budget clock, e.g.
CPU seconds), else from integrating ``log_every / train/steps_per_sec`` over the
logged intervals (wall seconds of training steps). Writes ``DIR/curves.json``
and ``DIR/<metric>.png`` (two panels: against steps, against seconds).

Runs whose learners name the metric differently (the trunk logs
``valid/main/policy_top1``, the transition learner ``valid/root_policy_top1``)
take ``--run_metric NAME=METRIC``: that run's curve in every panel uses METRIC.
"""

from __future__ import annotations

import argparse
import json
import os


def read_metrics(workdir: str) -> list[dict]:
    path = os.path.join(workdir, "metrics.jsonl")
    if not os.path.exists(path):
        raise FileNotFoundError(f"--run {workdir!r}: no metrics.jsonl")
    rows = []
    with open(path) as f:
        for line in f:
            line = line.strip()
            if line:
                try:
                    rows.append(json.loads(line))
                except json.JSONDecodeError:
                    continue  # a torn last line of a running learner
    return rows


def seconds_at_steps(rows: list[dict]) -> tuple[str, dict[int, float]]:
    """(clock, {logged step: training seconds}) from the learner's train/ rows."""
    seconds_at: dict[int, float] = {}
    clock = "budget" if any("train/budget_seconds" in r for r in rows) else "wall (integrated)"
    elapsed, last_step = 0.0, 0
    for r in sorted((r for r in rows if "train/steps_per_sec" in r), key=lambda r: r["step"]):
        if clock == "budget" and "train/budget_seconds" in r:
            elapsed = r["train/budget_seconds"]
        elif r["train/steps_per_sec"] > 0:
            elapsed += (r["step"] - last_step) / r["train/steps_per_sec"]
        last_step = r["step"]
        seconds_at[r["step"]] = elapsed
    return clock, seconds_at


def seconds_at(seconds_by_step: dict[int, float], step: int) -> float:
    """Training seconds at the last logged step <= ``step`` (0 before the first)."""
    logged = [k for k in seconds_by_step if k <= step]
    return seconds_by_step[max(logged)] if logged else 0.0


def curve(rows: list[dict], metric: str) -> dict:
    """{"steps": [...], "seconds": [...], "values": [...], "clock": ...} of ``metric``."""
    clock, by_step = seconds_at_steps(rows)
    steps, seconds, values = [], [], []
    for r in rows:
        if metric in r:
            steps.append(r["step"])
            seconds.append(seconds_at(by_step, r["step"]))
            values.append(float(r[metric]))
    return {"steps": steps, "seconds": seconds, "values": values, "clock": clock}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", action="append", required=True, help="NAME=WORKDIR (repeat)")
    p.add_argument("--metric", action="append", default=None, help="default valid/root_policy_top1")
    p.add_argument(
        "--run_metric", action="append", default=[], help="NAME=METRIC: this run's own metric"
    )
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    metrics = args.metric or ["valid/root_policy_top1"]
    own_metric = {}
    for item in args.run_metric:
        name, sep, metric = item.partition("=")
        if not sep or not metric:
            raise ValueError(f"--run_metric {item!r} must be NAME=METRIC")
        own_metric[name] = metric
    runs = {}
    for item in args.run:
        name, sep, workdir = item.partition("=")
        if not sep:
            raise ValueError(f"--run {item!r} must be NAME=WORKDIR")
        runs[name] = read_metrics(workdir)
    unknown = sorted(set(own_metric) - set(runs))
    if unknown:
        raise ValueError(f"--run_metric names no --run: {', '.join(unknown)}")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(args.out, exist_ok=True)
    result = {}
    for metric in metrics:
        result[metric] = {
            name: curve(rows, own_metric.get(name, metric)) for name, rows in runs.items()
        }
        fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
        for name, c in result[metric].items():
            axes[0].plot(c["steps"], c["values"], "o-", ms=3, label=name)
            axes[1].plot(c["seconds"], c["values"], "o-", ms=3, label=f"{name} ({c['clock']})")
        axes[0].set_xlabel("training steps")
        axes[1].set_xlabel("training seconds")
        axes[0].set_ylabel(metric)
        for ax in axes:
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(os.path.join(args.out, metric.replace("/", "_") + ".png"), dpi=100)
        plt.close(fig)
    with open(os.path.join(args.out, "curves.json"), "w") as f:
        json.dump(result, f, indent=1)
    return result


if __name__ == "__main__":
    main()
