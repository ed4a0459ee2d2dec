"""The main job: ``python -m pipeline.run chess`` under its old name, with the same flags.

    python -m pipeline.main_job [--out runs/main] [--pgn GLOB ...] [--config ...] \\
        [--train_steps 50] [--games 2] [--simulations 50] [--transition_checkpoint DIR] \\
        [--skip_training] [--stages ...] [--dry_run] [--force]

The steps, their outputs and exit codes: ``pipeline.chess_steps``.
"""

from __future__ import annotations

import sys

from pipeline import chess_steps
from pipeline.chess_steps import (  # noqa: F401  (re-exported)
    DEFAULT_CONFIG,
    DEFAULT_PGN,
    UsageError,
    build_steps,
    checkpoint_steps,
    parse_args,
    prepare,
)


def run(args) -> dict | None:
    return chess_steps.run(args)


def main(argv: list[str] | None = None) -> int:
    # ``run`` is looked up here when called, so a caller may replace ``main_job.run``.
    return chess_steps.main(argv, run=lambda args: run(args), prog="python -m pipeline.main_job")


if __name__ == "__main__":
    sys.exit(main())
