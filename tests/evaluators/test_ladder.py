"""The calibrated ladder: calibration with an anchor, resume, placement, errors.

A tiny ladder (random, Stockfish skill 0 at 1 and 16 nodes), four games a
pairing of at most 60 plies, from a four-opening book of the fixture games.
"""

from __future__ import annotations

import json
import os
import re
import shutil

import chess
import pytest

from actors.agents import make_agent
from configs.ladder import _rung
from configs.ladder import get_config as ladder_config
from evaluators import ladder, openings
from tests.conftest import REPO_ROOT

FIXTURE = os.path.join(REPO_ROOT, "fixtures", "chess", "games.pgn")


@pytest.fixture(scope="module")
def book(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("book") / "book.epd")
    openings.write_book(openings.build_book(FIXTURE, plies=6, count=4, max_cp=None), path)
    return path


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory, book, stockfish_path):
    out = str(tmp_path_factory.mktemp("ladder") / "cal")
    result = ladder.calibrate(ladder_config("tiny"), out, book_path=book)
    return out, result


def _records(path: str) -> list[str]:
    text = open(path, encoding="utf-8").read()
    starts = [m.start() for m in re.finditer(r"(?:\A|(?<=\n\n))\[Event ", text)]
    return [text[s:e] for s, e in zip(starts, starts[1:] + [len(text)], strict=True)]


def _no_games(*args, **kwargs):
    raise AssertionError("a finished game was replayed")


def test_calibration_writes_anchored_ratings(calibrated):
    out, result = calibrated
    on_disk = json.load(open(os.path.join(out, "ladder.json")))
    assert on_disk["anchor"]["rung"] == "random" and "0 Elo" in on_disk["anchor"]["note"]
    rungs = {r["name"]: r for r in on_disk["rungs"]}
    assert rungs["random"]["elo"] == 0.0  # the anchor, exactly
    # a random mover loses to Stockfish even at one node a move (it draws ~4% of these
    # 60-ply games by the ply cap; 1 and 16 nodes draw ~75% against each other)
    assert min(rungs, key=lambda n: rungs[n]["elo"]) == "random"
    assert rungs["sf0_n1"]["elo"] > 100
    for r in rungs.values():
        assert r["ci95"] is not None and r["games"] >= 4
    assert [(p["a"], p["b"], p["status"], p["games"]) for p in on_disk["pairings"]] == [
        ("random", "sf0_n1", "ok", 4),
        ("sf0_n1", "sf0_n16", "ok", 4),
    ]
    assert on_disk["games"] == 8 and on_disk["failed_pairings"] == []
    games = _records(os.path.join(out, "games", "random__sf0_n1.pgn"))
    assert len(games) == 4
    assert '[White "random"]' in games[0] and '[WhiteSpec "random"]' in games[0]
    assert '[White "sf0_n1"]' in games[1] and '[Round "2"]' in games[1]
    assert os.path.getsize(os.path.join(out, "ladder.png")) > 1000
    assert os.path.isfile(os.path.join(out, "book.epd"))


def test_resume_never_replays_a_finished_game_and_cuts_a_torn_record(
    calibrated, tmp_path, monkeypatch, book
):
    out = str(tmp_path / "cal")
    shutil.copytree(calibrated[0], out)
    path = os.path.join(out, "games", "sf0_n1__sf0_n16.pgn")
    before = open(path, "rb").read()
    with open(path, "a", encoding="utf-8") as f:  # an interrupted write
        f.write('[Event "VQM ladder calibration"]\n[Site "?"]\n[Result "1-0"]\n\n1. e4 e5 2. Nf')
    monkeypatch.setattr(ladder.book_games, "play_games", _no_games)
    again = ladder.calibrate(ladder_config("tiny"), out, book_path=book)
    assert open(path, "rb").read() == before  # torn record cut, nothing replayed
    assert again["games"] == 8
    with open(path, "a", encoding="utf-8") as f:  # torn in the first header line
        f.write("[Ev")
    ladder.calibrate(ladder_config("tiny"), out)
    assert open(path, "rb").read() == before
    monkeypatch.undo()
    more = ladder.calibrate(ladder_config("tiny"), out, games=6)  # the book is kept
    records = _records(path)
    assert len(records) == 6 and "".join(records[:4]).encode() == before
    assert [p["games"] for p in more["pairings"]] == [6, 6]


def test_rate_places_an_agent(calibrated, tmp_path, monkeypatch):
    out = str(tmp_path / "rate")
    agent = ladder.Player("random,seed=5", "random,seed=5")
    result = ladder.rate([agent], calibrated[0], out, games=6)
    on_disk = json.load(open(os.path.join(out, "ratings.json")))
    assert on_disk["anchor"]["rung"] == "random" and on_disk["rungs"]["random"]["elo"] == 0.0
    entry = on_disk["agents"]["random,seed=5"]
    assert entry["status"] == "ok" and entry["games"] == 6
    assert entry["ci95"][0] <= entry["elo"] <= entry["ci95"][1]
    assert 0.0 <= entry["score"] <= 1.0
    assert entry["placement"][0]["phase"] == "search"
    assert sum(o["games"] for o in entry["opponents"].values()) == 6
    assert on_disk["calibration_games"] == 8 and on_disk["games"] == 14
    assert set(on_disk["rungs"]) == {"random", "sf0_n1", "sf0_n16"}
    with open(os.path.join(out, "ratings.png"), "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    # a rerun replays the same decisions from the stored games and plays nothing
    monkeypatch.setattr(ladder.book_games, "play_games", _no_games)
    again = ladder.rate([agent], calibrated[0], out, games=6)
    assert again["agents"][agent.name]["placement"] == result["agents"][agent.name]["placement"]


def test_a_crashing_rung_fails_its_pairing_and_the_rest_continue(
    tmp_path, book, capsys, stockfish_path
):
    config = tmp_path / "broken.py"
    config.write_text(
        "from configs.ladder import _rung, get_config as base\n"
        "def get_config():\n"
        "    c = base('tiny')\n"
        "    c.rungs = c.rungs[:2] + [_rung('broken', 'stockfish:0,nodes=16,path=/bin/false')]\n"
        "    c.calibration.games = 2\n"
        "    c.max_restarts = 1\n"
        "    return c\n"
    )
    out = tmp_path / "cal"
    args = ["calibrate", "--config", str(config), "--book", book, "--out", str(out), "--quiet"]
    assert ladder.main(args) == 1
    assert "failed pairings (see the JSON): sf0_n1__broken" in capsys.readouterr().err
    result = json.loads((out / "ladder.json").read_text())
    status = {(p["a"], p["b"]): p for p in result["pairings"]}
    assert status[("random", "sf0_n1")]["status"] == "ok"
    failed = status[("sf0_n1", "broken")]
    assert failed["status"] == "failed" and failed["crashes"] == 2
    assert "EngineTerminatedError" in failed["error"]
    rungs = {r["name"]: r for r in result["rungs"]}
    assert rungs["broken"]["elo"] is None and rungs["broken"]["reason"] == "no finished game"
    assert rungs["random"]["elo"] == 0.0 and rungs["sf0_n1"]["elo"] is not None


def test_bad_input_is_refused_naming_it(calibrated, tmp_path, capsys, book):
    lad = calibrated[0]

    def fails(args, *needles):
        assert ladder.main(args + ["--quiet"]) == 2
        err = capsys.readouterr().err
        for needle in needles:
            assert needle in err, err

    rate = ["rate", "--ladder", lad, "--out", str(tmp_path / "r"), "--games", "2"]
    fails(rate + ["--agent", "nobody,x=1"], "unknown agent 'nobody'", "'nobody,x=1'")
    fails(
        rate + ["--agent", "imitation,checkpoint=/no/such/run"],
        "checkpoint '/no/such/run' does not exist",
    )
    fails(rate + ["--agent", "random"], "agent name 'random' is also a rung's name")
    fails(
        ["rate", "--agent", "random,seed=1", "--ladder", str(tmp_path), "--out", str(tmp_path)],
        "no ladder.json",
    )
    # a PGN game without a result
    broken = str(tmp_path / "broken")
    shutil.copytree(lad, broken)
    path = os.path.join(broken, "games", "random__sf0_n1.pgn")
    records = _records(path)
    result = re.search(r'\[Result "([^"]+)"\]', records[0]).group(1)
    records[0] = records[0].replace(f'[Result "{result}"]', '[Result "*"]')
    records[0] = records[0].rstrip()[: -len(result)] + "*\n\n"
    open(path, "w", encoding="utf-8").write("".join(records))
    fails(
        ["rate", "--agent", "random,seed=1", "--ladder", broken, "--out", str(tmp_path / "x")],
        path,
        "game 1 has no result",
    )
    tiny = os.path.join(REPO_ROOT, "configs", "ladder.py") + ":tiny"
    cal = ["calibrate", "--config", tiny, "--out", str(tmp_path / "c")]
    fails(cal + ["--book", book, "--set", "anchor.rung=nobody"], "config field anchor.rung")
    fails(cal + ["--book", str(tmp_path / "none.epd")], "none.epd': no such file")
    fails(cal + ["--set", "nope=1"], "config has no field 'nope'")
    config = ladder_config("tiny")
    config.rungs[1] = _rung("sf0_n1", "stockfsh:0,nodes=1")
    with pytest.raises(ladder.SpecError, match=r"rungs\[1\]\.spec: unknown agent 'stockfsh'"):
        ladder.calibrate(config, str(tmp_path / "c2"), book_path=book)


def test_an_incomplete_record_before_the_last_is_refused(calibrated, tmp_path):
    path = str(tmp_path / "g.pgn")
    records = _records(os.path.join(calibrated[0], "games", "random__sf0_n1.pgn"))
    open(path, "w", encoding="utf-8").write(records[0][:-30] + "\n\n" + records[1])
    with pytest.raises(ladder.SpecError, match="game 1 is incomplete"):
        ladder.read_game_file(path)


def test_stockfish_elo_agent_keeps_its_strength_limit_across_restarts(stockfish_path):
    agent = make_agent("stockfish:0,elo=1350,nodes=64")
    try:
        board = chess.Board()
        assert agent.select_move(board) in board.legal_moves
        agent.engine._kill()  # a crash: the next move restarts the process
        assert agent.select_move(board) in board.legal_moves
        config = agent.engine._engine.protocol.config
        assert config["UCI_LimitStrength"] is True and config["UCI_Elo"] == 1350
    finally:
        agent.close()
    with pytest.raises(ValueError, match=r"'stockfish:0,elo=1000,nodes=64'.*range 1350\.\.2850"):
        make_agent("stockfish:0,elo=1000,nodes=64")


def test_the_default_ladder_config_is_valid():
    rungs, anchor = ladder.ladder_players(ladder_config())
    names = [r.name for r in rungs]
    assert names[0] == "random" and "sf0_n20000" in names and names[-1] == "sf6_n20000"
    assert anchor["rung"] == "sf_elo1350" and anchor["elo"] == 1350.0
    assert "UCI_Elo 1350" in anchor["note"]
    pairs = ladder.calibration_pairings(rungs, 2)
    assert len(pairs) == 2 * len(rungs) - 3 and pairs[0] == (rungs[0], rungs[1])


def test_every_default_rung_plays(stockfish_path):
    rungs, _ = ladder.ladder_players(ladder_config())
    for rung in rungs:
        agent = make_agent(rung.spec)
        try:
            board = chess.Board()
            assert agent.select_move(board) in board.legal_moves, rung.name
        finally:
            agent.close()
