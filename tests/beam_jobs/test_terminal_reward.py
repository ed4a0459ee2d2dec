"""The terminal reward of a trajectory: the result after checkmate, else 0 (or always)."""

import pytest

from beam_jobs import game_replay, schema

FOOLS_MATE = ["f3", "e5", "g4", "Qh4#"]  # black mates on ply 4
RESIGNED = ["e4", "e5", "Qh5", "Nc6"]  # white resigns (0-1) with no mate on the board


def _meta(result: str, plies: int) -> schema.GameMeta:
    return schema.GameMeta(
        source="t.pgn",
        offset=0,
        white="w",
        black="b",
        white_elo=0,
        black_elo=0,
        date="",
        event="",
        result=result,
        termination="",
        plies=plies,
        split="train",
    )


def _trajectories(sans, result, view, terminal_reward="checkmate"):
    game = game_replay.replay_game(sans, store_legal=False)
    return game_replay.build_trajectories(
        game, "g", view, _meta(result, len(sans)), terminal_reward
    )


def test_checkmate_rewards_both_views():
    (two,) = _trajectories(FOOLS_MATE, "0-1", "two")
    assert list(two.rewards) == [0, 0, 0, 1.0]  # the mover of the mating ply wins
    white, black = _trajectories(FOOLS_MATE, "0-1", "single")
    assert list(white.rewards) == [0, -1.0] and list(white.value_targets) == [-1, -1]
    assert list(black.rewards) == [0, 1.0] and list(black.value_targets) == [1, 1]


def test_resignation_keeps_values_but_gets_no_reward():
    (two,) = _trajectories(RESIGNED, "0-1", "two")
    assert list(two.rewards) == [0, 0, 0, 0]
    assert list(two.value_targets) == [-1, 1, -1, 1]
    white, black = _trajectories(RESIGNED, "0-1", "single")
    assert list(white.rewards) == [0, 0] and list(black.rewards) == [0, 0]
    assert list(white.value_targets) == [-1, -1]


def test_result_mode_rewards_every_decisive_end():
    white, black = _trajectories(RESIGNED, "0-1", "single", terminal_reward="result")
    assert list(white.rewards) == [0, -1.0] and list(black.rewards) == [0, 1.0]


def test_unknown_terminal_reward_is_named():
    with pytest.raises(ValueError, match="terminal_reward.*'mate'"):
        _trajectories(FOOLS_MATE, "0-1", "two", terminal_reward="mate")


# Black to move, and mates with Qh4# (the position of FOOLS_MATE after 3 plies).
BLACK_TO_MATE = "rnbqkbnr/pppp1ppp/8/4p3/6P1/5P2/PPPPP2P/RNBQKBNR b KQkq - 0 2"


def test_a_game_from_a_fen_with_black_to_move():
    game = game_replay.replay_game(["Qh4#"], store_legal=True, start_fen=BLACK_TO_MATE)
    assert not game.white_first and game.final_board.is_checkmate()
    (black,) = game_replay.build_trajectories(game, "g", "single", _meta("0-1", 1))
    assert black.color == 1 and list(black.rewards) == [1.0]
    assert list(black.value_targets) == [1.0]
    (two,) = game_replay.build_trajectories(game, "g", "two", _meta("0-1", 1))
    assert list(two.value_targets) == [1.0] and list(two.rewards) == [1.0]


def test_a_bad_fen_is_named():
    with pytest.raises(game_replay.IllegalMoveError, match="bad_fen.*8/8/8"):
        game_replay.replay_game(["e4"], start_fen="8/8/8/8/8/8/8/8 w - - 0 1")
