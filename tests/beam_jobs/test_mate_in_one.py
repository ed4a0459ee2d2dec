"""Mate-in-one examples: found exhaustively, written as one-move FEN games the job reads."""

import io

import chess
import chess.pgn
import pytest

from beam_jobs import game_filter, game_processing, mate_in_one, schema

# White can mate with Qxf7# after 1.e4 e5 2.Bc4 Nc6 3.Qh5 Nf6?? (scholar's mate).
SCHOLAR = '[Event "t"]\n[Result "1-0"]\n\n1. e4 e5 2. Bc4 Nc6 3. Qh5 Nf6 4. Qxf7# 1-0\n'
QUIET = '[Event "q"]\n[Result "1/2-1/2"]\n\n1. e4 e5 2. Nf3 Nc6 1/2-1/2\n'


def test_mating_moves_by_hand():
    board = chess.Board("6k1/5ppp/8/8/8/8/8/R5K1 w - - 0 1")  # back-rank mate
    assert [m.uci() for m in mate_in_one.mating_moves(board)] == ["a1a8"]
    assert mate_in_one.mating_moves(chess.Board()) == []


def test_examples_from_games_are_read_back_as_one_step_trajectories(tmp_path):
    pgn = tmp_path / "games.pgn"
    pgn.write_text(SCHOLAR + "\n" + QUIET + "\n" + SCHOLAR)  # the repeat is deduplicated
    out = tmp_path / "mates.pgn"
    counts = mate_in_one.write_examples([str(pgn)], str(out), None, None)
    assert counts == {"games": 3, "positions": 1, "examples": 1}
    text = out.read_text()
    game = chess.pgn.read_game(io.StringIO(text))
    assert game.headers["SetUp"] == "1" and game.headers["Result"] == "1-0"
    assert [m.uci() for m in game.mainline_moves()] == ["h5f7"]
    settings = game_processing.JobSettings(
        view="single", rules=game_filter.GameFilter(min_plies=1, fen_starts=True)
    )
    records, kept = game_processing.process_game(str(out), 0, text.encode(), settings)
    assert isinstance(kept, game_processing.Kept)
    (traj,) = [schema.deserialize(r) for _, r in records]
    assert traj.num_steps == 1 and traj.color == 0
    assert list(traj.rewards) == [1.0] and list(traj.value_targets) == [1.0]
    # Without --fen_starts the job skips such games, as before.
    _, skipped = game_processing.process_game(
        str(out), 0, text.encode(), game_processing.JobSettings()
    )
    assert skipped.reason == "variant"


def test_a_game_with_a_bad_move_is_named(tmp_path):
    pgn = tmp_path / "bad.pgn"
    pgn.write_text('[Event "b"]\n[Result "*"]\n\n1. e4 Ke7 2. Qh9 *\n')
    with pytest.raises(ValueError, match="bad.pgn: game 1"):
        mate_in_one.write_examples([str(pgn)], str(tmp_path / "o.pgn"), None, None)


def test_max_moves_samples_the_mating_moves_of_a_position():
    board = chess.Board("6k1/5ppp/8/8/8/8/8/RR4K1 w - - 0 1")  # Ra8# and Rb8#
    game = chess.pgn.Game.from_board(board)
    every = list(mate_in_one.mate_examples([game], "s"))
    assert sorted(m.uci() for _, m, _ in every) == ["a1a8", "b1b8"]
    (one,) = mate_in_one.mate_examples([game], "s", max_moves=1, seed=3)
    assert one[1].uci() in ("a1a8", "b1b8") and one[2] == "s#1:0"
