"""Plays matches between agents and writes the games and the results.

    python -m evaluators.match --white random --black stockfish:0 --games 4 \
        --out runs/match [--alternate-colors] [--max-plies 512]

Writes ``DIR/games.pgn`` (headers name the agents, the result and the
termination) and ``DIR/results.json`` (wins/draws/losses per agent and colour,
score with a 95% Wilson interval and the implied Elo difference). Agents are
named as for ``actors.uci`` (``random``, ``stockfish:LEVEL``, ...).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import logging
import os
import sys

import chess
import chess.pgn
from tqdm import tqdm

from actors.agents import SearchLimit, make_agent
from envs.chess.game import ChessGame, GameOutcome
from evaluators import statistics

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class GameRecord:
    """One finished game: who played which colour and how it ended."""

    white: str
    black: str
    outcome: GameOutcome
    pgn: chess.pgn.Game


def play_game(
    white,
    black,
    max_plies: int | None = 512,
    limit: SearchLimit | None = None,
    event: str = "VQM match",
    round_label: str = "1",
    fen: str | None = None,
) -> GameRecord:
    """Plays one game between two agents (objects with ``select_move``).

    An agent that raises or answers an illegal move forfeits the game; the
    reason goes to the PGN's ``Termination`` header and to the log.
    """
    game = ChessGame(fen=fen, max_plies=max_plies)
    for agent in (white, black):
        agent.new_game()
    forfeit_reason = None
    while game.outcome() is None:
        mover = white if game.board.turn == chess.WHITE else black
        try:
            move = mover.select_move(game.board.copy(), limit)
            game.push(move)
        except Exception as e:  # noqa: BLE001 - a broken agent loses, the match goes on
            forfeit_reason = f"{mover.name}: {type(e).__name__}: {e}"
            log.warning("forfeit in %s: %s", game.board.fen(), forfeit_reason)
            game.forfeit(game.board.turn)
    outcome = game.outcome()
    pgn = chess.pgn.Game.from_board(game.board)
    pgn.headers["Event"] = event
    pgn.headers["Site"] = os.uname().nodename
    pgn.headers["Date"] = datetime.date.today().strftime("%Y.%m.%d")
    pgn.headers["Round"] = round_label
    pgn.headers["White"] = white.name
    pgn.headers["Black"] = black.name
    pgn.headers["Result"] = outcome.result
    pgn.headers["Termination"] = outcome.termination.value
    pgn.headers["PlyCount"] = str(game.plies)
    if forfeit_reason:
        pgn.headers["ForfeitReason"] = forfeit_reason
    return GameRecord(white.name, black.name, outcome, pgn)


def _labels(white_spec: str, black_spec: str) -> tuple[str, str]:
    """Distinct agent labels, even when both sides use the same spec."""
    if white_spec != black_spec:
        return white_spec, black_spec
    return f"{white_spec}#1", f"{black_spec}#2"


def tally(records: list[GameRecord], labels: list[str]) -> dict:
    """Per-agent results by colour and in total, with intervals."""
    counts = {label: {color: [0, 0, 0] for color in ("as_white", "as_black")} for label in labels}
    for rec in records:
        score = rec.outcome.score_for(chess.WHITE)
        for label, color, sign in ((rec.white, "as_white", 1), (rec.black, "as_black", -1)):
            s = sign * score
            counts[label][color][0 if s > 0 else (1 if s == 0 else 2)] += 1
    out = {}
    for label, by_color in counts.items():
        total = [sum(by_color[c][i] for c in by_color) for i in range(3)]
        out[label] = {
            "as_white": statistics.summarize(*by_color["as_white"]),
            "as_black": statistics.summarize(*by_color["as_black"]),
            "total": statistics.summarize(*total),
        }
    return out


def run_match(
    white_spec: str,
    black_spec: str,
    games: int,
    out_dir: str,
    alternate_colors: bool = False,
    max_plies: int | None = 512,
    progress: bool = True,
) -> dict:
    """Plays ``games`` games and writes games.pgn and results.json into ``out_dir``."""
    if games < 1:
        raise ValueError(f"--games must be >= 1, got {games}")
    os.makedirs(out_dir, exist_ok=True)
    white_label, black_label = _labels(white_spec, black_spec)
    first = make_agent(white_spec)
    second = make_agent(black_spec)
    first.name, second.name = white_label, black_label
    records: list[GameRecord] = []
    pgn_path = os.path.join(out_dir, "games.pgn")
    try:
        with (
            open(pgn_path, "w", encoding="utf-8") as pgn_file,
            tqdm(
                total=games,
                desc=f"{white_label} vs {black_label}",
                unit="game",
                disable=not progress,
                file=sys.stderr,
            ) as bar,
        ):
            for i in range(games):
                swap = alternate_colors and i % 2 == 1
                white, black = (second, first) if swap else (first, second)
                rec = play_game(white, black, max_plies=max_plies, round_label=str(i + 1))
                records.append(rec)
                print(rec.pgn, file=pgn_file, end="\n\n", flush=True)
                summary = tally(records, [white_label, black_label])[white_label]["total"]
                bar.set_postfix(W=summary["wins"], D=summary["draws"], L=summary["losses"])
                bar.update()
    finally:
        first.close()
        second.close()
    terminations: dict[str, int] = {}
    for rec in records:
        key = rec.outcome.termination.value
        terminations[key] = terminations.get(key, 0) + 1
    results = {
        "white": white_label,
        "black": black_label,
        "games": len(records),
        "alternate_colors": alternate_colors,
        "max_plies": max_plies,
        "pgn": os.path.abspath(pgn_path),
        "terminations": terminations,
        "agents": tally(records, [white_label, black_label]),
        "interval": "95% Wilson score interval; Elo difference from the score",
    }
    with open(os.path.join(out_dir, "results.json"), "w", encoding="utf-8") as f:
        json.dump(results, f, indent=2)
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Play a match between two agents.")
    parser.add_argument("--white", required=True, help="agent spec, e.g. random or stockfish:0")
    parser.add_argument("--black", required=True, help="agent spec")
    parser.add_argument("--games", type=int, default=2)
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument(
        "--alternate-colors", action="store_true", help="swap colours every other game"
    )
    parser.add_argument(
        "--max-plies", type=int, default=512, help="adjudicate a draw after this many plies"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        results = run_match(
            args.white,
            args.black,
            args.games,
            args.out,
            alternate_colors=args.alternate_colors,
            max_plies=args.max_plies,
            progress=not args.quiet,
        )
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for label, res in results["agents"].items():
        t = res["total"]
        print(
            f"{label}: +{t['wins']} ={t['draws']} -{t['losses']}  score {t['score']:.3f} "
            f"(95% CI {t['score_ci95'][0]:.3f}-{t['score_ci95'][1]:.3f})"
        )
    print(f"games: {results['pgn']}")
    print(f"results: {os.path.abspath(os.path.join(args.out, 'results.json'))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
