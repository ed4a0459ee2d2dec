"""Validation curve: every checkpoint scored on the same windows, placed in training time."""

from __future__ import annotations

import json
import os

import pytest

from actors.agents.model_bundle import ModelBundle
from evaluators import model_report, validation_curve
from learners.transition.learner import TransitionLearner
from tests.evaluators.test_model_report import write_records
from tests.learners.test_transition import real_windows, tiny_config


@pytest.fixture(scope="module")
def two_checkpoint_run(tmp_path_factory):
    """A tiny MuZero two-player run with checkpoints at steps 2 and 4 (budget.json)."""
    config = tiny_config("muzero_two_player", m=2)
    config.model.update(hidden=8, head_hidden=8)
    config.batch_size = 4
    config.checkpoint_every = 2
    workdir = str(tmp_path_factory.mktemp("mz2p"))
    windows = [real_windows(4, 2, seed=i) for i in range(5)]
    TransitionLearner(config).train(
        lambda start: iter(windows[start:]), workdir, 4, tensorboard=False
    )
    records = write_records(str(tmp_path_factory.mktemp("records")), "two", num_games=8)
    return workdir, records


def _main(run, records, out, *extra):
    return validation_curve.main(
        ["--run", f"mz={run}", "--records", f"mz={records}", "--out", str(out)]
        + ["--windows", "5", "--batch_size", "4", "--seed", "3", *extra]
    )


def test_each_checkpoint_is_scored_on_the_same_windows(two_checkpoint_run, tmp_path):
    run, records = two_checkpoint_run
    with open(os.path.join(run, "budget.json")) as f:
        budget = json.load(f)["seconds_by_step"]
    curves = _main(run, records, tmp_path, "--goal", "0.5", "--anchor", "maia=0.51")
    mz = curves["mz"]
    assert mz["clock"] == "budget (wall)"
    assert [p["step"] for p in mz["points"]] == [2, 4]
    assert [p["seconds"] for p in mz["points"]] == [budget["2"], budget["4"]]
    assert not any(p["interpolated"] for p in mz["points"])
    # Independent: the model report of each checkpoint on windows drawn the same way.
    for point in mz["points"]:
        bundle = ModelBundle.load(os.path.join(run, "checkpoints", str(point["step"])))
        windows = model_report.record_windows(bundle, records, 5, 4, 3)
        expected = model_report.compute_report(bundle, windows, batch_size=4)["root"]
        assert point["root"] == pytest.approx(expected)
        assert point["windows"] == 5
    # The two checkpoints differ (trained two more steps) on the same windows.
    assert mz["points"][0]["root"]["policy_ce"] != mz["points"][1]["root"]["policy_ce"]
    assert (tmp_path / "validation_top1.png").exists()
    saved = json.loads((tmp_path / "curves.json").read_text())
    assert saved["mz"]["points"][1]["root"] == pytest.approx(mz["points"][1]["root"])


def test_cached_reports_are_reused_and_unrecorded_steps_interpolated(two_checkpoint_run, tmp_path):
    src, records = two_checkpoint_run
    run = tmp_path / "run"
    os.makedirs(run / "checkpoints")
    for name in ("config.json",):
        (run / name).write_text(open(os.path.join(src, name)).read())
    for step in ("2", "4"):
        os.symlink(os.path.join(src, "checkpoints", step), run / "checkpoints" / step)
    (run / "budget.json").write_text(json.dumps({"clock": "process", "seconds_by_step": {"4": 80}}))
    out = tmp_path / "out"
    first = _main(run, records, out)["mz"]
    assert first["clock"] == "budget (process)"
    assert [(p["seconds"], p["interpolated"]) for p in first["points"]] == [
        (40.0, True),
        (80.0, False),
    ]
    # A later call scores only checkpoints without a report: a marked cache comes back.
    cached = out / "reports" / "mz" / "2.json"
    report = json.loads(cached.read_text())
    report["root"]["policy_top1_legal"] = 0.123
    cached.write_text(json.dumps(report))
    again = _main(run, records, out)["mz"]
    assert again["points"][0]["root"]["policy_top1_legal"] == 0.123
    assert again["points"][1]["root"] == pytest.approx(first["points"][1]["root"])
    # Other windows (another seed) are scored afresh, not read from the cache.
    other = validation_curve.main(
        ["--run", f"mz={run}", "--records", f"mz={records}", "--out", str(out)]
        + ["--windows", "5", "--batch_size", "4", "--seed", "4"]
    )["mz"]
    assert other["points"][0]["root"]["policy_top1_legal"] != 0.123


def test_bad_inputs_name_the_input(two_checkpoint_run, tmp_path):
    run, records = two_checkpoint_run
    with pytest.raises(ValueError, match="--records must name exactly the runs"):
        validation_curve.main(["--run", f"a={run}", "--records", f"b={records}", "--out", "x"])
    with pytest.raises(ValueError, match="NAME=WORKDIR"):
        validation_curve.main(["--run", run, "--records", f"a={records}", "--out", "x"])
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FileNotFoundError, match="empty.*no checkpoints"):
        _main(empty, records, tmp_path / "o")
    short = tmp_path / "short"
    os.makedirs(short / "checkpoints")
    os.symlink(os.path.join(run, "checkpoints", "4"), short / "checkpoints" / "4")
    (short / "budget.json").write_text(json.dumps({"seconds_by_step": {"2": 5.0}}))
    with pytest.raises(ValueError, match="ends at step 2, before checkpoint 4"):
        _main(short, records, tmp_path / "o")
