"""Training curves: metric values placed on steps and on training seconds."""

import json

import pytest

from evaluators import training_curves


def _write(path, rows):
    path.mkdir(parents=True, exist_ok=True)
    (path / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n{torn")


def test_seconds_integrate_steps_per_sec_or_use_the_budget(tmp_path):
    wall = [
        {"step": 50, "train/steps_per_sec": 1.0},
        {"step": 100, "train/steps_per_sec": 2.0},
        {"step": 100, "valid/root_policy_top1": 0.1},
        {"step": 150, "train/steps_per_sec": 0.5},
        {"step": 200, "train/steps_per_sec": 1.0},
        {"step": 200, "valid/root_policy_top1": 0.2},
    ]
    budget = [
        {"step": 50, "train/steps_per_sec": 9.0, "train/budget_seconds": 30.0},
        {"step": 50, "valid/root_policy_top1": 0.3},
    ]
    _write(tmp_path / "a", wall)
    _write(tmp_path / "b", budget)
    out = training_curves.main(
        [
            "--run",
            f"a={tmp_path / 'a'}",
            "--run",
            f"b={tmp_path / 'b'}",
            "--out",
            str(tmp_path / "o"),
        ]
    )
    a = out["valid/root_policy_top1"]["a"]
    assert a["steps"] == [100, 200] and a["values"] == [0.1, 0.2]
    assert a["seconds"] == [50 + 25, 50 + 25 + 100 + 50]  # 50/1 + 50/2, then + 50/0.5 + 50/1
    b = out["valid/root_policy_top1"]["b"]
    assert b["clock"] == "budget" and b["seconds"] == [30.0]
    assert (tmp_path / "o" / "valid_root_policy_top1.png").exists()
    with pytest.raises(FileNotFoundError, match="nowhere"):
        training_curves.main(["--run", f"x={tmp_path / 'nowhere'}", "--out", str(tmp_path)])
    with pytest.raises(ValueError, match="NAME=WORKDIR"):
        training_curves.main(["--run", "justapath", "--out", str(tmp_path)])


def test_run_metric_gives_one_run_its_own_metric(tmp_path):
    _write(
        tmp_path / "old", [{"step": 10, "train/steps_per_sec": 1.0, "valid/root_policy_top1": 0.2}]
    )
    _write(
        tmp_path / "new", [{"step": 10, "train/steps_per_sec": 1.0, "valid/main/policy_top1": 0.3}]
    )
    args = ["--run", f"old={tmp_path / 'old'}", "--run", f"new={tmp_path / 'new'}"]
    out = training_curves.main(
        args + ["--run_metric", "new=valid/main/policy_top1", "--out", str(tmp_path / "o")]
    )
    curves = out["valid/root_policy_top1"]
    assert curves["old"]["values"] == [0.2] and curves["new"]["values"] == [0.3]
    with pytest.raises(ValueError, match="names no --run: other"):
        training_curves.main(args + ["--run_metric", "other=x", "--out", str(tmp_path / "o")])
    with pytest.raises(ValueError, match="NAME=METRIC"):
        training_curves.main(args + ["--run_metric", "new", "--out", str(tmp_path / "o")])
