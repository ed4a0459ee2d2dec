"""Program graph validation and fault handling of the local and Ray launchers."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import pytest

from pipeline.launchers.local import LocalLauncher, NodeFailedError
from pipeline.program import SERVICE, FileRegistry, NodeSpec, Program


def read(path):
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return [json.loads(line) for line in f]


def program(tmp_path, steps=30, **kw) -> Program:
    feeder_log, learner_log = str(tmp_path / "feeder.jsonl"), str(tmp_path / "learner.jsonl")
    nodes = (
        NodeSpec(
            "feeder", "tests.launch.nodes:heartbeat_service", {"out": feeder_log}, role=SERVICE
        ),
        NodeSpec(
            "learner",
            "tests.launch.nodes:checkpointed_job",
            {"out": learner_log, "steps": steps, "needs": "address.feeder"},
            **kw,
        ),
        NodeSpec(
            "evaluator",
            "tests.launch.nodes:checkpointed_job",
            {"out": str(tmp_path / "eval.jsonl"), "steps": 2, "step_s": 0.01},
            after=("learner",),
        ),
    )
    return Program("test", nodes, str(tmp_path / "work"))


def test_graph_validation(tmp_path):
    with pytest.raises(ValueError, match="duplicate"):
        Program("p", (NodeSpec("a", "m:f"), NodeSpec("a", "m:f")), str(tmp_path))
    with pytest.raises(ValueError, match="not a job node"):
        Program("p", (NodeSpec("a", "m:f", after=("b",)),), str(tmp_path))
    with pytest.raises(ValueError, match="cycle"):
        Program(
            "p",
            (NodeSpec("a", "m:f", after=("b",)), NodeSpec("b", "m:f", after=("a",))),
            str(tmp_path),
        )
    with pytest.raises(ValueError, match="module:function"):
        NodeSpec("a", "nocolon")
    p = program(tmp_path)
    assert [n.name for n in p.start_order()] == ["feeder", "learner", "evaluator"]
    assert [n.name for n in p.only({"evaluator"}).nodes] == ["feeder", "evaluator"]


def kill_when_published(registry: FileRegistry, key: str, log_path: str, min_lines: int):
    """Background: SIGKILL the node whose pid is ``key`` once its log has lines."""

    def run():
        deadline = time.time() + 120
        while time.time() < deadline:
            pid = registry.get(key)
            if pid and len(read(log_path)) >= min_lines:
                os.kill(pid, signal.SIGKILL)
                return
            time.sleep(0.02)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def test_local_launcher_restarts_killed_feeder_and_learner(tmp_path):
    p = program(tmp_path, steps=40)
    launcher = LocalLauncher(p, poll_s=0.05)
    feeder_kill = kill_when_published(
        launcher.registry, "pid.feeder", str(tmp_path / "feeder.jsonl"), 1
    )
    learner_kill = kill_when_published(
        launcher.registry, "pid.learner", str(tmp_path / "learner.jsonl"), 8
    )
    status = launcher.run()
    feeder_kill.join(1)
    learner_kill.join(1)
    assert status["feeder"]["restarts"] >= 1 and status["learner"]["restarts"] == 1
    assert status["learner"]["status"] == status["evaluator"]["status"] == "done"
    learner = read(str(tmp_path / "learner.jsonl"))
    resumes = [r for r in learner if r["event"] == "resume"]
    assert resumes[0]["from"] == 0 and resumes[1]["from"] > 0 and resumes[1]["attempt"] == 1
    steps = [r["step"] for r in learner if r["event"] == "step"]
    assert steps[-1] == 40 and sorted(set(steps)) == list(range(1, 41))
    feeder = read(str(tmp_path / "feeder.jsonl"))
    assert [r["attempt"] for r in feeder if r["event"] == "start"][:2] == [0, 1]
    assert feeder[-1]["event"] == "stop"  # stopped cleanly at the end
    assert os.path.exists(os.path.join(p.workdir, "logs", "learner.log"))


def test_local_launcher_gives_up_after_max_restarts(tmp_path):
    p = Program(
        "fail", (NodeSpec("bad", "tests.launch.nodes:failing_job", max_restarts=1),), str(tmp_path)
    )
    with pytest.raises(NodeFailedError, match="bad failed"):
        LocalLauncher(p, poll_s=0.05).run()
    log_text = (tmp_path / "logs" / "bad.log").read_text()
    assert log_text.count("RuntimeError: this node always fails") == 2
    assert "starting (attempt 1)" in log_text


@pytest.mark.slow
def test_ray_launcher_restarts_killed_actor(tmp_path):
    ray = pytest.importorskip("ray")
    from pipeline.launchers.ray_launcher import RayLauncher

    p = program(tmp_path, steps=60)
    try:
        launcher = RayLauncher(p, num_cpus=4, poll_s=0.1)

        def killer():
            deadline = time.time() + 120
            while time.time() < deadline:
                pid = ray.get(launcher.registry.get.remote("pid.learner"))
                if pid and len(read(str(tmp_path / "learner.jsonl"))) >= 8:
                    os.kill(pid, signal.SIGKILL)
                    return
                time.sleep(0.05)

        t = threading.Thread(target=killer, daemon=True)
        t.start()
        status = launcher.run()
        t.join(1)
    finally:
        ray.shutdown()
    assert status["learner"]["status"] == "done" and status["evaluator"]["status"] == "done"
    learner = read(str(tmp_path / "learner.jsonl"))
    resumes = [r for r in learner if r["event"] == "resume"]
    assert len(resumes) == 2 and resumes[1]["from"] > 0
    steps = [r["step"] for r in learner if r["event"] == "step"]
    assert steps[-1] == 60 and sorted(set(steps)) == list(range(1, 61))


def test_launch_cli_reports_bad_config(tmp_path, capsys):
    from pipeline import launch

    assert launch.main(["--config", str(tmp_path / "missing.py")]) == 2
    assert "missing.py" in capsys.readouterr().err
    assert (
        launch.main(["--config", "configs/pipeline.py:cpu_small", "--set", "no_such_field=1"]) == 2
    )
    assert "no_such_field" in capsys.readouterr().err
