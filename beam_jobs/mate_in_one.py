"""Mate-in-one examples from games: one-move PGN games that end in checkmate.

    python -m beam_jobs.mate_in_one --pgn games.pgn [--pgn ...] --out mates.pgn \
        [--max_per_game 8] [--max_moves 1] [--max_examples N]

Human master games almost never reach a mate (8 positions with a mate in one in
1,000 games of ``train-002``), so a reward head trained on them never sees one.
This tool scans every position of the given games (``.pgn`` or compressed; games
from a FEN start too) and, for each position where the side to move has a mate
in one, writes one game per mating move: ``SetUp``/``FEN`` headers with the
position, the mating move, and the result. ``beam_jobs.pgn_to_tfrecord
--fen_starts --min_plies 1`` turns them into one-step trajectories (policy target: the mate;
value and reward: the win), ready to mix with the game trajectories.

Positions are deduplicated by EPD over all inputs. Build the examples from
training games (or from games the agents played), never from validation games.
"""

from __future__ import annotations

import argparse
import io
import random
import sys
from collections.abc import Iterable, Iterator

import chess
import chess.pgn

from beam_jobs import pgn_io


def mating_moves(board: chess.Board) -> list[chess.Move]:
    """The legal moves of ``board`` that give checkmate, in python-chess order."""
    found = []
    for move in board.legal_moves:
        if board.gives_check(move):
            board.push(move)
            mate = board.is_checkmate()
            board.pop()
            if mate:
                found.append(move)
    return found


def mate_examples(
    games: Iterable[chess.pgn.Game],
    source: str,
    max_per_game: int | None = None,
    max_moves: int | None = None,
    seed: int = 0,
) -> Iterator[tuple[chess.Board, chess.Move, str]]:
    """(position, mating move, "source#game:ply") for every position of ``games``
    with a mate in one: at most ``max_per_game`` positions per game (the last
    ones) and ``max_moves`` mating moves per position (a seeded sample)."""
    rng = random.Random(seed)
    for number, game in enumerate(games, 1):
        board = game.board()
        found = []
        moves = list(game.mainline_moves())
        for ply in range(len(moves) + 1):  # every position, the final one too
            mates = mating_moves(board)
            if mates:
                found.append((board.copy(stack=False), mates, ply))
            if ply < len(moves):
                board.push(moves[ply])
        if max_per_game is not None:
            found = found[-max_per_game:]
        for position, mates, ply in found:
            if max_moves is not None and len(mates) > max_moves:
                mates = rng.sample(mates, max_moves)
            for move in mates:
                yield position, move, f"{source}#{number}:{ply}"


def example_game(board: chess.Board, move: chess.Move, site: str) -> chess.pgn.Game:
    """A PGN game from ``board`` (SetUp/FEN headers) with the one mating ``move``."""
    game = chess.pgn.Game.from_board(board)
    game.headers["Event"] = "mate in one"
    game.headers["Site"] = site
    game.add_main_variation(move)
    game.headers["Result"] = "1-0" if board.turn == chess.WHITE else "0-1"
    return game


def read_games(path: str) -> Iterator[chess.pgn.Game]:
    """The games of ``path``; ValueError naming the file and game for a bad move."""
    with io.TextIOWrapper(pgn_io.open_decompressed(path), encoding="utf-8", errors="replace") as f:
        number = 0
        while (game := chess.pgn.read_game(f)) is not None:
            number += 1
            if game.errors:
                raise ValueError(f"{path}: game {number} does not parse: {game.errors[0]}")
            yield game


def write_examples(
    paths: list[str],
    out: str,
    max_per_game: int | None,
    max_examples: int | None,
    max_moves: int | None = None,
) -> dict:
    """Writes ``out``; returns counts (games, positions, examples)."""
    seen: set[str] = set()
    counts = {"games": 0, "positions": 0, "examples": 0}
    with open(out, "w", encoding="utf-8") as handle:
        for path in paths:
            games = read_games(path)

            def counted(games=games):
                for game in games:
                    counts["games"] += 1
                    yield game

            for board, move, site in mate_examples(counted(), path, max_per_game, max_moves):
                key = board.epd()
                if key + move.uci() in seen:
                    continue
                if key not in seen:
                    counts["positions"] += 1
                    seen.add(key)
                seen.add(key + move.uci())
                print(example_game(board, move, site), file=handle, end="\n\n")
                counts["examples"] += 1
                if max_examples is not None and counts["examples"] >= max_examples:
                    return counts
    return counts


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pgn", action="append", required=True, help="PGN file (repeatable)")
    parser.add_argument("--out", required=True, help="PGN file to write")
    parser.add_argument(
        "--max_per_game", type=int, default=None, help="keep a game's last N mate positions"
    )
    parser.add_argument(
        "--max_moves", type=int, default=None, help="mating moves per position (seeded sample)"
    )
    parser.add_argument("--max_examples", type=int, default=None, help="stop after N examples")
    args = parser.parse_args(argv)
    counts = write_examples(
        args.pgn, args.out, args.max_per_game, args.max_examples, args.max_moves
    )
    print(
        f"{counts['examples']} mate-in-one examples ({counts['positions']} positions) "
        f"from {counts['games']} games -> {args.out}",
        flush=True,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
