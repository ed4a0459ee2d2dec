"""Suites play every game once, resume without replaying, and write reports."""

from __future__ import annotations

import json

import pytest

from configs import eval_suites
from evaluators import suite


def test_smoke_suite_runs_resumes_and_reports(tmp_path, stockfish_path):
    pairings = suite.pairings_from_config(eval_suites.get_config("smoke"))
    pairings = [
        suite.Pairing(
            p.agent, p.opponent.replace("movetime=0.05", "movetime=0.01"), 2, group=p.group
        )
        for p in pairings
    ]
    out = tmp_path / "s"
    # First run: only the first pairing (as if interrupted after it).
    suite.run_suite(pairings[:1], str(out), workers=1, max_plies=120, progress=False)
    lines = (out / "games.jsonl").read_text().splitlines()
    assert len(lines) == 2
    # Simulate a torn write at the moment of the interruption.
    with open(out / "games.jsonl", "a") as f:
        f.write('{"pairing": "torn')
    results = suite.run_suite(pairings, str(out), workers=2, max_plies=120, progress=False)
    records = [
        json.loads(x)
        for x in (out / "games.jsonl").read_text().splitlines()
        if x.startswith('{"pairing": "random')
    ]
    keys = [(r["pairing"], r["index"]) for r in records]
    assert len(keys) == 4 and len(set(keys)) == 4  # nothing replayed
    assert {r["agent_color"] for r in records} == {"white", "black"}
    for entry in results["pairings"]:
        t = entry["total"]
        assert t["games"] == 2 and t["wins"] + t["draws"] + t["losses"] == 2
        assert entry["as_white"]["games"] == 1 and entry["as_black"]["games"] == 1
    assert any(p.endswith("vs_stockfish_level.png") for p in results["plots"])
    pgn_files = sorted((out / "pgn").iterdir())
    assert len(pgn_files) == 2 and all(f.read_text().count("[Event") == 2 for f in pgn_files)


def test_suite_config_errors():
    with pytest.raises(ValueError, match="needs an agent"):
        eval_suites.get_config("ladder")
    with pytest.raises(ValueError, match="unknown suite"):
        eval_suites.get_config("marathon")
    c = eval_suites.get_config("paper_ladder:random")
    assert [p.games for p in c.pairings] == [200] * 5
    dup = eval_suites.get_config("smoke")
    dup.pairings = [dup.pairings[0], dup.pairings[0]]
    with pytest.raises(ValueError, match="distinct names"):
        suite.pairings_from_config(dup)


def test_suite_cli_reports_bad_config(tmp_path, capsys):
    assert suite.main(["--config", str(tmp_path / "nope.py"), "--out", str(tmp_path)]) == 2
    assert "nope.py" in capsys.readouterr().err
    assert suite.main(["--config", "configs/eval_suites.py:marathon", "--out", str(tmp_path)]) == 2
    assert "unknown suite" in capsys.readouterr().err


class _CountingRandom:
    """A random agent that counts its batched calls (to see that games were batched)."""

    calls: list[int] = []

    def __init__(self, seed):
        import random

        self.name = f"counting-random-{seed}"
        self._rng = random.Random(seed)

    def new_game(self):
        pass

    def select_moves(self, boards):
        _CountingRandom.calls.append(len(boards))
        return [self._rng.choice(list(b.legal_moves)) for b in boards]

    def select_move(self, board, limit=None, stop=None):
        return self.select_moves([board])[0]

    def close(self):
        pass


def test_batched_suite_plays_games_of_a_pairing_together(tmp_path, monkeypatch):
    agents = {"a": _CountingRandom(1), "b": _CountingRandom(2)}
    monkeypatch.setattr(suite, "_agent", lambda spec: agents[spec])
    _CountingRandom.calls = []
    tasks = [suite.GameTask(suite.Pairing("a", "b", 5), i) for i in range(5)]
    units = suite.batch_tasks(tasks, 3)
    assert [u.indices for u in units] == [(0, 1, 2), (3, 4)]
    with pytest.raises(ValueError, match="games_per_batch"):
        suite.batch_tasks(tasks, 0)
    pairing = suite.Pairing("a", "b", 5)
    out = tmp_path / "batched"
    results = suite.run_suite(
        [pairing], str(out), workers=1, max_plies=40, progress=False, games_per_batch=3
    )
    assert max(_CountingRandom.calls) == 3  # up to 3 positions per call
    records = [json.loads(x) for x in (out / "games.jsonl").read_text().splitlines()]
    assert sorted(r["index"] for r in records) == [0, 1, 2, 3, 4]
    colors = {r["index"]: r["agent_color"] for r in records}
    assert colors == {0: "white", 1: "black", 2: "white", 3: "black", 4: "white"}
    assert all(r["plies"] <= 40 and "[Event" in r["pgn"] for r in records)
    assert results["pairings"][0]["total"]["games"] == 5
    # resuming plays nothing more
    _CountingRandom.calls = []
    suite.run_suite([pairing], str(out), workers=1, max_plies=40, progress=False, games_per_batch=3)
    assert _CountingRandom.calls == []


def test_reproduction_and_head_to_head_suites():
    rep = eval_suites.get_config("reproduction:6")
    pairings = suite.pairings_from_config(rep)  # distinct names
    assert len(pairings) == 8 * 2 + 1 and all(p.games == 6 for p in pairings)
    levels = {dict(p.group)["stockfish_level"] for p in pairings if "stockfish" in p.opponent}
    assert levels == {0, 5}
    assert all("simulations=100" in p.agent for p in pairings if "muzero," in p.agent)
    last = pairings[-1]
    assert "sample_moves=30" in last.agent and "sample_moves=30" in last.opponent
    h2h = suite.pairings_from_config(eval_suites.get_config("head_to_head"))
    assert len(h2h) == 8 and all(p.games == 20 for p in h2h)
    for p in h2h:
        assert "sample_moves=30" in p.agent
        # deterministic one-step agents are left as they are
        assert ("sample_moves" in p.opponent) == ("simulations=" in p.opponent)
