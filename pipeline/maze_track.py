"""The maze track under its old name: ``python -m pipeline.run maze``, with the same flags.

    python -m pipeline.maze_track --config configs/maze_track.py:cpu_small --workdir W \\
        [--stages collect,dataset,frame,codes,state,prior,baselines,mbre] [--dry_run] \\
        [--set STAGE.FIELD=VALUE ...] [--force] [--echo]

The stages, their outputs and done-checks: ``pipeline.maze_steps``.
"""

from __future__ import annotations

import sys

from pipeline import maze_steps
from pipeline.maze_steps import (  # noqa: F401  (re-exported)
    STAGES,
    TrackError,
    apply_track_overrides,
    build_steps,
    layout,
    run,
    split_by_seed,
    stage_configs,
)
from pipeline.steps import StepFailed as StageFailed  # noqa: F401


def main(argv: list[str] | None = None) -> int:
    return maze_steps.main(argv, prog="python -m pipeline.maze_track")


if __name__ == "__main__":
    sys.exit(main())
