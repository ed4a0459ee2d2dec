"""Elo fits recover simulated ratings; draws, anchors, perfect scores and errors."""

from __future__ import annotations

import json
import lzma
import random

import pytest

from evaluators import ratings


def simulate(true: dict[str, float], games: int, seed: int) -> list[tuple[str, str, float]]:
    """Random pairings; White's expected score is the Elo formula, with draws."""
    rng = random.Random(seed)
    names = list(true)
    out = []
    for _ in range(games):
        white, black = rng.sample(names, 2)
        expected = 1 / (1 + 10 ** ((true[black] - true[white]) / 400))
        draw = 0.6 * min(expected, 1 - expected)
        u = rng.random()
        score = 1.0 if u < expected - draw / 2 else (0.5 if u < expected + draw / 2 else 0.0)
        out.append((white, black, score))
    return out


def test_recovers_known_elo_differences():
    true = {"a": 0.0, "b": 200.0, "c": 400.0}
    fit = ratings.fit_ratings(simulate(true, 3000, seed=1), anchor=("a", 0.0), bootstrap=200)
    agents = fit["agents"]
    assert list(agents) == ["c", "b", "a"]
    for name, elo in true.items():
        r = agents[name]
        assert r["elo"] == pytest.approx(elo, abs=40)
        assert r["ci95"][0] <= elo <= r["ci95"][1]
        assert r["bounded"]
    assert agents["a"]["ci95"] == [0.0, 0.0]
    assert 10 < agents["c"]["ci95"][1] - agents["c"]["ci95"][0] < 100
    assert sum(r["games"] for r in agents.values()) == 2 * 3000
    assert fit["games"] == 3000


def test_anchor_applied_exactly_and_shifts_everyone():
    games = simulate({"x": 0, "stockfish_elo1350": 100, "z": 300}, 600, seed=2)
    low = ratings.fit_ratings(games, ("stockfish_elo1350", 0), bootstrap=20)
    high = ratings.fit_ratings(games, ("stockfish_elo1350", 1350), bootstrap=20)
    assert high["anchor"] == {"name": "stockfish_elo1350", "elo": 1350.0}
    assert high["agents"]["stockfish_elo1350"]["elo"] == 1350.0
    for name in ("x", "z"):
        assert high["agents"][name]["elo"] == pytest.approx(low["agents"][name]["elo"] + 1350)
        assert high["agents"][name]["ci95"] == pytest.approx(
            [v + 1350 for v in low["agents"][name]["ci95"]]
        )


def test_draws_are_half_points():
    games = simulate({"anchor": 0, "strong": 300}, 400, seed=3)
    drawer = ratings.fit_ratings(games + [("anchor", "drawer", 0.5)] * 20, ("anchor", 1000))
    r = drawer["agents"]["drawer"]
    assert r["elo"] == pytest.approx(1000, abs=1)
    assert r["score"] == 0.5 and r["games"] == 20 and r["bounded"]
    # Two draws are worth exactly one win and one loss.
    with_draws = games + [("anchor", "p", 0.5)] * 6 + [("p", "strong", 0.5)] * 2
    with_wins = (
        games
        + [("anchor", "p", 1.0), ("p", "anchor", 1.0)] * 3
        + [("p", "strong", 1.0), ("p", "strong", 0.0)]
    )
    a = ratings.fit_ratings(with_draws, ("anchor", 0), bootstrap=0)["agents"]
    b = ratings.fit_ratings(with_wins, ("anchor", 0), bootstrap=0)["agents"]
    for name in ("p", "strong"):
        assert a[name]["elo"] == pytest.approx(b[name]["elo"], abs=1e-6)
    assert a["p"]["ci95"] is None


def test_perfect_score_is_finite_and_flagged():
    games = simulate({"sf0": 0, "sf1": 150}, 200, seed=4) + [("sf0", "random", 1.0)] * 10
    agents = ratings.fit_ratings(games, ("sf0", 500), bootstrap=50)["agents"]
    r = agents["random"]
    assert r["score"] == 0.0 and not r["bounded"]
    assert -2000 < r["elo"] < 500 - 400
    assert agents["sf1"]["bounded"] and agents["sf0"]["bounded"]
    assert list(agents)[-1] == "random"


def test_errors_name_the_problem():
    games = [("a", "b", 1.0), ("b", "a", 0.5), ("c", "d", 0.0)]
    with pytest.raises(ValueError, match="'nobody'"):
        ratings.fit_ratings(games, ("nobody", 0))
    with pytest.raises(ValueError, match=r"not connected.*\['c', 'd'\]"):
        ratings.fit_ratings(games, ("a", 0))
    with pytest.raises(ValueError, match="game 1 .*0.7"):
        ratings.fit_ratings([("a", "b", 1), ("a", "b", 0.7)], ("a", 0))
    with pytest.raises(ValueError, match="cannot play itself"):
        ratings.fit_ratings([("a", "a", 1)], ("a", 0))
    with pytest.raises(ValueError, match="no games"):
        ratings.fit_ratings([], ("a", 0))


PGN = """[Event "t"]
[White "engine_a"]
[Black "stockfish_elo1350"]
[Result "1-0"]

1. e4 e5 2. Qh5 Nc6 3. Bc4 Nf6 4. Qxf7# 1-0

[Event "t"]
[White "stockfish_elo1350"]
[Black "engine_a"]
[Result "1/2-1/2"]

1. e4 e5 1/2-1/2

[Event "t"]
[White "stockfish_elo1350"]
[Black "engine_a"]
[Result "0-1"]

1. f3 e5 2. g4 Qh4# 0-1
"""


def test_read_pgn_results(tmp_path):
    path = tmp_path / "games.pgn"
    path.write_text(PGN, encoding="utf-8")
    expected = [
        ("engine_a", "stockfish_elo1350", 1.0),
        ("stockfish_elo1350", "engine_a", 0.5),
        ("stockfish_elo1350", "engine_a", 0.0),
    ]
    assert ratings.read_pgn_results(str(path)) == expected
    xz = tmp_path / "games.pgn.xz"
    xz.write_bytes(lzma.compress(PGN.encode("utf-8")))
    assert ratings.read_pgn_results(str(xz)) == expected


@pytest.mark.parametrize(
    "bad", ['[Result "*"]\n', "", '[Result "1-O"]\n'], ids=["star", "missing", "malformed"]
)
def test_read_pgn_results_names_file_and_game(tmp_path, bad):
    path = tmp_path / "bad.pgn"
    third = f'[White "x"]\n[Black "y"]\n{bad}\n1. e4 *\n'
    path.write_text(PGN + "\n" + third, encoding="utf-8")
    with pytest.raises(ValueError, match=r"bad\.pgn: game 4 has no result"):
        ratings.read_pgn_results(str(path))


def test_cli_writes_json(tmp_path, capsys):
    path = tmp_path / "games.pgn"
    path.write_text(PGN, encoding="utf-8")
    out = tmp_path / "ratings.json"
    argv = ["--pgn", str(path), "--anchor", "stockfish_elo1350=1350", "--out", str(out)]
    assert ratings.main(argv + ["--bootstrap", "10"]) == 0
    result = json.loads(out.read_text())
    assert result["agents"]["stockfish_elo1350"]["elo"] == 1350.0
    assert result["agents"]["engine_a"]["elo"] > 1350
    assert "engine_a" in capsys.readouterr().out
    assert ratings.main(["--pgn", str(path), "--anchor", "nobody=0"]) == 2
    assert "'nobody'" in capsys.readouterr().err
