import chess
import chess.pgn
import numpy as np

from beam_jobs import fast_encoding, game_replay, pgn_text
from envs.chess import actions, observation
from tests.beam_jobs.conftest import FIXTURE_PGN, TORTURE_PGN


def _games(path, limit):
    with open(path, encoding="utf-8") as f:
        for _ in range(limit):
            game = chess.pgn.read_game(f)
            if game is None:
                return
            if game.errors or "FEN" in game.headers:
                continue
            yield game


def test_replay_matches_envs_encoders_on_fixture_and_torture_games():
    checked = 0
    for path in (FIXTURE_PGN, TORTURE_PGN):
        for game in _games(path, 60):
            moves = list(game.mainline_moves())
            if not moves or not all(moves):  # skip empty games and null moves
                continue
            sans = []
            board = game.board()
            for move in moves:
                sans.append(board.san(move))
                board.push(move)
            replayed = game_replay.replay_game(sans, cache=game_replay.LegalCache())
            board = game.board()
            for ply, move in enumerate(moves):
                expected = observation.encode_observation(board)
                np.testing.assert_array_equal(replayed.observations[ply], expected)
                assert replayed.actions[ply] == actions.encode_move(board, move)
                legal = np.frombuffer(replayed.legal[ply], "<i2")
                np.testing.assert_array_equal(legal, actions.legal_action_indices(board))
                assert replayed.uci[ply] == move.uci()
                board.push(move)
                checked += 1
    assert checked > 5000


def test_perspective_observation_of_final_position():
    board = chess.Board()
    for san in ("e4", "e5", "Qh5", "Nc6", "Bc4", "Nf6", "Qxf7#"):
        board.push_san(san)
    # Black to move (mated); frame it for White, whose move ended the game.
    framed = np.frombuffer(fast_encoding.observation_bytes(board, 0, chess.WHITE), np.uint8)
    flipped = board.copy(stack=False)
    flipped.turn = chess.WHITE
    np.testing.assert_array_equal(framed, observation.encode_observation(flipped, 0))


def test_tokens_of_torture_file_parse():
    text = TORTURE_PGN.read_bytes()
    assert b"\r\n" in text
    games = [
        pgn_text.parse_game_text(pgn_text.decode_text(g))
        for _, g in pgn_text.split_games(text.splitlines(keepends=True))
    ]
    assert len(games) == 10
