"""Match statistics: score with a 95% interval and the implied Elo difference."""

from __future__ import annotations

import math

Z95 = 1.959963984540054


def score(wins: int, draws: int, losses: int) -> float:
    """Points per game, a win 1 and a draw 1/2."""
    n = wins + draws + losses
    if n == 0:
        raise ValueError("score of zero games is undefined")
    return (wins + 0.5 * draws) / n


def score_interval(wins: int, draws: int, losses: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of the per-game score (draws count 1/2).

    Wilson's interval stays inside [0, 1] and is not degenerate for small or
    one-sided samples (e.g. 4 wins out of 4 gives about [0.51, 1.0]).
    """
    n = wins + draws + losses
    p = score(wins, draws, losses)
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def elo_difference(p: float) -> float:
    """Elo difference implied by an expected score ``p`` (+-inf at 1 and 0)."""
    if p <= 0.0:
        return -math.inf
    if p >= 1.0:
        return math.inf
    return -400.0 * math.log10(1.0 / p - 1.0)


def summarize(wins: int, draws: int, losses: int) -> dict:
    """Counts, score, its 95% interval and the Elo difference with its interval."""
    n = wins + draws + losses
    out = {"games": n, "wins": wins, "draws": draws, "losses": losses}
    if n == 0:
        return out
    p = score(wins, draws, losses)
    lo, hi = score_interval(wins, draws, losses)
    out.update(
        score=p,
        score_ci95=[lo, hi],
        elo_diff=_finite(elo_difference(p)),
        elo_diff_ci95=[_finite(elo_difference(lo)), _finite(elo_difference(hi))],
    )
    return out


def _finite(x: float) -> float | None:
    """JSON has no infinity: report unbounded Elo as None."""
    return None if math.isinf(x) else x
