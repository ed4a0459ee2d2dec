"""dm_env chess environments: rewards, terminations, illegal actions, opponents."""

from __future__ import annotations

import io

import chess
import chess.pgn
import dm_env
import numpy as np
import pytest

from envs.chess import actions
from envs.chess.environments import SinglePlayerChess, TwoPlayerChess
from envs.chess.game import IllegalActionError, Termination
from envs.chess.opponents import (
    PgnReplayOpponent,
    PolicyOpponent,
    RandomOpponent,
    ReplayDivergedError,
    StockfishOpponent,
)
from envs.chess.stockfish import StockfishConfig


def act(env, uci: str):
    return env.step(actions.encode_move(env.board, chess.Move.from_uci(uci)))


def test_fools_mate_two_player_rewards_and_negamax_targets():
    env = TwoPlayerChess()
    ts = env.reset()
    assert ts.first() and ts.observation["to_play"] == 0
    rewards, steps = [], []
    for uci in ["f2f3", "e7e5", "g2g4", "d8h4"]:
        steps.append(ts)
        ts = act(env, uci)
        rewards.append(float(ts.reward))
    assert ts.last() and ts.discount == 0.0
    assert rewards == [0, 0, 0, 1.0]  # +1 for Black, the side that just moved
    assert env.outcome.termination == Termination.CHECKMATE and env.outcome.result == "0-1"
    assert not ts.observation["legal_actions"].any()
    # Negamax: v(s_t) = r_{t+1} - v(s_{t+1}), v(terminal) = 0.
    values, v = [], 0.0
    for r in reversed(rewards):
        v = r - v
        values.append(v)
    values.reverse()
    assert values == [-1.0, 1.0, -1.0, 1.0]  # White to move loses, Black to move wins


def test_specs_match_observations():
    env = TwoPlayerChess()
    ts = env.reset()
    for key, spec in env.observation_spec().items():
        spec.validate(ts.observation[key])
    env.action_spec().validate(np.int32(0))


def test_illegal_action_raises_and_keeps_state():
    env = TwoPlayerChess()
    env.reset()
    act(env, "e2e4")
    before = env.board.fen()
    bad = 12 * 73 + 1  # Black's "e7e5" is legal; try its e-pawn three squares instead
    with pytest.raises(IllegalActionError, match="not a legal move") as err:
        env.step(12 * 73 + 2)
    assert before in str(err.value) and "e7e4" in str(err.value)
    assert env.board.fen() == before
    ts = env.step(bad)  # the env still works
    assert ts.mid()


@pytest.mark.parametrize(
    "fen,move,termination",
    [
        ("7k/5Q2/6K1/8/8/8/8/8 w - - 0 1", "f7f8", Termination.CHECKMATE),
        ("7k/8/6K1/8/8/8/8/5Q2 w - - 0 1", "f1f7", Termination.STALEMATE),
        ("7k/8/8/8/8/8/1r6/K7 w - - 0 1", "a1b2", Termination.INSUFFICIENT_MATERIAL),
        ("7k/8/8/8/8/8/R7/K7 w - - 99 80", "a2a3", Termination.FIFTY_MOVES),
    ],
)
def test_terminations(fen, move, termination):
    env = TwoPlayerChess(fen=fen)
    env.reset()
    ts = act(env, move)
    assert ts.last()
    assert env.outcome.termination == termination
    assert float(ts.reward) == (1.0 if termination == Termination.CHECKMATE else 0.0)


def test_threefold_repetition_and_ply_cap():
    env = TwoPlayerChess()
    env.reset()
    shuffle = ["g1f3", "g8f6", "f3g1", "f6g8"] * 2
    for i, uci in enumerate(shuffle):
        ts = act(env, uci)
        assert ts.last() == (i == len(shuffle) - 1)
    assert env.outcome.termination == Termination.THREEFOLD_REPETITION
    assert ts.observation["observation"][70] == 2
    capped = TwoPlayerChess(max_plies=3)
    capped.reset()
    for uci in ["e2e4", "e7e5", "g1f3"]:
        ts = act(capped, uci)
    assert ts.last() and float(ts.reward) == 0.0
    assert capped.outcome.termination == Termination.PLY_CAP and capped.outcome.result == "1/2-1/2"


def test_step_after_end_starts_a_new_episode():
    env = TwoPlayerChess(max_plies=1)
    env.reset()
    assert act(env, "e2e4").last()
    assert env.step(0).first()


def test_single_player_random_opponent_as_black():
    env = SinglePlayerChess(RandomOpponent(seed=1), agent_color="black", max_plies=60)
    ts = env.reset()
    assert len(env.board.move_stack) == 1 and ts.observation["to_play"] == 1
    rng = np.random.default_rng(0)
    while not ts.last():
        legal = np.flatnonzero(ts.observation["legal_actions"])
        assert env.board.turn == chess.BLACK
        ts = env.step(rng.choice(legal))
        assert ts.last() or float(ts.reward) == 0.0
    assert float(ts.reward) == env.outcome.score_for(chess.BLACK)


def test_single_player_policy_opponent_and_bad_colour():
    first_legal = PolicyOpponent(lambda obs, mask: int(np.flatnonzero(mask)[0]))
    env = SinglePlayerChess(first_legal, agent_color=chess.WHITE)
    env.reset()
    ts = act(env, "e2e4")
    assert len(env.board.move_stack) == 2 and ts.mid()
    with pytest.raises(ValueError, match="agent_color"):
        SinglePlayerChess(first_legal, agent_color="red")


PGN = """[Event "fixture"]
[White "a"]
[Black "b"]
[Result "1-0"]

1. e4 e5 2. Bc4 Nc6 3. Qh5 Nf6 4. Qxf7# 1-0

[Event "fixture"]
[White "a"]
[Black "b"]
[Result "0-1"]

1. d4 d5 2. c4 0-1
"""


def test_pgn_replay_opponent_reproduces_game_and_result():
    stream = io.StringIO(PGN)
    mate = chess.pgn.read_game(stream)
    resign = chess.pgn.read_game(stream)
    env = SinglePlayerChess(PgnReplayOpponent(mate), agent_color="white")
    env.reset()
    for uci in ["e2e4", "f1c4", "d1h5", "h5f7"]:
        ts = act(env, uci)
    assert ts.last() and float(ts.reward) == 1.0
    assert env.outcome.termination == Termination.CHECKMATE
    # Black side of a game White ended by resigning after 2.c4: record end, Black wins.
    env = SinglePlayerChess(PgnReplayOpponent(resign), agent_color="black")
    env.reset()
    ts = act(env, "d7d5")
    assert ts.last() and float(ts.reward) == 1.0
    assert env.outcome.termination == Termination.GAME_RECORD_END
    # Leaving the recorded line is detected.
    env = SinglePlayerChess(PgnReplayOpponent(mate), agent_color="white")
    env.reset()
    with pytest.raises(ReplayDivergedError):
        act(env, "d2d4")


def test_single_player_against_stockfish(stockfish_path):
    opponent = StockfishOpponent(StockfishConfig(skill_level=0, move_time_s=0.01))
    env = SinglePlayerChess(opponent, agent_color="white", max_plies=20)
    ts = env.reset()
    rng = np.random.default_rng(1)
    while not ts.last():
        ts = env.step(rng.choice(np.flatnonzero(ts.observation["legal_actions"])))
        assert isinstance(ts, dm_env.TimeStep)
    env.close()
    assert env.outcome is not None
