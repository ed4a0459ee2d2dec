"""Launch the chess program: every stage, or one stage by name.

    python -m pipeline.launch --config configs/pipeline.py:cpu_small --launcher local
    python -m pipeline.launch --config configs/pipeline.py:cpu_small --launcher ray \
        [--ray_address auto] [--stage state_vqvae] [--set transition.num_steps=2000]

Every node logs where it is (``WORKDIR/logs/NODE.log`` locally, Ray's logs on a
cluster); Ctrl-C or SIGTERM stops all nodes (exit status 130 or 143). Learners resume from their checkpoints and the
replay servers restore their tables, so rerunning the same command continues.
"""

from __future__ import annotations

import argparse
import ast
import json
import logging
import sys

from configs.loading import set_field
from evaluators.suite import load_config
from pipeline.launchers import LAUNCHERS, launch
from pipeline.signals import EXIT_SIGTERM, Terminated
from pipeline.stages import PROGRAM_STAGES, build_program


def _parse_value(text: str):
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def add_program_arguments(parser: argparse.ArgumentParser) -> None:
    """--config, --launcher, --stage, --ray_address, --set (shared with ``pipeline.chaos``)."""
    parser.add_argument("--config", required=True, help="FILE.py[:ARG]")
    parser.add_argument("--launcher", choices=LAUNCHERS, default="local")
    parser.add_argument(
        "--stage",
        action="append",
        choices=PROGRAM_STAGES,
        default=None,
        help="run only these stages (repeatable); default: all",
    )
    parser.add_argument("--ray_address", default=None, help="join a Ray cluster (e.g. auto)")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config field, e.g. transition.num_steps=100",
    )


def program_from_args(args: argparse.Namespace):
    """The program of ``--config``, ``--set`` and ``--stage``; ValueError naming the input."""
    try:
        config = load_config(args.config)
        for item in args.set:
            key, eq, value = item.partition("=")
            if not eq:
                raise ValueError(f"--set {item!r} is not KEY=VALUE")
            set_field(config, key, _parse_value(value))
        return build_program(config, tuple(args.stage or PROGRAM_STAGES))
    except (OSError, ValueError, KeyError, AttributeError) as e:
        raise ValueError(f"{args.config}: {e}") from e


def prepare_launch(args: argparse.Namespace):
    """Logging set up, then ``(program, launcher kwargs)`` from the parsed arguments;
    ``(None, None)`` after printing the error when the config or a stage is bad."""
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    try:
        program = program_from_args(args)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return None, None
    return program, ({"address": args.ray_address} if args.launcher == "ray" else {})


def run_stoppable(run):
    """``(run(), None)``, or ``(None, exit status)`` after SIGTERM (143) or Ctrl-C (130)
    stopped the program, with the line saying so on stderr."""
    try:
        return run(), None
    except Terminated:
        print("terminated (SIGTERM); all nodes stopped", file=sys.stderr)
        return None, EXIT_SIGTERM
    except KeyboardInterrupt:
        print("interrupted; all nodes stopped", file=sys.stderr)
        return None, 130


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_program_arguments(parser)
    args = parser.parse_args(argv)
    program, kwargs = prepare_launch(args)
    if program is None:
        return 2
    status, stopped = run_stoppable(lambda: launch(program, args.launcher, **kwargs))
    if stopped is not None:
        return stopped
    print(json.dumps(status, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
