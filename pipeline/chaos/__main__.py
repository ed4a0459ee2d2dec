"""``python -m pipeline.chaos``: one chaos run of a program stage (see ``pipeline.chaos``).

Exit status: 0 when every check passed, 1 when one failed (the summary says
which), 2 for bad input, 130 / 143 after Ctrl-C / SIGTERM (all nodes stopped).
"""

from __future__ import annotations

import argparse
import json
import sys

from pipeline.chaos.runner import run_chaos
from pipeline.launch import add_program_arguments, prepare_launch, run_stoppable


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description="A program stage under random SIGKILLs.")
    add_program_arguments(parser)
    parser.add_argument("--kills", type=int, required=True, help="SIGKILLs to send (>= 0)")
    parser.add_argument("--seed", type=int, default=0, help="seeds nodes, kinds and times")
    parser.add_argument("--out", default=None, help="summary dir (default WORKDIR/chaos_...)")
    parser.add_argument("--min_gap_s", type=float, default=2.0, help="least pause before a kill")
    parser.add_argument("--max_gap_s", type=float, default=8.0, help="most pause before a kill")
    parser.add_argument(
        "--recover_timeout_s", type=float, default=300.0, help="longest wait for recovery"
    )
    args = parser.parse_args(argv)
    if args.kills < 0:
        parser.error(f"--kills must be >= 0, got {args.kills}")
    if not 0 <= args.min_gap_s <= args.max_gap_s:
        parser.error(f"need 0 <= --min_gap_s ({args.min_gap_s}) <= --max_gap_s ({args.max_gap_s})")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    program, launcher_kwargs = prepare_launch(args)
    if program is None:
        return 2

    def chaos():
        return run_chaos(
            program,
            args.launcher,
            args.kills,
            args.seed,
            args.out,
            launcher_kwargs,
            min_gap_s=args.min_gap_s,
            max_gap_s=args.max_gap_s,
            recover_timeout_s=args.recover_timeout_s,
        )

    try:
        summary, stopped = run_stoppable(chaos)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if stopped is not None:
        return stopped
    brief = {k: v for k, v in summary.items() if k not in ("kills", "status")}
    print(json.dumps(brief, indent=2))
    print(f"summary: {summary['out_dir']}/summary.json", file=sys.stderr)
    return 0 if summary["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
