"""The AlphaZero 8x8x73 encoding is a bijection on legal moves."""

from __future__ import annotations

import lzma
import random

import chess
import chess.pgn
import numpy as np
import pytest

from envs.chess import actions
from tests.conftest import random_game_boards, shared_chess_file

# (name, FEN, depth, expected perft count at that depth) from the standard perft suite.
PERFT_POSITIONS = [
    ("start", chess.STARTING_FEN, 3, 8902),
    ("kiwipete", "r3k2r/p1ppqpb1/bn2pnp1/3PN3/1p2P3/2N2Q1p/PPPBBPPP/R3K2R w KQkq - 0 1", 2, 2039),
    ("position3_en_passant", "8/2p5/3p4/KP5r/1R3p1k/8/4P1P1/8 w - - 0 1", 3, 2812),
    (
        "position4_castling_promotion",
        "r3k2r/Pppp1ppp/1b3nbN/nP6/BBP1P3/q4N2/Pp1P2PP/R2Q1RK1 w kq - 0 1",
        2,
        264,
    ),
    (
        "position4_mirrored_black",
        "r2q1rk1/pP1p2pp/Q4n2/bbp1p3/Np6/1B3NBn/pPPP1PPP/R3K2R b KQ - 0 1",
        2,
        264,
    ),
    ("position5", "rnbq1k1r/pp1Pbppp/2p5/8/2B5/8/PPP1NnPP/RNBQK2R w KQ - 1 8", 2, 1486),
    (
        "position6",
        "r4rk1/1pp1qppp/p1np1n2/2b1p1B1/2B1P1b1/P1NP1N2/1PP1QPPP/R4RK1 w - - 0 10",
        2,
        2079,
    ),
    ("promotions_black", "n1n5/PPPk4/8/8/8/8/4Kppp/5N1N b - - 0 1", 2, 496),
    ("promotions_white", "n1n5/PPPk4/8/8/8/8/4Kppp/5N1N w - - 0 1", 1, None),
    ("en_passant_white", "rnbqkbnr/ppp1p1pp/8/3pPp2/8/8/PPPP1PPP/RNBQKBNR w KQkq f6 0 3", 2, None),
    ("en_passant_black", "rnbqkbnr/pppp1ppp/8/8/3Pp3/8/PPP1PPPP/RNBQKBNR b KQkq d3 0 3", 2, None),
    ("castling_both", "r3k2r/8/8/8/8/8/8/R3K2R w KQkq - 0 1", 2, 568),
    ("castling_black", "r3k2r/8/8/8/8/8/8/R3K2R b KQkq - 0 1", 2, 568),
]


def assert_bijection(board: chess.Board) -> int:
    """Checks encode/decode/mask on every legal move of ``board``; returns the count."""
    legal = list(board.legal_moves)
    indices = actions.legal_action_indices(board)
    assert len(indices) == len(legal)
    assert len(set(indices.tolist())) == len(legal), f"collision in {board.fen()}"
    mask = actions.legal_mask(board)
    assert mask.shape == (actions.NUM_ACTIONS,) and mask.sum() == len(legal)
    for move in legal:
        index = actions.encode_move(board, move)
        assert 0 <= index < actions.NUM_ACTIONS
        assert mask[index]
        assert actions.decode_move(board, index) == move
    return len(legal)


def perft(board: chess.Board, depth: int) -> int:
    count = assert_bijection(board)
    if depth == 1:
        return count
    total = 0
    for move in list(board.legal_moves):
        board.push(move)
        total += perft(board, depth - 1)
        board.pop()
    return total


@pytest.mark.parametrize(
    "name,fen,depth,expected", PERFT_POSITIONS, ids=[p[0] for p in PERFT_POSITIONS]
)
def test_perft_positions_bijection(name, fen, depth, expected):
    board = chess.Board(fen)
    count = perft(board, depth)
    if expected is not None:
        assert count == expected


def test_known_indices_by_hand():
    board = chess.Board()
    # e2e4: e2 = square 12, direction N (0), distance 2 -> plane 1.
    assert actions.encode_move(board, chess.Move.from_uci("e2e4")) == 12 * 73 + 1
    # g1f3: knight offset (-1, +2) is the 8th knight plane -> 56 + 7.
    assert actions.encode_move(board, chess.Move.from_uci("g1f3")) == 6 * 73 + 63
    board.push_uci("e2e4")
    # Black e7e5 in Black's frame is e2e4: same index as White's e2e4.
    assert actions.encode_move(board, chess.Move.from_uci("e7e5")) == 12 * 73 + 1
    promo = chess.Board("8/1P6/8/8/8/8/k7/4K3 w - - 0 1")
    # b7b8=N: from b7 = 49, knight under-promotion straight -> 64 + 0*3 + 1.
    assert actions.encode_move(promo, chess.Move.from_uci("b7b8n")) == 49 * 73 + 65
    # b7b8=Q is the plain N move of distance 1 (plane 0).
    assert actions.encode_move(promo, chess.Move.from_uci("b7b8q")) == 49 * 73 + 0
    assert actions.decode_move(promo, 49 * 73 + 0) == chess.Move.from_uci("b7b8q")
    castle = chess.Board("r3k2r/8/8/8/8/8/8/R3K2R w KQkq - 0 1")
    # O-O is e1g1: direction E (2), distance 2 -> plane 15.
    assert actions.encode_move(castle, chess.Move.from_uci("e1g1")) == 4 * 73 + 15


def test_both_colours_share_frames():
    """A position and its colour-flipped mirror have identical legal index sets."""
    for board in random_game_boards(5, seed=3, max_plies=120):
        mirrored = board.mirror()
        np.testing.assert_array_equal(
            actions.legal_action_indices(board), actions.legal_action_indices(mirrored)
        )


def test_decode_rejects_illegal_and_out_of_range():
    board = chess.Board()
    with pytest.raises(ValueError, match="outside"):
        actions.decode_move(board, actions.NUM_ACTIONS)
    with pytest.raises(ValueError, match="not a legal move"):
        actions.decode_move(board, 12 * 73 + 2)  # e2e5
    with pytest.raises(ValueError, match="off the board"):
        actions.decode_move(board, 7 * 73 + 14)  # h1 moving east
    with pytest.raises(ValueError, match="illegal move"):
        actions.encode_legal_move(board, chess.Move.from_uci("e2e5"))
    # Every index of the start position decodes only if legal.
    legal = set(actions.legal_action_indices(board).tolist())
    for index in range(actions.NUM_ACTIONS):
        if index in legal:
            actions.decode_move(board, index)
        else:
            with pytest.raises(ValueError):
                actions.decode_move(board, index)


def test_bijection_on_random_games_10k_positions():
    rng = random.Random(0)
    positions = white = black = 0
    for board in random_game_boards(60, seed=1):
        assert_bijection(board)
        positions += 1
        white += board.turn == chess.WHITE
        black += board.turn == chess.BLACK
        if rng.random() < 0.01:  # also probe illegal indices now and then
            legal = set(actions.legal_action_indices(board).tolist())
            probe = rng.randrange(actions.NUM_ACTIONS)
            if probe not in legal:
                with pytest.raises(ValueError):
                    actions.decode_move(board, probe)
    assert positions >= 10_000 and white > 4000 and black > 4000


@pytest.mark.shared_data
def test_bijection_on_10k_real_game_positions():
    path = shared_chess_file("valid-fics-000.pgn.xz")
    positions = 0
    underpromotions = 0
    with lzma.open(path, "rt", encoding="utf-8") as f:
        while positions < 10_000:
            game = chess.pgn.read_game(f)
            assert game is not None, "ran out of games"
            board = game.board()
            for move in game.mainline_moves():
                assert_bijection(board)
                underpromotions += move.promotion not in (None, chess.QUEEN)
                board.push(move)
                positions += 1
    assert positions >= 10_000
