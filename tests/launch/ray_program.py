"""The program of the Ray-cluster test, run by its own driver process.

    python -m tests.launch.ray_program HEAD_ADDRESS WORKDIR STEPS

joins the cluster at HEAD_ADDRESS from the head's IP (see
``tests.launch.ray_cluster``), runs ``program`` with the Ray launcher and prints
the launcher's status as JSON on its last line. Every node writes where it runs
(the Ray node's IP and id, its attempt) as the first line of its JSONL file in
WORKDIR, then works like the nodes of ``tests.launch.nodes``.
"""

from __future__ import annotations

import json
import os
import sys

from pipeline.program import SERVICE, NodeSpec, Program
from tests.launch import nodes
from tests.launch.ray_cluster import node_ip


def _where(ctx, out: str) -> None:
    import time

    import ray

    nodes._append(
        out,
        {
            "event": "where",
            "ip": ray.util.get_node_ip_address(),
            "node_id": ray.get_runtime_context().get_node_id(),
            "attempt": ctx.attempt,
            "time": time.time(),
        },
    )


def located_service(ctx, out: str) -> None:
    """``nodes.heartbeat_service`` after a line telling where it runs."""
    _where(ctx, out)
    nodes.heartbeat_service(ctx, out)


def located_job(ctx, out: str, steps: int, step_s: float = 0.1, needs: str | None = None) -> None:
    """``nodes.checkpointed_job`` after a line telling where it runs."""
    _where(ctx, out)
    nodes.checkpointed_job(ctx, out, steps, step_s, needs)


def program(workdir: str, steps: int) -> Program:
    """replay (pinned to the head), actor and learner (preferring the worker)."""

    def out(name: str) -> str:
        return os.path.join(workdir, f"{name}.jsonl")

    here = "tests.launch.ray_program"  # also when run as __main__
    return Program(
        "two_nodes",
        (
            NodeSpec(
                "replay", f"{here}:located_service", {"out": out("replay")}, role=SERVICE,
                num_cpus=0.5, resources={"head_node": 1},
            ),
            NodeSpec(
                "actor", f"{here}:located_service", {"out": out("actor")}, role=SERVICE,
                num_cpus=0.5, prefer_resources={"worker_node": 1},
            ),
            NodeSpec(
                "learner", f"{here}:located_job",
                {"out": out("learner"), "steps": steps, "needs": "address.replay"},
                num_cpus=0.5, prefer_resources={"worker_node": 1},
            ),
        ),
        os.path.join(workdir, "run"),
    )  # fmt: skip


def main(argv: list[str]) -> int:
    import logging

    import ray

    from pipeline.launchers.ray_launcher import RayLauncher

    address, workdir, steps = argv
    logging.basicConfig(level=logging.INFO)
    ray.init(address=address, _node_ip_address=node_ip(0), log_to_driver=True)
    logging.info("driver on Ray node %s", ray.get_runtime_context().get_node_id())
    for node in ray.nodes():
        logging.info(
            "Ray node %s at %s alive=%s resources=%s",
            node["NodeID"],
            node["NodeManagerAddress"],
            node["Alive"],
            node["Resources"],
        )
    try:
        status = RayLauncher(program(workdir, int(steps)), poll_s=0.1).run()
    finally:
        ray.shutdown()
    print(json.dumps(status), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
