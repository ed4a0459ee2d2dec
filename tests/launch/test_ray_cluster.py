"""A program on a real two-node Ray cluster loses its worker node and goes on.

The cluster (``tests.launch.ray_cluster``) is a head (127.0.0.10, resource
``head_node``) and a worker (127.0.0.11, resource ``worker_node``), each a
``ray start`` of its own; the driver is its own process
(``tests.launch.ray_program``). The replay node is pinned to the head, the
actor and the learner prefer the worker. Once the learner has made progress
the worker node is SIGKILLed (raylet, workers: a lost machine); Ray restarts
the actor and the learner on the head, and the learner resumes from its
checkpoint. Skipped where ``ray start`` cannot bring up the two nodes.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

import pytest

from tests.launch.ray_cluster import LocalRayCluster, RayStartError, node_ip

pytest.importorskip("ray")

STEPS = 40  # learner steps of 0.1 s
KILL_AFTER_STEPS = 8
HEAD, WORKER = node_ip(0), node_ip(1)


def _read(path: str) -> list[dict]:
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return [json.loads(line) for line in f if line.endswith("\n")]


def _where(records: list[dict]) -> list[str]:
    return [r["ip"] for r in records if r["event"] == "where"]


def test_a_failed_ray_start_is_reported_with_its_log_and_leaves_no_process(tmp_path):
    root = tempfile.mkdtemp(prefix="rc", dir="/tmp")
    cluster = LocalRayCluster(root, head_resources={"CPU": 1}, log_dir=str(tmp_path))
    try:
        with pytest.raises(RayStartError) as info:
            cluster.start()  # ray start refuses CPU among the custom resources
    finally:
        cluster.stop()
        shutil.rmtree(root, ignore_errors=True)
    message = str(info.value)
    assert re.match(rf"ray start of node 0 \({HEAD}\) (failed|exited with 1): .*CPU", message)
    assert message.endswith(f"(log: {tmp_path}/ray_node0.log)")
    assert cluster._own_pids() == []


@pytest.mark.slow
def test_nodes_of_a_lost_worker_node_restart_on_the_head_and_resume(tmp_path):
    root = tempfile.mkdtemp(prefix="rc", dir="/tmp")  # short: Unix socket paths under it
    cluster = LocalRayCluster(
        root,
        head_cpus=2,
        head_resources={"head_node": 1},
        workers=[(1, {"worker_node": 1})],
        log_dir=str(tmp_path),
    )
    workdir = str(tmp_path)
    driver = None
    began = time.monotonic()
    try:
        try:
            cluster.start()
        except RayStartError as e:
            pytest.skip(f"ray cannot start a two-node cluster here: {e}")
        started = time.monotonic()
        driver_log = str(tmp_path / "driver.log")
        with open(driver_log, "w") as log:
            driver = subprocess.Popen(
                [sys.executable, "-m", "tests.launch.ray_program", cluster.address, workdir, str(STEPS)],
                stdout=log, stderr=subprocess.STDOUT, env=cluster.driver_env(),
            )  # fmt: skip
        learner_path, actor_path = str(tmp_path / "learner.jsonl"), str(tmp_path / "actor.jsonl")
        deadline = time.monotonic() + 60.0
        while True:
            learner = _read(learner_path)
            steps = sum(1 for r in learner if r["event"] == "step")
            if steps >= KILL_AFTER_STEPS and _where(_read(actor_path)):
                break
            assert driver.poll() is None, open(driver_log).read()[-4000:]
            assert time.monotonic() < deadline, f"no learner progress:\n{open(driver_log).read()[-4000:]}"  # fmt: skip
            time.sleep(0.05)
        assert _where(learner) == [WORKER] and _where(_read(actor_path)) == [WORKER]
        cluster.kill(1)
        killed_at, steps_at_kill, killed = time.time(), steps, time.monotonic()
        driver.wait(60.0)
        finished = time.monotonic()
        with open(driver_log) as f:
            output = f.read()
        assert driver.returncode == 0, output[-4000:]
        status = json.loads(output.strip().splitlines()[-1])
    finally:
        if driver is not None and driver.poll() is None:
            driver.kill()
            driver.wait(10)
        cluster.stop()
        shutil.rmtree(root, ignore_errors=True)
    stopped = time.monotonic()

    assert status["learner"]["status"] == "done", status
    learner = _read(learner_path)
    assert _where(learner) == [WORKER, HEAD]  # restarted on the surviving node
    resumes = [r for r in learner if r["event"] == "resume"]
    assert [r["attempt"] for r in resumes] == [0, 1]
    # the lost node's learner stopped with its node: it resumes where it was then
    assert resumes[0]["from"] == 0 and steps_at_kill <= resumes[1]["from"] <= steps_at_kill + 2
    steps = [r["step"] for r in learner if r["event"] == "step"]
    assert steps[-1] == STEPS and sorted(set(steps)) == list(range(1, STEPS + 1))
    assert _where(_read(actor_path)) == [WORKER, HEAD]
    assert _where(_read(str(tmp_path / "replay.jsonl"))) == [HEAD]  # untouched by the loss
    restarted = [r["time"] for r in learner if r["event"] == "where"][1]
    print(
        f"cluster up {started - began:.1f} s, worker killed {killed - started:.1f} s later "
        f"at learner step {steps_at_kill}, learner on the head {restarted - killed_at:.1f} s "
        f"after the kill, program done {finished - killed:.1f} s after the kill, cluster "
        f"stopped in {stopped - finished:.1f} s"
    )
