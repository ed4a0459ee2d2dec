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
