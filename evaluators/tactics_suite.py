"""Builds an EPD tactics suite (``bm`` opcodes) from real games, confirmed by Stockfish.

    python -m evaluators.tactics_suite --pgn data/chess/valid-000.pgn.xz \
        --pgn data/chess/valid-fics-000.pgn.xz --out evaluators/suites/valid_tactics.epd

Build it from validation games only (never from games a model trained on).
Each EPD line holds a position, ``bm`` (every best move), ``id`` (source file,
game and ply) and ``c0`` (the theme). Themes:

* ``mate1``: the side to move has a mate in one; ``bm`` lists every mating move
  (found by python-chess, exhaustively).
* ``mate2``: no mate in one, and Stockfish (every root move to depth 6) finds
  a mate in two; ``bm`` lists every first move that mates in two (at most 3,
  else the position is dropped as too easy). Candidates are
  the positions 3 plies before a game's final checkmate and positions where the
  mover has a checking move, sampled.
* ``material``: candidates are positions with a capture of an undefended piece
  or of a piece worth more than the capturer, and 1% of the others. Stockfish
  at ``--nodes`` nodes (multipv 2) rates the best move
  at least ``--margin`` centipawns above the second and at least ``--margin``
  for the mover, not as a mate, and its principal variation (``--pv_plies``
  plies) wins at least ``--min_gain`` pawns of material (P 1, N 3, B 3, R 5,
  Q 9). ``bm`` is that single move.

Each game gives at most one position per theme; positions repeat nowhere in a
suite (by EPD). The positions come from the games in file order, round-robin
over the files, after ``--min_ply`` plies.
"""

from __future__ import annotations

import argparse
import os
import random
import sys
from collections.abc import Iterator, Sequence

import chess
import chess.engine

from envs.chess.stockfish import find_stockfish
from learners.trunk.positions import round_robin

THEMES = ("mate1", "mate2", "material")
MAX_MATE2_MOVES = 3  # more first moves that mate in two: too easy to be a tactic
PIECE_VALUES = {chess.PAWN: 1, chess.KNIGHT: 3, chess.BISHOP: 3, chess.ROOK: 5, chess.QUEEN: 9}


def material(board: chess.Board, color: chess.Color) -> int:
    """``color``'s material minus the opponent's, in pawns."""
    total = 0
    for piece_type, value in PIECE_VALUES.items():
        total += value * (
            len(board.pieces(piece_type, color)) - len(board.pieces(piece_type, not color))
        )
    return total


def has_winning_capture(board: chess.Board) -> bool:
    """A cheap filter for material candidates: some capture takes a piece that is
    undefended or worth more than the capturer."""
    for move in board.generate_legal_captures():
        victim = board.piece_type_at(move.to_square)
        if victim is None:  # en passant
            continue
        attacker = board.piece_type_at(move.from_square)
        if PIECE_VALUES.get(victim, 0) > PIECE_VALUES.get(attacker, 100):
            return True
        if not board.is_attacked_by(not board.turn, move.to_square):
            return True
    return False


def mating_moves(board: chess.Board) -> list[chess.Move]:
    """Every legal move of ``board`` that checkmates at once."""
    out = []
    for move in board.legal_moves:
        if board.gives_check(move):
            board.push(move)
            if board.is_checkmate():
                out.append(move)
            board.pop()
    return out


def mate_in_two_moves(
    engine: chess.engine.SimpleEngine, board: chess.Board, depth: int = 6
) -> list[chess.Move]:
    """First moves that mate in exactly two: Stockfish rates every root move
    (multipv over all legal moves) to ``depth`` plies."""
    infos = engine.analyse(
        board, chess.engine.Limit(depth=depth), multipv=board.legal_moves.count()
    )
    return [info["pv"][0] for info in infos if "pv" in info and info["score"].relative.mate() == 2]


def wins_material(
    engine: chess.engine.SimpleEngine,
    board: chess.Board,
    nodes: int,
    margin: int,
    min_gain: int,
    pv_plies: int,
) -> chess.Move | None:
    """The single clearly best move when it wins material (see module docstring)."""
    if board.legal_moves.count() < 2:
        return None
    infos = engine.analyse(board, chess.engine.Limit(nodes=nodes), multipv=2)
    if len(infos) < 2 or any("pv" not in i or not i["pv"] for i in infos):
        return None
    best, second = (i["score"].relative for i in infos)
    if best.is_mate() or best.score() is None or best.score() < margin:
        return None
    second_cp = second.score(mate_score=100_000)
    if best.score() - second_cp < margin:
        return None
    line = board.copy(stack=False)
    for move in infos[0]["pv"][:pv_plies]:
        line.push(move)
    if material(line, board.turn) - material(board, board.turn) < min_gain:
        return None
    return infos[0]["pv"][0]


def positions_of(paths: Sequence[str], min_ply: int) -> Iterator[tuple[str, chess.Board, bool]]:
    """``(source id, board, mate follows in 3 plies)`` of each position after
    ``min_ply`` plies; one game from each file in turn. The id names the file,
    the game's ordinal in it (1-based, every game counted) and the ply (0-based)."""
    names = [os.path.basename(p) for p in paths]
    for index, ordinal, sans, result in round_robin(paths):
        if not result:
            continue
        board = chess.Board()
        boards = []
        try:
            for san in sans:
                boards.append(board.copy(stack=False))
                board.push_san(san)
        except ValueError:
            continue
        mated = board.is_checkmate()
        for ply, b in enumerate(boards):
            if ply >= min_ply:
                source = f"{names[index]} game {ordinal} ply {ply}"
                yield source, b, mated and ply == len(sans) - 3


def build(
    paths: Sequence[str],
    counts: dict[str, int],
    nodes: int = 50_000,
    margin: int = 200,
    min_gain: int = 2,
    pv_plies: int = 6,
    min_ply: int = 8,
    check_rate: float = 0.05,
    material_rate: float = 0.01,
    seed: int = 0,
    stockfish: str | None = None,
    log=print,
) -> list[str]:
    """EPD lines, ``counts[theme]`` per theme (fewer when the games run out)."""
    unknown = set(counts) - set(THEMES)
    if unknown:
        raise ValueError(f"unknown theme(s) {sorted(unknown)}; expected {THEMES}")
    rng = random.Random(seed)
    found: dict[str, list[str]] = {t: [] for t in THEMES}
    seen: set[str] = set()
    used: set[tuple[str, str]] = set()
    engine = chess.engine.SimpleEngine.popen_uci(find_stockfish(stockfish))
    engine.configure({"Threads": 1, "Hash": 16})

    def full(theme: str) -> bool:
        return len(found[theme]) >= counts.get(theme, 0)

    def add(theme: str, source: str, board: chess.Board, moves: list[chess.Move]) -> None:
        game = source.rsplit(" ply ", 1)[0]
        epd = board.epd()
        if epd in seen or (game, theme) in used:
            return
        seen.add(epd)
        used.add((game, theme))
        found[theme].append(board.epd(bm=moves, id=source, c0=theme))
        if len(found[theme]) % 25 == 0:
            log(f"{theme}: {len(found[theme])} of {counts.get(theme, 0)}")

    try:
        for scanned, (source, board, before_mate) in enumerate(positions_of(paths, min_ply)):
            if all(full(t) for t in THEMES):
                break
            if scanned % 20_000 == 0:
                log(f"{scanned} positions: " + ", ".join(f"{t} {len(found[t])}" for t in THEMES))
            mates = mating_moves(board)
            if mates:
                if not full("mate1"):
                    add("mate1", source, board, mates)
                continue
            if not full("mate2"):
                has_check = before_mate or (
                    rng.random() < check_rate
                    and any(board.gives_check(m) for m in board.legal_moves)
                )
                if has_check:
                    moves = mate_in_two_moves(engine, board)
                    if 0 < len(moves) <= MAX_MATE2_MOVES:
                        add("mate2", source, board, moves)
                        continue
            candidate = has_winning_capture(board) or rng.random() < material_rate
            if not full("material") and candidate:
                move = wins_material(engine, board, nodes, margin, min_gain, pv_plies)
                if move is not None:
                    add("material", source, board, [move])
    finally:
        engine.quit()
    for theme in THEMES:
        if len(found[theme]) < counts.get(theme, 0):
            log(f"{theme}: only {len(found[theme])} of {counts[theme]} found")
    return [line for theme in THEMES for line in found[theme]]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--pgn", action="append", required=True, help="validation PGN file(s)")
    p.add_argument("--out", required=True, help="EPD file to write")
    p.add_argument("--mate1", type=int, default=200)
    p.add_argument("--mate2", type=int, default=100)
    p.add_argument("--material", type=int, default=200)
    p.add_argument("--nodes", type=int, default=50_000, help="Stockfish nodes (material)")
    p.add_argument("--margin", type=int, default=200, help="centipawns best over second")
    p.add_argument("--min_gain", type=int, default=2, help="pawns of material won")
    p.add_argument("--pv_plies", type=int, default=6)
    p.add_argument("--min_ply", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    for path in args.pgn:
        if not os.path.isfile(path):
            p.error(f"--pgn {path!r}: no such file")
    counts = {"mate1": args.mate1, "mate2": args.mate2, "material": args.material}
    for theme, n in counts.items():
        if n < 0:
            p.error(f"--{theme} must be >= 0, got {n}")
    lines = build(
        args.pgn,
        counts,
        nodes=args.nodes,
        margin=args.margin,
        min_gain=args.min_gain,
        pv_plies=args.pv_plies,
        min_ply=args.min_ply,
        seed=args.seed,
        log=lambda s: print(s, file=sys.stderr, flush=True),
    )
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    tmp = args.out + ".tmp"
    with open(tmp, "w") as f:
        f.write("".join(line + "\n" for line in lines))
    os.replace(tmp, args.out)
    print(f"wrote {len(lines)} positions to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
