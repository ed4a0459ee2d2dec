"""An opening book from real games: the positions after their first plies.

    python -m evaluators.openings --pgn fixtures/chess/games.pgn [--pgn ...] \
        --plies 8 --count 100 --max_cp 60 [--nodes 100000] [--seed 0] --out book.epd

Each game (``.pgn`` or compressed, e.g. ``.pgn.xz``) from the standard start
contributes the position after its first ``plies`` moves (6-10 keeps the
openings varied yet realistic); positions are deduplicated by EPD (so
transpositions count once), shuffled with ``seed`` and, when balancing, kept
only if Stockfish at a fixed node budget scores them within +-``max_cp``
centipawns (mate scores are dropped), until ``count`` are kept. The book is
an EPD file, one position per line::

    <epd> id "games.pgn#17"; c0 "e2e4 c7c5 ..."; ce 23;

``id`` names the source file and the game's ordinal (1-based), ``c0`` holds the
moves from the initial position in UCI, ``ce`` the Stockfish evaluation in
centipawns from the side to move (EPD convention; absent when not balanced).
``book_pairs`` turns a book into (opening, agent plays White) pairs that give
every opening to both colours.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import random
import sys
from collections.abc import Iterable, Iterator, Sequence

import chess
import chess.engine
import chess.pgn

from envs.chess.stockfish import find_stockfish
from evaluators.pgn_files import open_pgn

log = logging.getLogger(__name__)

DEFAULT_PLIES = 8
DEFAULT_MAX_CP = 60
DEFAULT_NODES = 100_000


@dataclasses.dataclass(frozen=True)
class Opening:
    """A book position.

    Attributes:
      moves: the moves from the initial position, in UCI.
      source: "FILE#N": basename of the PGN file and the game's ordinal (1-based).
      cp: Stockfish evaluation in centipawns from White's side, or None.
    """

    moves: tuple[str, ...]
    source: str
    cp: int | None = None

    def board(self) -> chess.Board:
        """The position, with the moves on the move stack."""
        board = chess.Board()
        for uci in self.moves:
            board.push_uci(uci)
        return board

    @property
    def fen(self) -> str:
        return self.board().fen()

    @property
    def epd(self) -> str:
        """Position only (placement, side, castling, en passant): the dedup key."""
        return self.board().epd()


def read_openings(paths: str | Sequence[str], plies: int = DEFAULT_PLIES) -> list[Opening]:
    """Distinct positions after the first ``plies`` plies of the games in ``paths``.

    First occurrence wins (file order). Games that are shorter, start from a
    FEN, or are a variant are skipped. Raises ValueError naming the file and
    game number of a game whose first ``plies`` moves do not parse.
    """
    if plies < 1:
        raise ValueError(f"plies must be >= 1, got {plies}")
    if isinstance(paths, str):
        paths = [paths]
    seen: set[str] = set()
    out = []
    skipped = 0
    for path in paths:
        for number, moves in _game_openings(path, plies):
            if moves is None:
                skipped += 1
                continue
            opening = Opening(tuple(m.uci() for m in moves), f"{os.path.basename(path)}#{number}")
            key = opening.epd
            if key not in seen:
                seen.add(key)
                out.append(opening)
    log.info("%d distinct openings after %d plies (%d games skipped)", len(out), plies, skipped)
    return out


class _FirstMoves(chess.pgn.BaseVisitor):
    """Collects the first ``plies`` mainline moves of a game and parses no further."""

    def __init__(self, plies: int):
        self.plies = plies

    def begin_game(self):
        self.moves: list[chess.Move] = []
        self.standard = True
        self.error: Exception | None = None

    def visit_header(self, tagname: str, tagvalue: str) -> None:
        if tagname == "FEN" or (
            tagname == "Variant" and tagvalue.lower() not in ("standard", "chess")
        ):
            self.standard = False

    def end_headers(self):
        return None if self.standard else chess.pgn.SKIP

    def begin_variation(self):
        return chess.pgn.SKIP

    def begin_parse_san(self, board: chess.Board, san: str):
        return chess.pgn.SKIP if len(self.moves) >= self.plies or self.error else None

    def visit_move(self, board: chess.Board, move: chess.Move) -> None:
        self.moves.append(move)

    def handle_error(self, error: Exception) -> None:
        self.error = error

    def result(self):
        return self


def _game_openings(path: str, plies: int) -> Iterator[tuple[int, list[chess.Move] | None]]:
    """(game number, first ``plies`` moves or None when the game is skipped)."""
    with open_pgn(path) as handle:
        number = 0
        while (game := chess.pgn.read_game(handle, Visitor=lambda: _FirstMoves(plies))) is not None:
            number += 1
            if game.error is not None:
                raise ValueError(f"{path}: game {number}: unreadable move: {game.error}")
            ok = game.standard and len(game.moves) == plies and all(game.moves)
            yield number, game.moves if ok else None


def evaluate(
    openings: Iterable[Opening],
    nodes: int = DEFAULT_NODES,
    engine_path: str | None = None,
) -> Iterator[Opening]:
    """Yields each opening with ``cp`` set: Stockfish at ``nodes`` nodes, one thread.

    The hash is cleared before every position, so an evaluation does not depend
    on the order. ``cp`` stays None for a forced mate.
    """
    with chess.engine.SimpleEngine.popen_uci(find_stockfish(engine_path)) as engine:
        engine.configure({"Threads": 1, "Hash": 16})
        for opening in openings:
            info = engine.analyse(opening.board(), chess.engine.Limit(nodes=nodes), game=object())
            yield dataclasses.replace(opening, cp=info["score"].white().score(mate_score=None))


def build_book(
    paths: str | Sequence[str],
    plies: int = DEFAULT_PLIES,
    count: int | None = 100,
    max_cp: int | None = DEFAULT_MAX_CP,
    nodes: int = DEFAULT_NODES,
    seed: int = 0,
    engine_path: str | None = None,
) -> list[Opening]:
    """Up to ``count`` (None: all) distinct openings, balanced to +-``max_cp`` (None: not).

    Candidates are shuffled with ``seed``; Stockfish evaluates them one by one
    until ``count`` are kept, so a small book from a big file is cheap. Logs a
    warning when fewer than ``count`` qualify.
    """
    if count is not None and count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    if max_cp is not None and max_cp < 0:
        raise ValueError(f"max_cp must be >= 0, got {max_cp}")
    candidates = read_openings(paths, plies)
    random.Random(seed).shuffle(candidates)
    if max_cp is None:
        book = candidates[:count]
    else:
        book = []
        for opening in evaluate(candidates, nodes, engine_path):
            if opening.cp is not None and abs(opening.cp) <= max_cp:
                book.append(opening)
                if count is not None and len(book) == count:
                    break
    if count is not None and len(book) < count:
        log.warning("only %d of the %d requested openings qualify", len(book), count)
    return book


def write_book(book: Iterable[Opening], path: str) -> None:
    """Writes the book as EPD (see the module docstring)."""
    with open(path, "w", encoding="utf-8") as f:
        for opening in book:
            board = opening.board()
            ops: dict = {"id": opening.source, "c0": " ".join(opening.moves)}
            if opening.cp is not None:
                ops["ce"] = opening.cp if board.turn == chess.WHITE else -opening.cp
            f.write(board.epd(**ops) + "\n")


def read_book(path: str) -> list[Opening]:
    """Reads a book written by ``write_book``.

    Raises ValueError naming the file and line when a line is not EPD, lacks
    ``id`` or ``c0``, or its moves do not lead to its position.
    """
    book = []
    with open(path, encoding="utf-8") as f:
        for number, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                board, ops = chess.Board.from_epd(line.strip())
                if "id" not in ops or "c0" not in ops:
                    raise ValueError("needs the id and c0 operations")
                ce = ops.get("ce")
                cp = None if ce is None else int(ce if board.turn == chess.WHITE else -ce)
                opening = Opening(tuple(str(ops["c0"]).split()), str(ops["id"]), cp)
                if opening.epd != board.epd():
                    raise ValueError(f"its moves lead to {opening.epd}, not to the position")
            except ValueError as e:
                raise ValueError(f"{path}: line {number}: {e}") from None
            book.append(opening)
    return book


def book_pairs(book: Sequence[Opening], games: int) -> list[tuple[Opening, bool]]:
    """(opening, agent plays White) for game 0 .. ``games`` - 1.

    Game ``i`` uses opening ``(i // 2) % len(book)``, the agent White in even
    games and Black in odd ones, so with an even ``games`` every opening used
    is played once with each colour; past the end of the book it starts again.
    """
    if not book:
        raise ValueError("empty opening book")
    if games < 0:
        raise ValueError(f"games must be >= 0, got {games}")
    return [(book[(i // 2) % len(book)], i % 2 == 0) for i in range(games)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Build an opening book from PGN games.")
    parser.add_argument("--pgn", action="append", required=True, help="PGN file (repeatable)")
    parser.add_argument("--plies", type=int, default=DEFAULT_PLIES, help="plies per opening")
    parser.add_argument("--count", type=int, default=100, help="openings to keep")
    parser.add_argument(
        "--max_cp",
        "--max-cp",
        dest="max_cp",
        type=int,
        default=DEFAULT_MAX_CP,
        help="keep openings Stockfish scores within +-this many centipawns",
    )
    parser.add_argument(
        "--no-balance", action="store_true", help="keep openings without evaluating them"
    )
    parser.add_argument("--nodes", type=int, default=DEFAULT_NODES, help="Stockfish nodes")
    parser.add_argument("--seed", type=int, default=0, help="shuffle seed")
    parser.add_argument("--stockfish", help="Stockfish binary (found automatically otherwise)")
    parser.add_argument("--out", required=True, help="EPD file to write")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        book = build_book(
            args.pgn,
            plies=args.plies,
            count=args.count,
            max_cp=None if args.no_balance else args.max_cp,
            nodes=args.nodes,
            seed=args.seed,
            engine_path=args.stockfish,
        )
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    write_book(book, args.out)
    print(f"{len(book)} openings -> {os.path.abspath(args.out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
