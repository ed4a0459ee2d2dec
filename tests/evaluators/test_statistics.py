"""Score intervals and Elo differences against hand-computed values."""

import math

import pytest

from evaluators import statistics


def test_score_counts_draws_half():
    assert statistics.score(3, 2, 5) == pytest.approx(0.4)


def test_wilson_all_wins_by_hand():
    z = statistics.Z95
    lo, hi = statistics.score_interval(4, 0, 0)
    assert lo == pytest.approx(1 / (1 + z * z / 4))  # = 4 / (4 + z^2)
    assert hi == pytest.approx(1.0)


def test_wilson_half_score_is_symmetric():
    lo, hi = statistics.score_interval(10, 0, 10)
    assert lo == pytest.approx(1 - hi)
    assert 0.29 < lo < 0.31  # Wilson n=20, p=0.5: [0.299, 0.701]


def test_elo_difference():
    assert statistics.elo_difference(0.75) == pytest.approx(400 * math.log10(3))
    assert statistics.elo_difference(0.5) == 0.0
    assert statistics.elo_difference(1.0) == math.inf


def test_summarize_json_friendly():
    s = statistics.summarize(2, 0, 0)
    assert s["elo_diff"] is None and s["games"] == 2
    with pytest.raises(ValueError):
        statistics.score(0, 0, 0)
