"""Chaos runs on a tiny program: SIGKILLs of every node kind, and what must survive them."""

from __future__ import annotations

import json
import os

import pytest

from pipeline.chaos import __main__ as chaos_cli
from pipeline.chaos.progress import Monitor
from pipeline.chaos.runner import run_chaos
from pipeline.program import SERVICE, NodeSpec, Program

KINDS = {"replay", "feeder", "learner", "evaluator"}


def tiny_program(tmp_path, steps: int, evaluator: str = "game_service") -> Program:
    nodes = (
        NodeSpec("replay", "tests.launch.nodes:table_service", {"restore_s": 0.3}, role=SERVICE),
        NodeSpec(
            "feeder",
            "tests.launch.nodes:heartbeat_service",
            {"out": str(tmp_path / "feeder.jsonl")},
            role=SERVICE,
        ),
        NodeSpec(
            "learner",
            "tests.launch.nodes:client_job",
            {"out": str(tmp_path / "learner.jsonl"), "steps": steps, "replay": "replay"},
        ),
        NodeSpec(
            "evaluator",
            f"tests.launch.nodes:{evaluator}",
            {"out": str(tmp_path / "games.jsonl")},
            role=SERVICE,
        ),
    )
    return Program("tiny_chaos", nodes, str(tmp_path / "work"))


def read(path):
    with open(path) as f:
        return [json.loads(line) for line in f]


def check_survived(summary, tmp_path, steps, kills):
    assert summary["ok"], summary["failures"]
    assert summary["finished"] and summary["kills_done"] == kills
    assert set(summary["kills_by_kind"]) == KINDS  # every kind at least once
    learner = summary["learners"]["learner"]
    assert learner["final_step"] == learner["restored_step"] == steps
    assert learner["lost_steps_max"] <= learner["checkpoint_interval"] == 1
    resumes = [r["from"] for r in read(tmp_path / "learner.jsonl") if r["event"] == "resume"]
    kills_of_learner = [r for r in summary["kills"] if r["kind"] == "learner"]
    assert learner["kills"] == len(kills_of_learner) and len(resumes) <= 1 + learner["kills"]
    assert {r["resumed_from"] for r in kills_of_learner} <= set(resumes)  # restarts resumed
    games = summary["evaluators"]["evaluator"]
    assert games["lost_games"] == [] and games["replayed_games"] == []
    assert games["games_finished_before_kills"] > 0
    recoveries = summary["replay_recovery"]
    assert recoveries and all(r["within_goal"] for r in recoveries), recoveries
    # the learner stalled while its server was down (0.3 s restore + a restart)
    assert all(r["learners_stall_s"] >= 0.3 for r in recoveries)
    with open(os.path.join(summary["out_dir"], "summary.json")) as f:
        assert json.load(f)["kills"] == summary["kills"]


def test_chaos_local_kills_every_kind_and_the_stage_survives(tmp_path):
    steps, kills = 300, 8
    summary = run_chaos(
        tiny_program(tmp_path, steps), "local", kills, seed=1, min_gap_s=0.2, max_gap_s=0.5
    )
    check_survived(summary, tmp_path, steps, kills)


def test_chaos_finds_lost_games(tmp_path):
    """An evaluator that forgets its games on a restart fails the run, naming them."""
    summary = run_chaos(
        tiny_program(tmp_path, 200, evaluator="forgetful_game_service"),
        "local",
        kills=4,
        seed=0,
        min_gap_s=1.0,  # games get finished between the kills
        max_gap_s=1.5,
    )
    games = summary["evaluators"]["evaluator"]
    assert games["games_finished_before_kills"] > 0
    assert not summary["ok"] and games["lost_games"]
    assert any("evaluator evaluator" in f for f in summary["failures"])


def test_monitor_longest_stall():
    monitor = Monitor({})
    monitor._history["l"] = [(10.0, 5), (10.1, 6), (10.2, 7), (14.2, 8), (14.3, 9)]
    monitor._history["l"] = monitor._history.pop("l")
    assert monitor.longest_stall("l", since=10.15) == (14.2, pytest.approx(4.0))
    assert monitor.count_after("l", 10.15) == 3


def test_chaos_cli_bad_input(tmp_path, capsys):
    with pytest.raises(SystemExit):
        chaos_cli.main(["--config", "configs/pipeline.py:cpu_small", "--kills", "-1"])
    assert "--kills must be >= 0" in capsys.readouterr().err
    assert chaos_cli.main(["--config", str(tmp_path / "missing.py"), "--kills", "1"]) == 2
    assert "missing.py" in capsys.readouterr().err


@pytest.mark.slow
def test_chaos_ray_kills_every_kind_and_the_stage_survives(tmp_path):
    ray = pytest.importorskip("ray")
    steps, kills = 300, 8
    try:
        summary = run_chaos(
            tiny_program(tmp_path, steps),
            "ray",
            kills,
            seed=2,
            min_gap_s=0.2,
            max_gap_s=0.5,
            launcher_kwargs={"num_cpus": 4},
        )
    finally:
        ray.shutdown()
    check_survived(summary, tmp_path, steps, kills)


def test_orbax_steps_and_saves_in_flight(tmp_path):
    from pipeline.chaos.observers import orbax_saving, orbax_steps

    for name in ("20", "40", "60.orbax-checkpoint-tmp-7", "x.orbax-checkpoint-tmp-1"):
        (tmp_path / name).mkdir()
    assert orbax_steps(str(tmp_path)) == [20, 40] and orbax_saving(str(tmp_path)) == 60
    assert orbax_saving(str(tmp_path / "missing")) is None
