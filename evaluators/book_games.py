"""One pairing's games from an opening book, played together in one process.

    python -m evaluators.book_games --agent SPEC --opponent SPEC --book FILE.epd \
        --games 100 [--batch 50] [--max_plies 400] --out DIR

Game ``i`` starts from book opening ``i // 2`` (``evaluators.openings.book_pairs``),
the agent White in even games and Black in odd ones, so a deterministic agent
never replays one game. Up to ``--batch`` games advance in lock-step
(``actors.batched_acting.play_games``): one ``select_moves`` call per side and
round for all of them (one network call, or one batched search, for a learned
agent). Writes ``DIR/games.pgn`` (each game from its book position, with
``SetUp`` / ``FEN`` headers and the opening in the ``Opening`` header) and
``DIR/results.json`` (the agent's W/D/L, score with its 95% interval and Elo
difference, terminations, games/s and moves/s).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import sys
import time

import chess
import chess.pgn

from actors.agents import make_agent
from actors.batched_acting import play_games
from evaluators import openings, statistics


def play_pairs(agent, opponent, pairs, max_plies: int | None):
    """``play_games`` over ``(opening, agent plays White)`` pairs, from each opening's
    position (``openings.book_pairs``); one finished game per pair."""
    return play_games(
        agent,
        opponent,
        len(pairs),
        agent_colors=[white for _, white in pairs],
        max_plies=max_plies,
        fens=[opening.board().fen() for opening, _ in pairs],
    )


def run(agent_spec, opponent_spec, book_path, games, batch, max_plies):
    book = openings.read_book(book_path)
    pairs = openings.book_pairs(book, games)
    agent, opponent = make_agent(agent_spec), make_agent(opponent_spec)
    records, counts, terminations = [], collections.Counter(), collections.Counter()
    plies = 0
    t0 = time.perf_counter()
    try:
        for start in range(0, games, batch):
            chunk = pairs[start : start + batch]
            played = play_pairs(agent, opponent, chunk, max_plies)
            for i, ((opening, white), g) in enumerate(zip(chunk, played, strict=True)):
                score = g.outcome.score_for(g.agent_color)
                counts["wins" if score > 0 else "losses" if score < 0 else "draws"] += 1
                terminations[g.outcome.termination.value] += 1
                plies += g.game.plies
                names = (agent_spec, opponent_spec) if white else (opponent_spec, agent_spec)
                records.append(game_pgn(g, opening, *names, start + i))
    finally:
        agent.close()
        opponent.close()
    seconds = time.perf_counter() - t0
    summary = statistics.summarize(counts["wins"], counts["draws"], counts["losses"])
    summary.update(
        agent=agent_spec,
        opponent=opponent_spec,
        book=os.path.abspath(book_path),
        terminations=dict(terminations),
        seconds=seconds,
        games_per_sec=games / seconds,
        moves_per_sec=plies / seconds,
        mean_plies=plies / games,
    )
    return summary, records


def game_pgn(g, opening, white: str, black: str, index: int) -> chess.pgn.Game:
    """The game from its book position (the opening moves in the headers)."""
    start = chess.Board(opening.board().fen())
    pgn = chess.pgn.Game()
    pgn.setup(start)
    node = pgn
    for move in g.game.board.move_stack:
        node = node.add_variation(move)
    pgn.headers.update(
        Event="VQM book games",
        Round=str(index + 1),
        White=white,
        Black=black,
        Result=g.outcome.result,
        Termination=g.outcome.termination.value,
        Opening=" ".join(opening.moves),
        OpeningSource=opening.source,
    )
    return pgn


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--agent", required=True)
    p.add_argument("--opponent", required=True)
    p.add_argument("--book", required=True, help="EPD opening book (evaluators.openings)")
    p.add_argument("--games", type=int, default=100)
    p.add_argument("--batch", type=int, default=50, help="games played in lock-step")
    p.add_argument("--max_plies", type=int, default=400)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    for flag in ("games", "batch", "max_plies"):
        if getattr(args, flag) < 1:
            p.error(f"--{flag} must be >= 1, got {getattr(args, flag)}")
    if not os.path.isfile(args.book):
        p.error(f"--book {args.book!r}: no such file")
    try:
        summary, records = run(
            args.agent, args.opponent, args.book, args.games, args.batch, args.max_plies
        )
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "games.pgn"), "w") as f:
        for game in records:
            print(game, file=f, end="\n\n")
    with open(os.path.join(args.out, "results.json"), "w") as f:
        json.dump(summary, f, indent=1)
    print(
        f"{args.agent} vs {args.opponent}: +{summary['wins']} ={summary['draws']} "
        f"-{summary['losses']}, score {summary['score']:.3f} "
        f"[{summary['score_ci95'][0]:.3f}, {summary['score_ci95'][1]:.3f}], "
        f"{summary['games_per_sec']:.2f} games/s, {summary['moves_per_sec']:.1f} moves/s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
