"""Observation layout, perspective and exact decoding."""

from __future__ import annotations

import chess
import numpy as np
import pytest

from envs.chess import observation as obs_lib
from tests.conftest import random_game_boards


def test_start_position_layout_by_hand():
    obs = obs_lib.encode_observation(chess.Board())
    assert obs.shape == (72,) and obs.dtype == np.int32
    # Own back rank R N B Q K B N R = 4 2 3 5 6 3 2 4, own pawns 1, opponent +6.
    np.testing.assert_array_equal(obs[0:8], [4, 2, 3, 5, 6, 3, 2, 4])
    np.testing.assert_array_equal(obs[8:16], [1] * 8)
    np.testing.assert_array_equal(obs[16:48], [0] * 32)
    np.testing.assert_array_equal(obs[48:56], [7] * 8)
    np.testing.assert_array_equal(obs[56:64], [10, 8, 9, 11, 12, 9, 8, 10])
    np.testing.assert_array_equal(obs[64:72], [1, 1, 1, 1, 0, 0, 0, 0])


def test_black_to_move_is_mirrored():
    board = chess.Board()
    board.push_uci("e2e4")
    obs = obs_lib.encode_observation(board)
    # Black's own pieces sit on the first ranks of its frame; White's e-pawn is
    # on e4 -> rank 4 of Black's frame (e5 relative): square 4*8+4 = 36, id 7.
    np.testing.assert_array_equal(obs[0:8], [4, 2, 3, 5, 6, 3, 2, 4])
    assert obs[36] == 7 and obs[52] == 0  # e2 (relative e7) is empty
    assert obs[obs_lib.SIDE_TO_MOVE] == 1
    # No legal en-passant capture after 1.e4, so no ep file.
    assert obs[obs_lib.EN_PASSANT_FILE] == 0


def test_mirror_symmetry():
    """A position and its colour-swapped mirror differ only in side_to_move."""
    for board in random_game_boards(5, seed=11, max_plies=150):
        a = obs_lib.encode_observation(board, repetitions=0)
        b = obs_lib.encode_observation(board.mirror(), repetitions=0)
        np.testing.assert_array_equal(a[:71], b[:71])
        assert a[71] != b[71]


def test_en_passant_and_castling_fields():
    board = chess.Board("rnbqkbnr/ppp1p1pp/8/3pPp2/8/8/PPPP1PPP/RNBQKBNR w Kq f6 0 3")
    obs = obs_lib.encode_observation(board)
    assert obs[obs_lib.EN_PASSANT_FILE] == 6  # file f
    np.testing.assert_array_equal(obs[64:68], [1, 0, 0, 1])
    assert obs_lib.decode_observation(obs) == obs_lib.canonical_fen(board)


def test_repetition_count():
    board = chess.Board()
    counts = []
    for uci in ["g1f3", "g8f6", "f3g1", "f6g8"] * 2:
        board.push_uci(uci)
        counts.append(obs_lib.encode_observation(board)[obs_lib.REPETITION])
    assert counts == [0, 0, 0, 1, 1, 1, 1, 2]


def test_decode_round_trip_on_random_games():
    for board in random_game_boards(20, seed=5):
        obs = obs_lib.encode_observation(board)
        assert obs_lib.decode_observation(obs) == obs_lib.canonical_fen(board)
        rebuilt = obs_lib.decode_board(obs)
        assert set(rebuilt.legal_moves) == set(board.legal_moves)


def test_decode_rejects_malformed():
    with pytest.raises(ValueError, match="shape"):
        obs_lib.decode_observation(np.zeros(10, np.int32))
    bad = obs_lib.encode_observation(chess.Board())
    bad[3] = 13
    with pytest.raises(ValueError, match="piece ids"):
        obs_lib.decode_observation(bad)
