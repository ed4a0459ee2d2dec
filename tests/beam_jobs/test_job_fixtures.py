"""End-to-end: the Beam job on the fixture corpus, checked move by move with python-chess."""

import io

import chess
import chess.pgn
import numpy as np
import pytest

from beam_jobs import pgn_io, schema
from envs.chess import observation
from pipeline import inspect
from tests.beam_jobs.conftest import FIXTURE_PGN


def _records(out, split="*"):
    pattern = schema.shard_pattern(str(out), split)
    return [schema.deserialize(r) for r in inspect.iter_records(pattern)]


def _python_chess_game(traj):
    with pgn_io.open_decompressed(traj.meta.source) as f:
        text = f.read()[traj.meta.offset :].decode("utf-8")
    return chess.pgn.read_game(io.StringIO(text))


def test_stats_of_fixture_corpus(single_dataset):
    out, stats = single_dataset
    assert stats["games_read"] == 240 and stats["games_kept"] == 240
    assert stats["trajectories"] == 480
    assert stats["splits"]["train"]["games"] + stats["splits"]["validation"]["games"] == 240
    assert 0 < stats["splits"]["validation"]["games"] < 100
    assert stats["elo"]["ratings_present"] == 480 and 1200 <= stats["elo"]["p50"] <= 2800
    assert (out / "elo_histogram.png").read_bytes()[:4] == b"\x89PNG"
    assert stats["job"]["view"] == "single"
    assert (
        sum(s["records"] for s in stats["shards"]["train"]) == 2 * stats["splits"]["train"]["games"]
    )


@pytest.mark.parametrize("dataset", ["single_dataset", "two_dataset"])
def test_records_agree_with_python_chess_move_by_move(dataset, request):
    out, stats = request.getfixturevalue(dataset)
    trajectories = _records(out)
    assert sum(t.num_steps for t in trajectories) == stats["positions"]
    for traj in trajectories[:80]:
        row = inspect.trajectory_to_json(traj)
        game = _python_chess_game(traj)
        assert game.headers["White"] == row["meta"]["white"]
        z = {"1-0": 1.0, "0-1": -1.0, "1/2-1/2": 0.0}[game.headers["Result"]]
        board = game.board()
        step = 0
        for ply, move in enumerate(game.mainline_moves()):
            mover = 0 if board.turn == chess.WHITE else 1
            if traj.view == "two" or mover == traj.color:
                assert row["fens"][step] == observation.canonical_fen(board), (traj.game_id, ply)
                assert row["actions"][step] == move.uci()
                assert row["num_legal"][step] == board.legal_moves.count()
                sign = 1.0 if mover == 0 else -1.0
                assert row["value_targets"][step] == z * sign
                step += 1
            board.push(move)
        assert step == traj.num_steps == len(row["actions"])
        assert row["rewards"][:-1] == [0.0] * (step - 1)
        # Only a checkmate rewards the last step; a resignation or agreement does not.
        expected = row["value_targets"][-1] if board.is_checkmate() else 0.0
        assert row["rewards"][-1] == expected
        assert row["meta"]["plies"] == ply + 1
        if traj.view == "single":
            assert row["color"] == ("white" if traj.color == 0 else "black")
            framed = board.copy(stack=False)
            if framed.turn != bool(traj.color == 0):
                framed.turn = traj.color == 0
                framed.ep_square = None
            assert row["final_fen"].split()[:4] == observation.canonical_fen(framed).split()[:4]
        else:
            assert row["color"] is None
            assert row["final_fen"] == observation.canonical_fen(board)


def test_game_ids_are_stable_and_split_is_deterministic(single_dataset, tmp_path):
    from tests.beam_jobs.conftest import run_job

    out, stats = single_dataset
    again = run_job([FIXTURE_PGN], tmp_path, "--view", "single", "--validation", "hash:0.2")
    assert again["splits"] == stats["splits"]
    first = {(t.game_id, t.color, t.meta.split) for t in _records(out)}
    second = {(t.game_id, t.color, t.meta.split) for t in _records(tmp_path)}
    assert first == second and len({g for g, _, _ in first}) == 240


def test_both_views_hold_the_same_positions(single_dataset, two_dataset):
    single = {(t.game_id, t.color): t for t in _records(single_dataset[0])}
    two = {t.game_id: t for t in _records(two_dataset[0])}
    assert set(two) == {g for g, _ in single}
    for gid, traj in list(two.items())[:40]:
        np.testing.assert_array_equal(traj.observations[0::2], single[(gid, 0)].observations)
        np.testing.assert_array_equal(traj.observations[1::2], single[(gid, 1)].observations)
        np.testing.assert_array_equal(traj.actions[1::2], single[(gid, 1)].actions)
        # omitted legal actions are rebuilt exactly from the observations
        np.testing.assert_array_equal(traj.legal_counts[0::2], single[(gid, 0)].legal_counts)
