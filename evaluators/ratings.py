"""Elo ratings of many players from all their games, with bootstrap intervals.

    python -m evaluators.ratings --pgn runs/suite/pgn/a.pgn [--pgn ...] \
        --anchor stockfish_elo1350=1350 [--bootstrap 200] [--seed 0] [--out ratings.json]

One Bradley-Terry (logistic Elo) maximum-likelihood fit over every game, so
players who never met are rated through common opponents. A draw counts as half
a win for each side, as Ordo does (BayesElo instead fits a separate draw
parameter); the colour advantage is not modelled, so play each pairing with
both colours. The fit is ``choix.ilsr_pairwise_dense`` on the matrix of points
scored (``points[i, j]``: points ``i`` took from ``j``, fractional with draws);
its natural-log strengths become Elo by ``400 / ln 10``. Ratings are shifted so
that the anchor has exactly its stated Elo; intervals are percentile bootstrap
95% intervals (games resampled with replacement, the fit repeated), relative to
the anchor (the anchor's own interval is its rating).

Perfect scores: a player (or a group of players) that won, or lost, every game
against the rest has no finite maximum-likelihood rating. The regularisation
``alpha`` (a small rate added between every pair of players in choix's
spectral algorithm) keeps the fit finite, but the value is then set by
``alpha`` and the number of games, not by the data: such players have
``"bounded": false`` and their rating (and interval) is only a bound. Formally
a rating is bounded when the player and the anchor are in one strongly
connected component of the graph "scored at least half a point against".
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Iterable, Sequence
from typing import NamedTuple

import chess.pgn
import choix
import numpy as np

from evaluators.pgn_files import open_pgn

ELO_PER_NAT = 400.0 / math.log(10.0)
PGN_SCORES = {"1-0": 1.0, "1/2-1/2": 0.5, "0-1": 0.0}
DEFAULT_ALPHA = 1e-3


class GameResult(NamedTuple):
    """One game: player names and White's points (1, 0.5 or 0)."""

    white: str
    black: str
    score: float


def read_pgn_results(path: str) -> list[GameResult]:
    """Results of every game of a PGN file (plain or ``.xz``/``.gz``/``.bz2``/``.zst``).

    Only the headers are read (``chess.pgn.read_headers``). Raises ValueError
    naming the file and the (1-based) game number when a game's result is
    unfinished (``*``), missing or malformed, or a player name is missing.
    """
    out = []
    with open_pgn(path) as handle:
        number = 0
        while (headers := chess.pgn.read_headers(handle)) is not None:
            number += 1
            result = headers.get("Result")
            if result not in PGN_SCORES:
                raise ValueError(
                    f"{path}: game {number} has no result (Result {result!r}); "
                    f"expected one of {sorted(PGN_SCORES)}"
                )
            white, black = headers.get("White", ""), headers.get("Black", "")
            if white in ("", "?") or black in ("", "?"):
                raise ValueError(
                    f"{path}: game {number} lacks a player name (White {white!r}, Black {black!r})"
                )
            out.append(GameResult(white, black, PGN_SCORES[result]))
    return out


def fit_ratings(
    games: Iterable[Sequence],
    anchor: tuple[str, float],
    bootstrap: int = 200,
    seed: int = 0,
    alpha: float = DEFAULT_ALPHA,
) -> dict:
    """Elo of every player of ``games``, anchored so ``anchor[0]`` rates ``anchor[1]``.

    Args:
      games: (white, black, score_for_white) triples, the score 1, 0.5 or 0.
      anchor: (player name, Elo) fixing the offset of the scale.
      bootstrap: resampled refits for the 95% intervals (0: no intervals).
      seed: seed of the resampling.
      alpha: choix regularisation (see the module docstring). It pulls ratings
        together a little: 1e-3 moves a six-player ladder in 400-Elo steps with
        200 games per step by under 1 Elo; the pull grows as games get fewer.

    Returns:
      {"anchor": {"name", "elo"}, "agents": {name: {"elo", "ci95": [lo, hi] or
      None, "games", "score" (points per game), "bounded"}}, "games",
      "bootstrap", "alpha", "model"}; agents sorted by Elo, strongest first.

    Raises ValueError naming the offending game, the unknown anchor, or the
    players not connected to the anchor by any chain of games.
    """
    names, white, black, score = _index(games)
    anchor_name, anchor_elo = anchor
    if anchor_name not in names:
        raise ValueError(f"anchor {anchor_name!r} played no game; players: {sorted(names)}")
    if not math.isfinite(float(anchor_elo)):
        raise ValueError(f"anchor Elo must be finite, got {anchor_elo!r}")
    if bootstrap < 0:
        raise ValueError(f"bootstrap must be >= 0, got {bootstrap}")
    if alpha <= 0:
        raise ValueError(f"alpha must be > 0 (it keeps perfect scores finite), got {alpha}")
    a = names.index(anchor_name)
    n = len(names)
    points = _points(n, white, black, score)
    played = (points + points.T) > 0
    unconnected = [names[i] for i in np.flatnonzero(~_reach(played)[a])]
    if unconnected:
        raise ValueError(
            f"players not connected to the anchor {anchor_name!r} by any chain of games: "
            f"{sorted(unconnected)}"
        )
    reach = _reach(points > 0)
    bounded = reach[a] & reach[:, a]

    strengths = _fit(points, alpha)
    elo = (strengths - strengths[a]) * ELO_PER_NAT + float(anchor_elo)

    ci = [None] * n
    if bootstrap:
        rng = np.random.default_rng(seed)
        samples = np.full((bootstrap, n), np.nan)
        for b in range(bootstrap):
            idx = rng.integers(0, len(score), len(score))
            pts = _points(n, white[idx], black[idx], score[idx])
            connected = _reach((pts + pts.T) > 0)[a]
            s = _fit(pts, alpha, initial=strengths)
            samples[b, connected] = (s[connected] - s[a]) * ELO_PER_NAT + float(anchor_elo)
        for i in range(n):
            col = samples[:, i][~np.isnan(samples[:, i])]
            if len(col):
                ci[i] = [float(np.percentile(col, 2.5)), float(np.percentile(col, 97.5))]

    counts = np.zeros(n, dtype=int)
    np.add.at(counts, white, 1)
    np.add.at(counts, black, 1)
    agents = {}
    for i in sorted(range(n), key=lambda i: -elo[i]):
        agents[names[i]] = {
            "elo": float(elo[i]),
            "ci95": ci[i],
            "games": int(counts[i]),
            "score": float(points[i].sum() / counts[i]),
            "bounded": bool(bounded[i]),
        }
    return {
        "anchor": {"name": anchor_name, "elo": float(anchor_elo)},
        "agents": agents,
        "games": len(score),
        "bootstrap": bootstrap,
        "alpha": alpha,
        "model": "Bradley-Terry ML (choix.ilsr_pairwise_dense), draws = 1/2 win each way; "
        "percentile bootstrap 95% intervals over games",
    }


def _index(games: Iterable[Sequence]) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """Player names and per-game white index, black index and White's score."""
    names: list[str] = []
    ids: dict[str, int] = {}
    white, black, score = [], [], []
    for k, game in enumerate(games):
        try:
            w, b, s = game
        except (TypeError, ValueError):
            raise ValueError(f"game {k}: expected (white, black, score), got {game!r}") from None
        if s not in (0, 0.5, 1):
            raise ValueError(f"game {k} ({w} vs {b}): score must be 1, 0.5 or 0, got {s!r}")
        if w == b:
            raise ValueError(f"game {k}: {w!r} cannot play itself")
        for name in (w, b):
            if name not in ids:
                ids[name] = len(names)
                names.append(name)
        white.append(ids[w])
        black.append(ids[b])
        score.append(float(s))
    if not score:
        raise ValueError("no games to rate")
    return names, np.array(white), np.array(black), np.array(score)


def _points(n: int, white: np.ndarray, black: np.ndarray, score: np.ndarray) -> np.ndarray:
    """(n, n) points matrix: ``[i, j]`` = points ``i`` scored against ``j``."""
    points = np.zeros((n, n))
    np.add.at(points, (white, black), score)
    np.add.at(points, (black, white), 1.0 - score)
    return points


def _reach(adjacency: np.ndarray) -> np.ndarray:
    """Boolean (n, n) reachability (transitive closure, reflexive) of a directed graph."""
    reach = adjacency | np.eye(len(adjacency), dtype=bool)
    while True:
        step = (reach.astype(np.int64) @ reach.astype(np.int64)) > 0
        if (step == reach).all():
            return reach
        reach = step


def _fit(points: np.ndarray, alpha: float, initial: np.ndarray | None = None) -> np.ndarray:
    """Natural-log Bradley-Terry strengths (mean zero) of a points matrix."""
    return choix.ilsr_pairwise_dense(
        points, alpha=alpha, initial_params=initial, max_iter=10_000, tol=1e-8
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Elo ratings from PGN games.")
    parser.add_argument("--pgn", action="append", required=True, help="PGN file (repeatable)")
    parser.add_argument("--anchor", required=True, help="NAME=ELO, e.g. stockfish_elo1350=1350")
    parser.add_argument("--bootstrap", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--alpha", type=float, default=DEFAULT_ALPHA)
    parser.add_argument("--out", help="write the ratings as JSON here")
    args = parser.parse_args(argv)
    name, sep, value = args.anchor.rpartition("=")
    try:
        if not sep or not name:
            raise ValueError(f"--anchor must be NAME=ELO, got {args.anchor!r}")
        anchor_elo = float(value)
        games = [g for path in args.pgn for g in read_pgn_results(path)]
        ratings = fit_ratings(games, (name, anchor_elo), args.bootstrap, args.seed, args.alpha)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for player, r in ratings["agents"].items():
        ci = r["ci95"]
        ci_text = f"[{ci[0]:7.1f}, {ci[1]:7.1f}]" if ci else "[   n/a ]"
        flag = "" if r["bounded"] else "  (perfect score: unbounded)"
        print(
            f"{r['elo']:7.1f} {ci_text}  {player}  games {r['games']}  score {r['score']:.3f}{flag}"
        )
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            json.dump(ratings, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
