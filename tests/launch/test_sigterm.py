"""SIGTERM to a launcher or the main job stops every node cleanly, none left behind."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import psutil
import pytest

from pipeline.chaos.observers import orbax_steps
from tests.launch.run_program import BATCHES

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
STOP_BOUND_S = 10.0  # the launchers SIGKILL a node only after 20 s


def wait_for(condition, timeout_s: float, what: str):
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        if condition():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def running(process: psutil.Process) -> bool:
    try:
        return process.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def learner_waiting(workdir) -> bool:
    """The toy learner trained on all its batches and waits for the next one."""
    metrics = workdir / "learner" / "metrics.jsonl"
    if not (workdir / "learner" / "waiting").exists() or not metrics.exists():
        return False
    lines = metrics.read_text().splitlines()
    return bool(lines) and json.loads(lines[-1])["step"] == BATCHES


def run_and_terminate(tmp_path, launcher: str, via: str, start_timeout_s: float):
    log = open(tmp_path / "runner.log", "w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.launch.run_program", "--workdir", str(tmp_path)]
        + ["--launcher", launcher, "--via", via],
        cwd=REPO,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    try:
        wait_for(lambda: learner_waiting(tmp_path), start_timeout_s, "the learner to wait")
        children = psutil.Process(proc.pid).children(recursive=True)
        began = time.time()
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(60)
        stopped_s = time.time() - began
        _, left = psutil.wait_procs(children, timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    return rc, stopped_s, children, left


def check_clean_stop(tmp_path, rc, stopped_s, left):
    assert rc == 143, (tmp_path / "runner.log").read_text()[-3000:]
    assert not left, f"processes left behind: {[(p.pid, p.name()) for p in left]}"
    assert stopped_s < STOP_BOUND_S
    # the learner waiting for a batch saved its step on SIGTERM (its interval is 10**6)
    assert orbax_steps(str(tmp_path / "learner" / "checkpoints")) == [BATCHES]
    feeder = [json.loads(line) for line in (tmp_path / "feeder.jsonl").read_text().splitlines()]
    assert feeder[-1]["event"] == "stop"  # the service left its loop


@pytest.mark.parametrize("via", ["launch", "main_job"])
def test_sigterm_to_local_launcher_stops_every_node(tmp_path, via):
    rc, stopped_s, children, left = run_and_terminate(tmp_path, "local", via, 120)
    check_clean_stop(tmp_path, rc, stopped_s, left)
    pids = {
        json.loads((tmp_path / "registry" / f"pid.{n}.json").read_text())
        for n in "replay feeder learner".split()
    }
    assert pids <= {p.pid for p in children}
    log_text = (tmp_path / "logs" / "learner.log").read_text()
    assert f"SIGTERM while waiting for a batch: saving step {BATCHES}" in log_text
    assert "stopped by SIGTERM" in log_text


def test_node_dies_with_its_launcher(tmp_path):
    """Even a SIGKILLed launcher leaves no node behind (they get SIGTERM from the kernel)."""
    log = open(tmp_path / "runner.log", "w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.launch.run_program", "--workdir", str(tmp_path)],
        cwd=REPO,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    try:
        wait_for(lambda: learner_waiting(tmp_path), 120, "the learner to wait")
        children = psutil.Process(proc.pid).children(recursive=True)
        proc.kill()
        proc.wait(10)
        _, left = psutil.wait_procs(children, timeout=STOP_BOUND_S)
    finally:
        if proc.poll() is None:
            proc.kill()
    left = [p for p in left if running(p)]  # an orphan's zombie waits for init to reap it
    assert not left, f"processes left behind: {[(p.pid, p.name()) for p in left]}"
    assert orbax_steps(str(tmp_path / "learner" / "checkpoints")) == [BATCHES]


@pytest.mark.slow
def test_sigterm_to_ray_launcher_stops_every_node(tmp_path):
    pytest.importorskip("ray")
    rc, stopped_s, children, left = run_and_terminate(tmp_path, "ray", "launch", 180)
    check_clean_stop(tmp_path, rc, stopped_s, left)
