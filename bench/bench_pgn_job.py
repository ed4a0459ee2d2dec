"""Throughput of the PGN -> TFRecord job versus bare python-chess.

  python bench/bench_pgn_job.py bare --input data/chess/train-003.pgn.xz
  python bench/bench_pgn_job.py job --input ... --workers 2 [--legal_actions store|omit] [--view single]

``bare``: ``chess.pgn.read_game`` + pushing every mainline move, one process
(the floor our encoding and writing add to). ``job``: the Beam job on the
DirectRunner (multi_processing mode for workers > 1), wall clock including
start-up. Prints one JSON line with games/s, positions/s, load and CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]


def machine() -> dict:
    model = "unknown"
    with open("/proc/cpuinfo") as f:
        for line in f:
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    return {"cpu": model, "cores": os.cpu_count(), "load_1m": round(os.getloadavg()[0], 2)}


def bare(paths: list[str]) -> dict:
    import chess.pgn

    sys.path.insert(0, str(REPO_ROOT))
    from beam_jobs import pgn_io

    games = positions = 0
    start = time.perf_counter()
    for path in paths:
        with pgn_io.open_decompressed(path) as raw:
            import io

            text = io.TextIOWrapper(raw, encoding="utf-8", errors="replace")
            while True:
                game = chess.pgn.read_game(text)
                if game is None:
                    break
                board = game.board()
                for move in game.mainline_moves():
                    board.push(move)
                    positions += 1
                games += 1
    seconds = time.perf_counter() - start
    return {"mode": "bare", "games": games, "positions": positions, "seconds": round(seconds, 2)}


def job(paths: list[str], workers: int, legal: str, view: str) -> dict:
    with tempfile.TemporaryDirectory() as out:
        cmd = [sys.executable, "-m", "beam_jobs.pgn_to_tfrecord"]
        cmd += [a for p in paths for a in ("--input", p)]
        cmd += [
            "--output_dir",
            out,
            "--view",
            view,
            "--legal_actions",
            legal,
            "--validation",
            "none",
        ]
        cmd += [f"--direct_num_workers={workers}"]
        if workers > 1:
            cmd += ["--direct_running_mode=multi_processing"]
        start = time.perf_counter()
        subprocess.run(
            cmd, cwd=REPO_ROOT, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        seconds = time.perf_counter() - start
        stats = json.loads((pathlib.Path(out) / "stats.json").read_text())
    return {
        "mode": "job",
        "workers": workers,
        "legal_actions": legal,
        "view": view,
        "games": stats["games_kept"],
        "positions": stats["positions"],
        "seconds": round(seconds, 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("mode", choices=("bare", "job"))
    parser.add_argument("--input", action="append", required=True)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--legal_actions", choices=("store", "omit"), default="store")
    parser.add_argument("--view", default="single")
    args = parser.parse_args()
    before = machine()
    if args.mode == "bare":
        result = bare(args.input)
    else:
        result = job(args.input, args.workers, args.legal_actions, args.view)
    result["games_per_s"] = round(result["games"] / result["seconds"], 1)
    result["positions_per_s"] = round(result["positions"] / result["seconds"], 1)
    result["machine_before"] = before
    result["load_1m_after"] = round(os.getloadavg()[0], 2)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
