"""Opening books from the fixture games: extraction, balancing, EPD round trip, pairing."""

from __future__ import annotations

import dataclasses
import os

import chess
import chess.pgn
import pytest

from evaluators import openings
from tests.conftest import REPO_ROOT

GAMES = os.path.join(REPO_ROOT, "fixtures", "chess", "games.pgn")
NODES = 2000  # small budget: the test is about selection, not about opening theory


def test_read_openings_are_the_first_plies_deduplicated():
    book = openings.read_openings(GAMES, plies=6)
    assert 200 < len(book) <= 240
    assert len({o.epd for o in book}) == len(book)
    with open(GAMES, encoding="utf-8") as f:
        first = chess.pgn.read_game(f)
    expected = [m.uci() for m in list(first.mainline_moves())[:6]]
    assert book[0] == openings.Opening(tuple(expected), "games.pgn#1")
    assert book[0].board().ply() == 6 and book[0].board().move_stack
    assert all(o.source.startswith("games.pgn#") for o in book)
    xz = openings.read_openings(GAMES + ".xz", plies=6)
    assert [o.moves for o in xz] == [o.moves for o in book]
    assert xz[0].source == "games.pgn.xz#1"


def test_read_openings_skips_short_setup_games_and_names_bad_ones(tmp_path):
    path = tmp_path / "few.pgn"
    path.write_text(
        '[Result "*"]\n\n1. e4 e5 2. Nf3 Nc6 3. Bb5 a6 *\n\n'
        '[Result "*"]\n\n1. e4 e5 *\n\n'
        '[FEN "4k3/8/8/8/8/8/8/4K2R w K - 0 1"]\n[SetUp "1"]\n\n1. Kf1 Kd8 2. Ke1 Ke8 3. Kf1 Kd8 *\n\n'
        '[Result "*"]\n\n1. Nf3 Nc6 2. e4 e5 3. Bb5 a6 *\n\n'
        '[Result "*"]\n\n1. d4 d5 2. c4 e6 3. Nc3 Nf6 4. Qxh7 *\n',
        encoding="utf-8",
    )
    # Game 2 is short, game 3 starts from a FEN, game 4 transposes into game 1;
    # game 5's illegal 7th ply lies beyond the opening and is never parsed.
    found = openings.read_openings(str(path), plies=6)
    assert [o.source for o in found] == ["few.pgn#1", "few.pgn#5"]
    with pytest.raises(ValueError, match=r"few\.pgn: game 5: unreadable move"):
        openings.read_openings(str(path), plies=8)
    with pytest.raises(ValueError, match="plies"):
        openings.read_openings(str(path), plies=0)


def test_balanced_book_round_trip(tmp_path, stockfish_path):
    book = openings.build_book(
        GAMES, plies=8, count=4, max_cp=40, nodes=NODES, engine_path=stockfish_path
    )
    assert len(book) == 4
    assert all(o.cp is not None and abs(o.cp) <= 40 for o in book)
    # The kept openings are the first qualifying ones of the seeded candidate order.
    order = openings.build_book(GAMES, plies=8, count=None, max_cp=None)
    assert len(order) > 200
    last = order.index(dataclasses.replace(book[-1], cp=None))
    assert last + 1 > len(book)  # some candidates were rejected
    considered = list(openings.evaluate(order[: last + 1], NODES, stockfish_path))
    assert [o for o in considered if o.cp is not None and abs(o.cp) <= 40] == book
    path = tmp_path / "book.epd"
    openings.write_book(book, str(path))
    lines = path.read_text().splitlines()
    assert len(lines) == 4
    assert f'id "{book[0].source}"' in lines[0] and f'c0 "{" ".join(book[0].moves)}"' in lines[0]
    assert openings.read_book(str(path)) == book


def test_ce_is_from_the_side_to_move(tmp_path):
    black_to_move = openings.Opening(("e2e4", "e7e5", "g1f3"), "g#1", cp=25)
    path = tmp_path / "book.epd"
    openings.write_book([black_to_move], str(path))
    assert "ce -25;" in path.read_text()
    assert openings.read_book(str(path)) == [black_to_move]


def test_read_book_names_bad_lines(tmp_path):
    path = tmp_path / "bad.epd"
    good = chess.Board()
    good.push_uci("e2e4")
    path.write_text(
        good.epd(id="g#1", c0="e2e4") + "\n\n" + good.epd(id="g#2", c0="d2d4") + "\n",
        encoding="utf-8",
    )
    with pytest.raises(ValueError, match=r"bad\.epd: line 3: its moves lead"):
        openings.read_book(str(path))
    path.write_text(good.epd(id="g#1") + "\n", encoding="utf-8")
    with pytest.raises(ValueError, match="line 1: needs the id and c0"):
        openings.read_book(str(path))


def test_cli_writes_book(tmp_path, stockfish_path, capsys):
    out = tmp_path / "book.epd"
    argv = ["--pgn", GAMES, "--plies", "6", "--count", "3", "--max_cp", "60"]
    argv += ["--nodes", str(NODES), "--stockfish", stockfish_path, "--out", str(out)]
    assert openings.main(argv) == 0
    book = openings.read_book(str(out))
    assert len(book) == 3 and all(len(o.moves) == 6 and abs(o.cp) <= 60 for o in book)
    assert "3 openings" in capsys.readouterr().out
    assert openings.main(["--pgn", str(tmp_path / "none.pgn"), "--out", str(out)]) == 2
    assert "none.pgn" in capsys.readouterr().err


def test_book_pairs_give_both_colours_and_cycle():
    book = [openings.Opening(("e2e4",), f"g#{i}") for i in range(3)]
    pairs = openings.book_pairs(book, 8)
    assert [(o.source, white) for o, white in pairs] == [
        ("g#0", True),
        ("g#0", False),
        ("g#1", True),
        ("g#1", False),
        ("g#2", True),
        ("g#2", False),
        ("g#0", True),
        ("g#0", False),
    ]
    assert openings.book_pairs(book, 8) == pairs
    with pytest.raises(ValueError, match="empty"):
        openings.book_pairs([], 2)
