"""Chess encoding benchmark: encode + legal-mask throughput against bare python-chess.

    python -m bench.encoding mask [--positions 5000] [--repeats 3]     # headline

Positions come from real games (``chess/valid-fics-000.pgn.xz`` of the data root)
when present, else from seeded random games. For each position it times:
  bare:     list(board.legal_moves)                       (python-chess floor)
  mask:     actions.legal_mask(board)                     (movegen + encoding)
  obs+mask: observation.encode_observation + legal_mask   (what an env step costs)
and prints medians over repeats in positions/s and the ratios to bare.
"""

from __future__ import annotations

import json
import lzma
import os
import random
import statistics
import time

from bench import machine


def load_positions(n: int):
    import chess
    import chess.pgn

    from configs.paths import chess_corpus

    shared = chess_corpus("valid-fics-000.pgn.xz")  # under the data root (configs/paths.py)
    boards: list[chess.Board] = []
    if os.path.exists(shared):
        with lzma.open(shared, "rt", encoding="utf-8") as f:
            while len(boards) < n and (game := chess.pgn.read_game(f)) is not None:
                board = game.board()
                for move in game.mainline_moves():
                    boards.append(board.copy(stack=False))
                    board.push(move)
        return boards[:n], f"real games ({os.path.basename(shared)})"
    rng = random.Random(0)
    while len(boards) < n:
        board = chess.Board()
        while not board.is_game_over() and len(boards) < n:
            boards.append(board.copy(stack=False))
            board.push(rng.choice(list(board.legal_moves)))
    return boards, "seeded random games"


def _rate(fn, boards, repeats) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        for b in boards:
            fn(b)
        times.append(time.perf_counter() - t)
    return len(boards) / statistics.median(times)


def _mask_args(p):
    p.add_argument("--positions", type=int, default=5000)
    p.add_argument("--repeats", type=int, default=3)


def mask(args) -> dict:
    """Positions/s of legal_mask and encode_observation + legal_mask against bare python-chess.

    Medians of ``--repeats`` passes over the same positions; one process, one thread."""
    from envs.chess import actions, observation

    boards, source = load_positions(args.positions)
    machine.header(
        "encoding mask", f"{len(boards)} positions from {source}, median of {args.repeats}"
    )
    rates = {
        "bare list(legal_moves)": _rate(lambda b: list(b.legal_moves), boards, args.repeats),
        "legal_mask": _rate(actions.legal_mask, boards, args.repeats),
        "encode_observation+mask": _rate(
            lambda b: (observation.encode_observation(b, 0), actions.legal_mask(b)),
            boards,
            args.repeats,
        ),
    }
    bare = rates["bare list(legal_moves)"]
    print(f"{'variant':<28}{'positions/s':>14}{'vs bare':>10}")
    for name, r in rates.items():
        print(f"{name:<28}{r:>14,.0f}{r / bare:>10.2f}")
    row = {name: round(r) for name, r in rates.items()}
    row.update({f"{name} vs bare": round(r / bare, 3) for name, r in rates.items()})
    print(json.dumps(row), flush=True)
    return row


COMMANDS = {"mask": (_mask_args, mask)}


def main(argv=None):
    return machine.cli("python -m bench.encoding", __doc__.split("\n\n")[0], COMMANDS, "mask", argv)


if __name__ == "__main__":
    main()
