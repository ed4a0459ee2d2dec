"""The machine line every harness prints, and the small CLI scaffold they share."""

from __future__ import annotations

import argparse
import os
import platform
from collections.abc import Callable


def describe() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, load1 {load:.2f}"


def load1() -> float:
    return round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else float("nan")


def steal_seconds() -> float:
    """CPU time this virtual machine's vCPUs have lost to the hypervisor since boot
    (``steal`` of ``/proc/stat``, summed over CPUs, in seconds); NaN where unknown.
    The difference over a timed segment says how much of it other guests took."""
    try:
        with open("/proc/stat", encoding="utf-8") as f:
            fields = f.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def header(area: str, mode: str, jax_info: bool = False) -> None:
    """Prints ``machine: ...`` and ``mode: ...`` (what the figures below were measured as)."""
    line = describe()
    if jax_info:
        import jax

        line += f", jax {jax.__version__} {jax.devices()[0]}"
    print(f"machine: {line}", flush=True)
    print(f"mode: {area} {mode}", flush=True)


Command = tuple[Callable[[argparse.ArgumentParser], None], Callable[[argparse.Namespace], object]]


def cli(
    prog: str,
    description: str,
    commands: dict[str, Command],
    headline: str,
    argv: list[str] | None,
):
    """``prog SUBCOMMAND [options]``; no subcommand runs ``headline`` at its defaults.

    ``commands``: name -> (add its arguments to a parser, run it with the parsed args).
    """
    parser = argparse.ArgumentParser(
        prog=prog,
        description=description + f"\n\nWithout a subcommand: the headline, `{headline}`.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", metavar="{" + ",".join(commands) + "}")
    for name, (add_arguments, run) in commands.items():
        doc = (run.__doc__ or "").strip()
        p = sub.add_parser(
            name,
            help=doc.split("\n\n")[0].replace("\n", " "),
            description=doc,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        add_arguments(p)
        p.set_defaults(_run=run)
    args = parser.parse_args(argv)
    if args.command is None:
        args = parser.parse_args([headline])
    return args._run(args)
