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
