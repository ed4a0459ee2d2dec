"""Book games: one pairing's games from book openings, in lock-step, both colours."""

from __future__ import annotations

import io
import json
import os

import chess.pgn
import pytest

from evaluators import book_games, openings
from tests.conftest import REPO_ROOT

FIXTURE = os.path.join(REPO_ROOT, "fixtures", "chess", "games.pgn")


def test_games_start_from_the_book_with_both_colours(tmp_path):
    book = openings.read_openings([FIXTURE], plies=6)[:2]
    path = str(tmp_path / "book.epd")
    openings.write_book(book, path)
    out = tmp_path / "out"
    args = ["--agent", "random,seed=1", "--opponent", "random,seed=2", "--book", path]
    assert book_games.main(args + ["--games", "4", "--batch", "3", "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["games"] == 4 and results["wins"] + results["draws"] + results["losses"] == 4
    assert sum(results["terminations"].values()) == 4 and results["moves_per_sec"] > 0
    text = (out / "games.pgn").read_text()
    games = []
    handle = io.StringIO(text)
    while (game := chess.pgn.read_game(handle)) is not None:
        games.append(game)
    assert len(games) == 4
    for i, game in enumerate(games):
        opening = book[i // 2]
        assert game.headers["FEN"] == opening.board().fen()
        assert game.headers["Opening"] == " ".join(opening.moves)
        agent_white = i % 2 == 0
        assert (game.headers["White"] == "random,seed=1") == agent_white
        board = game.end().board()  # every move replays legally from the book position
        assert board.is_game_over(claim_draw=True) or game.headers["Termination"] == "ply_cap"


def test_bad_arguments_are_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        book_games.main(
            ["--agent", "random", "--opponent", "random", "--book", "x", "--out", str(tmp_path)]
        )
    assert "--book 'x': no such file" in capsys.readouterr().err
    book = str(tmp_path / "b.epd")
    openings.write_book(openings.read_openings([FIXTURE], plies=6)[:1], book)
    base = ["--agent", "random", "--opponent", "random", "--book", book, "--out", str(tmp_path)]
    with pytest.raises(SystemExit):
        book_games.main(base + ["--games", "0"])
    assert book_games.main(["--agent", "nobody"] + base[2:]) == 2
