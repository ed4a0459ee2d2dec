"""Generates the shipped fixture corpus ``fixtures/chess/games.pgn`` (+ ``.pgn.xz``).

Deterministic: openings are seeded random legal moves, then Stockfish
(``Threads=1``, fixed node budget per simulated player, ``ucinewgame`` per
game) plays on; weaker simulated players also play a seeded random move now and
then. Stockfish's ``Skill Level`` is not used because it seeds from the clock.
Headers are synthesized but plausible (Event, Site, Date, Round, White, Black,
Result, WhiteElo, BlackElo, Termination, PlyCount).

  python -m beam_jobs.make_fixture_games [--games 240] [--out fixtures/chess]
"""

from __future__ import annotations

import argparse
import datetime
import lzma
import pathlib
import random

import chess
import chess.engine
import chess.pgn

STOCKFISH = "/usr/games/stockfish"
NAMES = (
    "Aldous, Bea", "Brandt, Otto", "Castillo, Inés", "Dvořák, Jan", "Eriksen, Sol",
    "Fujita, Ren", "García, Lucía", "Håkonsen, Per", "Ivanova, Mila", "Jääskeläinen, Aino",
    "Kowalski, Piotr", "Lefèvre, Élise", "Müller, Jörg", "Nakamura, Yui", "Öztürk, Emre",
    "Petrov, Sasha", "Quinn, Maeve", "Rossi, Chiara", "Sørensen, Nils", "Tanaka, Kenji",
)  # fmt: skip
EVENTS = ("Fixture Open", "Synthetic Masters", "Rapid Test Cup", "Engine Club Blitz")
MAX_PLIES = 160


def _strength(rng: random.Random) -> tuple[int, int, float]:
    """(elo, stockfish nodes, random-move probability) of a simulated player."""
    elo = rng.randint(1200, 2800)
    nodes = int(40 + (elo - 1200) / 1600 * 760)
    blunder = max(0.0, 0.15 - (elo - 1200) / 1600 * 0.15)
    return elo, nodes, blunder


def play_game(engine: chess.engine.SimpleEngine, index: int, rng: random.Random) -> chess.pgn.Game:
    white, black = rng.sample(NAMES, 2)
    players = {chess.WHITE: _strength(rng), chess.BLACK: _strength(rng)}
    board = chess.Board()
    game_key = object()
    for _ in range(rng.randint(2, 8)):
        moves = sorted(board.legal_moves, key=lambda m: m.uci())
        board.push(rng.choice(moves))
    termination = "normal"
    while not board.is_game_over(claim_draw=True):
        if len(board.move_stack) >= MAX_PLIES:
            termination = "adjudication"
            break
        _, nodes, blunder = players[board.turn]
        if rng.random() < blunder:
            move = rng.choice(sorted(board.legal_moves, key=lambda m: m.uci()))
        else:
            move = engine.play(board, chess.engine.Limit(nodes=nodes), game=game_key).move
        board.push(move)
    outcome = board.outcome(claim_draw=True)
    result = outcome.result() if outcome else "1/2-1/2"
    game = chess.pgn.Game.from_board(board)
    date = datetime.date(2015, 1, 1) + datetime.timedelta(days=rng.randint(0, 9 * 365))
    game.headers.update(
        {
            "Event": rng.choice(EVENTS),
            "Site": "Fixture City",
            "Date": date.strftime("%Y.%m.%d"),
            "Round": str(index % 9 + 1),
            "White": white,
            "Black": black,
            "Result": result,
            "WhiteElo": str(players[chess.WHITE][0]),
            "BlackElo": str(players[chess.BLACK][0]),
            "Termination": termination if outcome is None else outcome.termination.name.lower(),
            "PlyCount": str(len(board.move_stack)),
        }
    )
    return game


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--games", type=int, default=240)
    parser.add_argument("--seed", type=int, default=20210701)
    parser.add_argument("--out", default="fixtures/chess")
    args = parser.parse_args(argv)
    rng = random.Random(args.seed)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    texts = []
    with chess.engine.SimpleEngine.popen_uci(STOCKFISH) as engine:
        engine.configure({"Threads": 1, "Hash": 16})
        for i in range(args.games):
            texts.append(str(play_game(engine, i, rng)))
    text = "\n\n".join(texts) + "\n"
    (out / "games.pgn").write_text(text, encoding="utf-8")
    (out / "games.pgn.xz").write_bytes(lzma.compress(text.encode("utf-8"), preset=9))
    print(f"wrote {args.games} games to {out}/games.pgn and games.pgn.xz")


if __name__ == "__main__":
    main()
