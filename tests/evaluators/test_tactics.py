"""Tactics suites: EPD parsing and errors, scoring by theme, the runner, and the suite builder."""

from __future__ import annotations

import json
import os

import chess
import pytest

from evaluators import tactics, tactics_suite
from tests.conftest import REPO_ROOT

BACK_RANK = '6k1/5ppp/8/8/8/8/5PPP/R5K1 w - - bm Ra8#; id "back rank"; c0 "mate1";'
WIN_QUEEN = '4k3/8/8/3q4/8/8/8/3RK3 w - - bm Rxd5; id "hanging queen"; c0 "material";'


def write(path, lines):
    path.write_text("".join(line + "\n" for line in lines))
    return str(path)


def test_parse_and_load_name_the_bad_line(tmp_path):
    pos = tactics.parse_epd_line(BACK_RANK, "here")
    assert pos.best_moves == (chess.Move.from_uci("a1a8"),)
    assert (pos.id, pos.theme) == ("back rank", "mate1")
    assert tactics.parse_epd_line("4k3/8/8/8/8/8/8/R3K3 w - - bm Ra8+;", "x").theme == "all"
    suite = write(tmp_path / "s.epd", ["# comment", BACK_RANK, "", WIN_QUEEN])
    assert [p.id for p in tactics.load_suite(suite)] == ["back rank", "hanging queen"]
    no_bm = write(tmp_path / "no_bm.epd", [BACK_RANK, '6k1/8/8/8/8/8/8/R5K1 w - - id "x";'])
    with pytest.raises(ValueError, match=r"no_bm.epd line 2: no bm opcode"):
        tactics.load_suite(no_bm)
    junk = write(tmp_path / "junk.epd", ["not a position at all bm e4;"])
    with pytest.raises(ValueError, match=r"junk.epd line 1: not a valid EPD line"):
        tactics.load_suite(junk)
    illegal = write(tmp_path / "illegal.epd", ["6k1/8/8/8/8/8/8/R5K1 w - - bm Qh7;"])
    with pytest.raises(ValueError, match=r"illegal.epd line 1"):
        tactics.load_suite(illegal)
    with pytest.raises(ValueError, match="no such file"):
        tactics.load_suite(str(tmp_path / "absent.epd"))
    with pytest.raises(ValueError, match="no positions"):
        tactics.load_suite(write(tmp_path / "empty.epd", ["# nothing"]))


def test_agent_specs_per_budget():
    assert tactics.agent_specs("random,seed=3", [1, 10]) == [(None, "random,seed=3")]
    assert tactics.agent_specs("vq_hybrid:ck,simulations=5,chance_mode=adversarial", [1, 10]) == [
        (1, "vq_hybrid:ck,chance_mode=adversarial,simulations=1"),
        (10, "vq_hybrid:ck,chance_mode=adversarial,simulations=10"),
    ]
    with pytest.raises(ValueError, match="simulations"):
        tactics.agent_specs("mcts,checkpoint=x", [0])


def test_score_moves_by_theme(tmp_path):
    suite = tactics.load_suite(write(tmp_path / "s.epd", [BACK_RANK, WIN_QUEEN, WIN_QUEEN]))
    moves = [chess.Move.from_uci(u) for u in ("a1a8", "d1d5", "e1e2")]
    scored = tactics.score_moves(suite, moves)
    assert scored["solved"] == 2 and scored["rate"] == pytest.approx(2 / 3)
    assert scored["by_theme"]["mate1"]["rate"] == 1.0
    assert scored["by_theme"]["material"]["solved"] == 1
    assert scored["by_theme"]["material"]["total"] == 2
    lo, hi = scored["by_theme"]["material"]["ci95"]
    assert 0.0 < lo < 0.5 < hi < 1.0


def test_runner_writes_report_and_plot(tmp_path, stockfish_path):
    suite = write(tmp_path / "s.epd", [BACK_RANK, WIN_QUEEN])
    out = tmp_path / "out"
    assert (
        tactics.main(["--agent", "stockfish:20,depth=6", "--suite", suite, "--out", str(out)]) == 0
    )
    report = json.loads((out / "tactics.json").read_text())
    assert report["positions"] == 2 and report["themes"] == {"mate1": 1, "material": 1}
    [result] = report["results"]  # no search budget for stockfish: one entry
    assert result["simulations"] is None and result["solved"] == 2
    assert result["moves"] == ["a1a8", "d1d5"]
    assert os.path.getsize(out / "tactics.png") > 0
    assert tactics.main(["--agent", "nobody", "--suite", suite, "--out", str(out)]) == 2


def test_suite_builder_pieces(tmp_path, stockfish_path):
    board = chess.Board(BACK_RANK.split(" bm")[0])
    assert tactics_suite.mating_moves(board) == [chess.Move.from_uci("a1a8")]
    assert tactics_suite.material(chess.Board(WIN_QUEEN.split(" bm")[0]), chess.WHITE) == -4
    assert tactics_suite.has_winning_capture(chess.Board(WIN_QUEEN.split(" bm")[0]))
    assert not tactics_suite.has_winning_capture(chess.Board())
    # Built from the fixture games: themed, bm moves legal, mates verified.
    pgn = os.path.join(REPO_ROOT, "fixtures", "chess", "games.pgn")
    out = tmp_path / "suite.epd"
    assert (
        tactics_suite.main(
            ["--pgn", pgn, "--out", str(out), "--mate1", "3", "--mate2", "0", "--material", "0"]
        )
        == 0
    )
    suite = tactics.load_suite(str(out))
    assert len(suite) == 3 and {p.theme for p in suite} == {"mate1"}
    for p in suite:
        for move in p.best_moves:
            b = p.board.copy()
            b.push(move)
            assert b.is_checkmate()
        assert p.id.startswith("games.pgn game ")
    with pytest.raises(SystemExit):
        tactics_suite.main(["--pgn", str(tmp_path / "none.pgn"), "--out", str(out)])
