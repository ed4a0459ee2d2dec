"""Encode + legal-mask throughput against bare python-chess move generation.

    .venv/bin/python bench/bench_encoding.py [--positions 20000] [--repeats 5]

Positions come from real games (``chess/valid-fics-000.pgn.xz`` of the data root)
when present, else from seeded random games. For each position it times:
  bare:     list(board.legal_moves)                       (python-chess floor)
  mask:     actions.legal_mask(board)                     (movegen + encoding)
  obs+mask: observation.encode_observation + legal_mask   (what an env step costs)
and prints medians over repeats in positions/s and the ratios to bare.
"""

from __future__ import annotations

import argparse
import lzma
import os
import random
import statistics
import sys
import time

import chess
import chess.pgn

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench.machine import describe  # noqa: E402
from configs.paths import chess_corpus  # noqa: E402
from envs.chess import actions, observation  # noqa: E402

SHARED = chess_corpus("valid-fics-000.pgn.xz")  # under the data root (configs/paths.py)


def load_positions(n: int) -> tuple[list[chess.Board], str]:
    boards: list[chess.Board] = []
    if os.path.exists(SHARED):
        with lzma.open(SHARED, "rt", encoding="utf-8") as f:
            while len(boards) < n and (game := chess.pgn.read_game(f)) is not None:
                board = game.board()
                for move in game.mainline_moves():
                    boards.append(board.copy(stack=False))
                    board.push(move)
        return boards[:n], f"real games ({os.path.basename(SHARED)})"
    rng = random.Random(0)
    while len(boards) < n:
        board = chess.Board()
        while not board.is_game_over() and len(boards) < n:
            boards.append(board.copy(stack=False))
            board.push(rng.choice(list(board.legal_moves)))
    return boards, "seeded random games"


def rate(fn, boards, repeats) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        for b in boards:
            fn(b)
        times.append(time.perf_counter() - t)
    return len(boards) / statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--positions", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    boards, source = load_positions(args.positions)
    print(f"machine: {describe()}")
    print(f"positions: {len(boards)} from {source}; median of {args.repeats} repeats")
    bare = rate(lambda b: list(b.legal_moves), boards, args.repeats)
    mask = rate(actions.legal_mask, boards, args.repeats)
    both = rate(
        lambda b: (observation.encode_observation(b, 0), actions.legal_mask(b)),
        boards,
        args.repeats,
    )
    print(f"{'variant':<28}{'positions/s':>14}{'vs bare':>10}")
    for name, r in (
        ("bare list(legal_moves)", bare),
        ("legal_mask", mask),
        ("encode_observation+mask", both),
    ):
        print(f"{name:<28}{r:>14,.0f}{r / bare:>10.2f}")


if __name__ == "__main__":
    main()
