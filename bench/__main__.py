"""``python -m bench [AREA ...]``: the headline of each area (``make bench``), one process each.

Areas and their headlines (small default sizes; each harness's ``--help`` lists the rest):
encoding (``mask``), data (``pgn-job``), replay (``iterator``), search (``model``),
training (``trunk-step``), maze (``env``).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

from bench import machine

AREAS = ("encoding", "data", "replay", "search", "training", "maze")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench", description=__doc__.split("\n\n")[0])
    p.add_argument("areas", nargs="*", metavar="AREA", help=f"of {', '.join(AREAS)} (default all)")
    args = p.parse_args(argv)
    if unknown := [a for a in args.areas if a not in AREAS]:
        p.error(f"unknown area(s) {unknown}; areas: {', '.join(AREAS)}")
    args.areas = args.areas or list(AREAS)
    print(f"machine: {machine.describe()}", flush=True)
    failed, seconds = [], {}
    start = time.perf_counter()
    for area in args.areas:
        print(f"\n== python -m bench.{area}", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.call([sys.executable, "-m", f"bench.{area}"])
        seconds[area] = round(time.perf_counter() - t0, 1)
        if rc:
            failed.append(area)
    total = time.perf_counter() - start
    print(f"\nbench: {seconds}, {total:.0f} s in all, load1 {machine.load1()}", flush=True)
    if failed:
        print(f"bench: failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
