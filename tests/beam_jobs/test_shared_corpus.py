"""Checks on the real corpus (``chess/`` under the data root, ``configs/paths.py``)."""

import io
import itertools

import chess.pgn
import numpy as np
import pytest

from beam_jobs import game_processing, pgn_io, schema
from envs.chess import actions, observation
from tests.beam_jobs.conftest import SHARED_CHESS

pytestmark = [
    pytest.mark.shared_data,
    pytest.mark.skipif(not SHARED_CHESS.is_dir(), reason=f"needs the corpus at {SHARED_CHESS}"),
]


def test_first_games_of_fics_validation_replay_exactly():
    path = str(SHARED_CHESS / "valid-fics-000.pgn.xz")
    chunk = next(pgn_io.index_file(path, games_per_chunk=40))
    assert chunk.num_games == 40 and chunk.start == 0
    settings = game_processing.JobSettings()
    for offset, data in itertools.islice(pgn_io.read_chunk_games(chunk), 40):
        records, summary = game_processing.process_game(path, offset, data, settings)
        assert isinstance(summary, game_processing.Kept), summary
        game = chess.pgn.read_game(io.StringIO(data.decode("utf-8")))
        white, black = (schema.deserialize(r) for _, r in records)
        board = game.board()
        for ply, move in enumerate(game.mainline_moves()):
            traj = white if ply % 2 == 0 else black
            step = ply // 2
            np.testing.assert_array_equal(
                traj.observations[step], observation.encode_observation(board)
            )
            assert traj.actions[step] == actions.encode_move(board, move)
            np.testing.assert_array_equal(
                traj.legal_indices(step), actions.legal_action_indices(board)
            )
            board.push(move)
        assert white.meta.white_elo > 0 and white.meta.source == path
