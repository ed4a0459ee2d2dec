"""Runs a tiny program under a launcher, for tests that signal the launcher's process.

    python -m tests.launch.run_program --workdir DIR [--launcher local|ray] [--via main_job]

Nodes: ``replay`` (``table_service``), ``feeder`` (``heartbeat_service``) and
``learner`` (``toy_learner``: 3 batches, then it waits for more until stopped).
``--via main_job`` runs the launcher inside ``pipeline.main_job.main`` (its
stages replaced by this program), as the main job's training stage does.
"""

from __future__ import annotations

import argparse
import os
import sys

from pipeline.launchers import launch
from pipeline.program import SERVICE, NodeSpec, Program

BATCHES = 3


def tiny_program(workdir: str) -> Program:
    nodes = (
        NodeSpec("replay", "tests.launch.nodes:table_service", {}, role=SERVICE),
        NodeSpec(
            "feeder",
            "tests.launch.nodes:heartbeat_service",
            {"out": os.path.join(workdir, "feeder.jsonl")},
            role=SERVICE,
        ),
        NodeSpec(
            "learner",
            "tests.launch.nodes:toy_learner",
            {"workdir": os.path.join(workdir, "learner"), "num_steps": 1000, "batches": BATCHES},
        ),
    )
    return Program("tiny", nodes, workdir)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--workdir", required=True)
    parser.add_argument("--launcher", choices=("local", "ray"), default="local")
    parser.add_argument("--via", choices=("launch", "main_job"), default="launch")
    args = parser.parse_args(argv)
    program = tiny_program(args.workdir)
    kwargs = {"num_cpus": 4} if args.launcher == "ray" else {}
    if args.via == "main_job":
        from pipeline import main_job

        main_job.run = lambda _: launch(program, args.launcher, **kwargs)
        return main_job.main([])
    from pipeline.signals import EXIT_SIGTERM, Terminated

    try:
        launch(program, args.launcher, **kwargs)
    except Terminated:
        return EXIT_SIGTERM
    return 0


if __name__ == "__main__":
    sys.exit(main())
