"""Chess data benchmarks: the PGN -> TFRecord Beam job against bare python-chess.

    python -m bench.data pgn-job [--input F] [--games 300] [--workers 2] \
        [--legal_actions store omit] [--rounds 1]                            # headline
    python -m bench.data bare --input F
    python -m bench.data job --input F [--workers 2] [--legal_actions store|omit]

``bare``: ``chess.pgn.read_game`` + pushing every mainline move, one process (the
floor the job's encoding and writing add to). ``job``: ``beam_jobs.pgn_to_tfrecord``
on the DirectRunner (multi_processing for workers > 1), wall clock including start-up.
``pgn-job`` runs both side by side on the first N games of one file, each legal-actions
mode, plus the job on 2 games (its start-up), and prints games/s end to end and net of
start-up, and each mode's ratio to bare.
"""

from __future__ import annotations

import io
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

from bench import machine

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIXTURE = os.path.join(REPO_ROOT, "fixtures", "chess", "games.pgn")


def _default_input() -> str:
    from configs.paths import chess_corpus

    path = chess_corpus("valid-000.pgn.xz")
    return path if os.path.exists(path) else FIXTURE


def run_bare(paths: list[str]) -> dict:
    import chess.pgn

    from beam_jobs import pgn_io

    games = positions = 0
    start = time.perf_counter()
    for path in paths:
        with pgn_io.open_decompressed(path) as raw:
            text = io.TextIOWrapper(raw, encoding="utf-8", errors="replace")
            while (game := chess.pgn.read_game(text)) is not None:
                board = game.board()
                for move in game.mainline_moves():
                    board.push(move)
                    positions += 1
                games += 1
    seconds = time.perf_counter() - start
    return {"run": "bare", "games": games, "positions": positions, "seconds": round(seconds, 2)}


def run_job(paths: list[str], workers: int, legal: str, view: str = "single") -> dict:
    with tempfile.TemporaryDirectory() as out:
        cmd = [sys.executable, "-m", "beam_jobs.pgn_to_tfrecord"]
        cmd += [a for p in paths for a in ("--input", p)]
        cmd += ["--output_dir", out, "--view", view, "--legal_actions", legal]
        cmd += ["--validation", "none", f"--direct_num_workers={workers}"]
        if workers > 1:
            cmd += ["--direct_running_mode=multi_processing"]
        start = time.perf_counter()
        subprocess.run(
            cmd, cwd=REPO_ROOT, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        seconds = time.perf_counter() - start
        with open(os.path.join(out, "stats.json")) as f:
            stats = json.load(f)
    return {
        "run": f"job {legal}",
        "workers": workers,
        "legal_actions": legal,
        "view": view,
        "games": stats["games_kept"],
        "positions": stats["positions"],
        "seconds": round(seconds, 2),
    }


def first_games(src: str, n: int, dst: str) -> int:
    """Writes the first ``n`` games of ``src`` (any compression) as plain PGN; returns
    how many it wrote."""
    from beam_jobs import pgn_io

    count = 0
    with pgn_io.open_decompressed(src) as raw, open(dst, "w", encoding="utf-8") as out:
        for line in io.TextIOWrapper(raw, encoding="utf-8", errors="replace"):
            if line.startswith("[Event "):
                count += 1
                if count > n:
                    return n
            out.write(line)
    return count


def _rates(row: dict) -> dict:
    row["games_per_s"] = round(row["games"] / row["seconds"], 1)
    row["positions_per_s"] = round(row["positions"] / row["seconds"], 1)
    return row


def _one_args(p, job: bool):
    p.add_argument("--input", action="append", required=True)
    if job:
        p.add_argument("--workers", type=int, default=2)
        p.add_argument("--legal_actions", choices=("store", "omit"), default="store")
        p.add_argument("--view", default="single")


def bare(args) -> dict:
    """Bare python-chess: read every game and push its moves, one process."""
    machine.header("data bare", "python-chess read_game + push, 1 process")
    row = _rates(run_bare(args.input))
    row["load1_after"] = machine.load1()
    print(json.dumps(row), flush=True)
    return row


def job(args) -> dict:
    """The PGN -> TFRecord Beam job, wall clock including start-up."""
    machine.header(
        "data job",
        f"--legal_actions {args.legal_actions}, {args.workers} worker(s), view {args.view}",
    )
    row = _rates(run_job(args.input, args.workers, args.legal_actions, args.view))
    row["load1_after"] = machine.load1()
    print(json.dumps(row), flush=True)
    return row


def _pgn_job_args(p):
    p.add_argument("--input", default=None, help="default: valid-000.pgn.xz, else the fixtures")
    p.add_argument("--games", type=int, default=300, help="first N games of --input")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--legal_actions", nargs="+", default=["store", "omit"])
    p.add_argument("--view", default="single")
    p.add_argument("--rounds", type=int, default=1)


def pgn_job(args) -> dict:
    """The job in each legal-actions mode against bare python-chess, side by side.

    Per round: bare, the job in each ``--legal_actions`` mode, and the job on 2 games
    (start-up: Python, TensorFlow and Beam's worker processes). Medians over rounds.
    ``net`` rates subtract the start-up run's seconds. ``store`` (the default) writes
    every position's legal actions, generated by python-chess's legal move generator;
    ``omit`` leaves them out (readers rebuild them from the observation)."""
    src = args.input or _default_input()
    with tempfile.TemporaryDirectory() as tmp:
        pgn, tiny = os.path.join(tmp, "games.pgn"), os.path.join(tmp, "two.pgn")
        games = first_games(src, args.games, pgn)
        first_games(src, 2, tiny)
        machine.header(
            "data pgn-job",
            f"{games} games of {os.path.basename(src)}, {args.workers} workers, view "
            f"{args.view}, --legal_actions {' and '.join(args.legal_actions)}, "
            f"{args.rounds} round(s)",
        )
        runs: dict[str, list[dict]] = {}
        for _ in range(args.rounds):
            for name, fn in (
                [("bare", lambda: run_bare([pgn]))]
                + [
                    (f"job {m}", lambda m=m: run_job([pgn], args.workers, m, args.view))
                    for m in args.legal_actions
                ]
                + [("start-up", lambda: run_job([tiny], args.workers, "omit", args.view))]
            ):
                row = _rates(fn())
                runs.setdefault(name, []).append(row)
                print(json.dumps({"name": name, **row, "load1": machine.load1()}), flush=True)
    med = {name: statistics.median(r["seconds"] for r in rows) for name, rows in runs.items()}
    startup = med.pop("start-up")
    summary = {"games": games, "start_up_s": round(startup, 2)}
    bare_rate = games / med["bare"]
    summary["bare_games_per_s"] = round(bare_rate, 1)
    for mode in args.legal_actions:
        s = med[f"job {mode}"]
        net = games / max(s - startup, 1e-9)
        summary[f"job_{mode}_games_per_s"] = round(games / s, 1)
        summary[f"job_{mode}_vs_bare"] = round(games / s / bare_rate, 3)
        summary[f"job_{mode}_net_games_per_s"] = round(net, 1)
        summary[f"job_{mode}_net_vs_bare"] = round(net / bare_rate, 3)
    if {"store", "omit"} <= set(args.legal_actions):
        summary["store_over_omit_net"] = round(
            summary["job_store_net_games_per_s"] / summary["job_omit_net_games_per_s"], 3
        )
    print(json.dumps(summary, indent=1), flush=True)
    return summary


COMMANDS = {
    "pgn-job": (_pgn_job_args, pgn_job),
    "bare": (lambda p: _one_args(p, False), bare),
    "job": (lambda p: _one_args(p, True), job),
}


def main(argv=None):
    return machine.cli("python -m bench.data", __doc__.split("\n\n")[0], COMMANDS, "pgn-job", argv)


if __name__ == "__main__":
    main()
