"""Learned agents on small real transition-model checkpoints: legal play, UCI, batching."""

from __future__ import annotations

import chess
import numpy as np
import pytest

from actors.agents import make_agent
from actors.agents.random_agent import RandomAgent
from actors.batched_acting import play_games
from evaluators.match import play_game
from learners.transition.learner import TransitionLearner
from tests.learners.test_transition import real_windows, tiny_config


def tiny_checkpoint(tmp_path_factory, path: str) -> str:
    config = tiny_config(path, m=2)
    config.model.update(hidden=8, head_hidden=8)
    config.batch_size = 4
    config.checkpoint_every = 2
    workdir = str(tmp_path_factory.mktemp(path))
    codebooks = config.model.num_codebooks or 2
    windows = [real_windows(4, 2, seed=i, num_codebooks=codebooks, k=4) for i in range(3)]
    TransitionLearner(config).train(
        lambda start: iter(windows[start:]), workdir, 2, tensorboard=False
    )
    return workdir


def test_imitation_and_qvalue_play_legal_games(hybrid_ckpt, muzero_ckpt):
    for spec in (f"imitation,checkpoint={hybrid_ckpt}", f"qvalue,checkpoint={muzero_ckpt}"):
        agent = make_agent(spec)
        rec = play_game(agent, RandomAgent(1), max_plies=40)
        assert rec.pgn.headers["Termination"] != "forfeit"
        board = rec.pgn.board()
        for move in rec.pgn.mainline_moves():
            assert board.is_legal(move)
            board.push(move)


@pytest.mark.parametrize("mode", ["adversarial", "neutral"])
def test_vq_mcts_agent_plays_and_reports_visits(hybrid_ckpt, mode):
    agent = make_agent(f"vq_hybrid,checkpoint={hybrid_ckpt},simulations=8,chance_mode={mode}")
    board = chess.Board()
    out = agent.search([board])
    counts = np.asarray(out.visit_counts)[0]
    assert counts.sum() == pytest.approx(8, abs=1)  # root visits = simulations
    legal = np.zeros(4672, bool)
    from envs.chess import actions

    legal[actions.legal_action_indices(board)] = True
    assert counts[~legal].sum() == 0
    rec = play_game(agent, RandomAgent(2), max_plies=12)
    assert rec.pgn.headers["Termination"] in ("ply_cap", "checkmate", "stalemate")


def test_mcts_agent_search_does_not_depend_on_earlier_searches(hybrid_ckpt):
    """Two agents with the same seed whose earlier searches had other batch sizes give
    the same second search, and the first search's tree stays readable after it."""
    spec = f"vq_hybrid,checkpoint={hybrid_ckpt},simulations=8,seed=5"
    opened = chess.Board()
    opened.push_san("e4")
    one, other = make_agent(spec), make_agent(spec)
    first = one.search([chess.Board()])
    visits = np.asarray(first.search_tree.node_visits).copy()
    other.search([chess.Board(), opened, chess.Board()])  # padded to 4 roots
    second = one.search([opened])
    np.testing.assert_array_equal(np.asarray(first.search_tree.node_visits), visits)
    want = other.search([opened])
    np.testing.assert_array_equal(second.visit_counts, want.visit_counts)
    np.testing.assert_array_equal(second.qvalues, want.qvalues)


def test_muzero_mcts_agent_and_wrong_kind(muzero_ckpt, hybrid_ckpt):
    agent = make_agent(f"muzero,checkpoint={muzero_ckpt},simulations=6,sample_moves=2,seed=3")
    rec = play_game(RandomAgent(3), agent, max_plies=10)
    assert rec.pgn.headers["Termination"] != "forfeit"
    with pytest.raises(ValueError, match="expected one of"):
        make_agent(f"muzero,checkpoint={hybrid_ckpt}")
    with pytest.raises(ValueError, match="needs checkpoint"):
        make_agent("imitation")
    with pytest.raises(FileNotFoundError, match="neither a learner workdir"):
        make_agent("imitation,checkpoint=/nonexistent")


def test_batched_acting_matches_one_at_a_time(hybrid_ckpt):
    agent = make_agent(f"imitation,checkpoint={hybrid_ckpt}")
    calls = []
    original = agent.select_moves

    def counting(boards):
        calls.append(len(boards))
        return original(boards)

    agent.select_moves = counting
    games = play_games(agent, RandomAgent(4), num_games=6, max_plies=20)
    assert all(g.outcome is not None for g in games)
    assert max(calls) > 1  # positions of several games went through one call
    # The imitation agent is deterministic: batched choices equal single ones.
    boards = [g.game.board.copy() for g in games]
    for b in boards:
        while b.move_stack and len(b.move_stack) > 3:
            b.pop()
    batched = original(boards)
    single = [original([b])[0] for b in boards]
    assert batched == single


def test_batches_are_padded_to_power_of_two_buckets():
    from actors.agents.learned import bucket_size, pad_rows

    assert [bucket_size(n) for n in (1, 2, 3, 4, 5, 8, 9, 33)] == [1, 2, 4, 4, 8, 8, 16, 64]
    x = np.arange(6).reshape(3, 2)
    np.testing.assert_array_equal(pad_rows(x, 4), [[0, 1], [2, 3], [4, 5], [0, 1]])
    assert pad_rows(x, 3) is x


def test_sticky_sizes_keep_a_compiled_batch_until_it_is_four_times_too_big():
    from actors.agents.learned import sticky_size

    sizes: set[int] = set()
    seen = []
    for n in (20, 17, 12, 9, 8, 5, 3, 2, 1):  # the games of a batch ending
        size = sticky_size(n, sizes, 4)
        sizes.add(size)
        seen.append(size)
    assert seen == [32, 32, 32, 32, 8, 8, 8, 2, 2]
    assert sticky_size(40, sizes, 4) == 64  # a bigger batch compiles its own size
    # shrink_ratio 1: one size per power of two, as bucket_size alone
    assert [sticky_size(n, {32, 16}, 1) for n in (20, 9, 16)] == [32, 16, 16]
