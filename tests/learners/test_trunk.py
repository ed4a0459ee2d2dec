"""Trunk pre-training: position rows from PGN, the stream, the learner, resume and warm starts."""

from __future__ import annotations

import json
import os

import chess
import jax
import numpy as np
import pytest

from configs import transition as transition_configs
from configs import trunk as trunk_configs
from envs.chess import actions as chess_actions
from envs.chess import observation as chess_obs
from learners.trunk import positions
from learners.trunk.__main__ import train
from learners.trunk.learner import TrunkLearner, device_batch
from tests.conftest import REPO_ROOT

FIXTURE = os.path.join(REPO_ROOT, "fixtures", "chess", "games.pgn")
FIXTURE_XZ = FIXTURE + ".xz"


def write_pgn(path, games):
    """games: list of (movetext, result)."""
    with open(path, "w") as f:
        for i, (moves, result) in enumerate(games):
            f.write(f'[Event "t{i}"]\n[Result "{result}"]\n\n{moves} {result}\n\n')
    return str(path)


def test_encode_game_matches_the_environment_encoders():
    sans = ["f3", "e5", "g4", "Qh4#"]
    rows = positions.encode_game(sans, "0-1")
    board = chess.Board()
    for ply, san in enumerate(sans):
        np.testing.assert_array_equal(
            rows["observation"][ply], chess_obs.encode_observation(board).astype(np.uint8)
        )
        move = board.parse_san(san)
        assert rows["action"][ply] == chess_actions.encode_move(board, move)
        board.push(move)
    # Black won: White to move sees -1, Black +1; plies to the end count down.
    np.testing.assert_array_equal(rows["value"], [-1, 1, -1, 1])
    np.testing.assert_array_equal(rows["plies_left"], [4, 3, 2, 1])
    assert positions.encode_game(["e4", "e4"], "1-0") is None  # illegal second move


def test_game_sequence_is_round_robin_and_skips_bad_games(tmp_path):
    a = write_pgn(tmp_path / "a.pgn", [("1. e4 e5", "1-0"), ("1. d4", "*"), ("1. c4", "0-1")])
    b = write_pgn(tmp_path / "b.pgn", [("1. Nf3", "1/2-1/2")])
    counts = positions.GameCounts()
    games = list(positions.game_sequence([a, b], counts, repeat=False))
    assert games == [(["e4", "e5"], "1-0"), (["Nf3"], "1/2-1/2"), (["c4"], "0-1")]
    assert counts.read == 4 and counts.bad == 1  # the unfinished "*" game
    endless = positions.game_sequence([b])
    assert [next(endless) for _ in range(3)] == [(["Nf3"], "1/2-1/2")] * 3  # epochs repeat
    with pytest.raises(ValueError, match="no PGN files"):
        next(positions.game_sequence([]))
    empty = write_pgn(tmp_path / "empty.pgn", [("1. e4", "*")])
    with pytest.raises(ValueError, match="no readable game"):
        next(positions.game_sequence([empty]))


def test_stream_batches_skip_and_fixed_positions(tmp_path):
    stream = positions.PositionStream([FIXTURE], batch_size=32, shuffle_buffer=500, seed=1)
    batch = next(stream)
    assert batch["observation"].shape == (32, 72) and batch["observation"].dtype == np.uint8
    assert set(np.unique(batch["value"])) <= {-1.0, 0.0, 1.0}
    assert np.all(batch["plies_left"] >= 1)
    assert stream.positions_read == 500 + 32
    # Skipping: the first rows of the skipped stream come from later games.
    rows = {k: np.concatenate([g[k] for g in _first_games(3)]) for k in positions.ROW_KEYS}
    skipped = positions.PositionStream(
        [FIXTURE], 8, shuffle_buffer=8, seed=0, skip_positions=len(rows["action"])
    )
    later = {
        k: np.concatenate([g[k] for g in _first_games(4)])[len(rows["action"]) :] for k in rows
    }
    got = skipped._buffer["observation"]
    np.testing.assert_array_equal(got, later["observation"][:8])
    # A fixed sample is the same for the same seed, and asks for no more than exists.
    one = positions.fixed_positions([FIXTURE_XZ], 100, game_stride=3, seed=0)
    two = positions.fixed_positions([FIXTURE_XZ], 100, game_stride=3, seed=0)
    np.testing.assert_array_equal(one["observation"], two["observation"])
    with pytest.raises(ValueError, match="fewer than the"):
        positions.fixed_positions([FIXTURE], 10**7)
    with pytest.raises(ValueError, match="batch_size"):
        positions.PositionStream([FIXTURE], 64, shuffle_buffer=32)


def _first_games(n):
    out = []
    for sans, result in positions.game_sequence([FIXTURE], repeat=False):
        if len(out) == n:
            break
        out.append(positions.encode_game(sans, result))
    return out


def test_learner_fits_a_fixed_batch():
    config = trunk_configs.get_config("tiny")
    config.num_steps = 300
    config.optim.update(peak_learning_rate=1e-2, warmup_steps=1)
    learner = TrunkLearner(config)
    rows = positions.fixed_positions([FIXTURE], 16, seed=0)
    state = learner.init(rows)
    assert set(state.params) == {
        "repr_in",
        "repr_fields",
        "repr_stack",
        "repr_norm",
        "pred_stack",
        "heads",
    }
    batch = device_batch(rows)
    first = learner.eval_step(state.params, batch)
    for _ in range(100):
        state, _ = learner.train_step(state, batch)
    last = learner.eval_step(state.params, batch)
    assert float(last["policy_ce"]) < 0.5 * float(first["policy_ce"])
    assert float(last["policy_top1"]) > 0.8
    assert float(last["value_mse"]) < float(first["value_mse"])
    flops = learner.flops_per_step(rows)
    assert flops is None or flops > 0
    with pytest.raises(ValueError, match="num_codebooks"):
        bad = trunk_configs.get_config("tiny")
        bad.model.num_codebooks = 2
        TrunkLearner(bad)


def _tiny(steps):
    c = trunk_configs.get_config("tiny")
    c.num_steps = steps
    c.data.update(train_pgn=FIXTURE, valid_pgn=FIXTURE_XZ, valid_fics_pgn="")
    return c


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """(workdir, final state) of a tiny trunk trained 10 steps on the fixture games."""
    workdir = str(tmp_path_factory.mktemp("trunk") / "run")
    return workdir, train(_tiny(10), workdir, log_fn=None)


def test_train_resumes_and_loads_as_an_imitation_agent(tmp_path, tiny_run):
    import shutil

    from actors.agents import make_agent

    lines = []
    shutil.copytree(tiny_run[0], tmp_path, dirs_exist_ok=True)
    state = train(_tiny(20), str(tmp_path), log_fn=lines.append)
    assert int(state.step) == 20 and "resumed from step 10" in lines
    assert any(ln.startswith("valid step 20: main/loss") for ln in lines)
    assert json.loads((tmp_path / "config.json").read_text())["kind"] == "trunk"
    assert json.loads((tmp_path / "flops.json").read_text())["batch_size"] == 32
    from evaluators import position_accuracy

    out = tmp_path / "accuracy"
    args = [
        "--checkpoint",
        str(tmp_path),
        "--pgn",
        FIXTURE_XZ,
        "--positions",
        "64",
        "--out",
        str(out),
    ]
    assert position_accuracy.main(args) == 0
    scored = json.loads((out / "position_accuracy.json").read_text())["results"][str(tmp_path)]
    r = scored["games.pgn.xz"]
    assert scored["step"] == 20 and r["positions"] == 64
    assert 0.0 <= r["top1"] <= r["top1_legal"] <= 1.0 and r["top1"] <= r["top5"]
    assert position_accuracy.main(args[:1] + [str(tmp_path / "none")] + args[2:]) == 2
    agent = make_agent(f"imitation,checkpoint={tmp_path}")
    board = chess.Board()
    assert agent.select_move(board) in board.legal_moves
    with pytest.raises(ValueError, match="trunk"):
        make_agent(f"mcts,checkpoint={tmp_path}")
    with pytest.raises(SystemExit, match="train_pgn"):
        bad = _tiny(5)
        bad.data.train_pgn = str(tmp_path / "missing.pgn")
        train(bad, str(tmp_path / "other"), log_fn=None)


def test_transition_path_warm_starts_from_a_trunk(tmp_path, tiny_run):
    from learners.transition.learner import TransitionLearner
    from tests.learners.test_transition import real_windows

    trunk_dir, trunk = tiny_run
    c = transition_configs.make("muzero_two_player", "cpu_small")
    c.model.update({k: v for k, v in _tiny(1).model.items() if k not in ("num_codebooks",)})
    c.unroll_steps = 3
    c.batch_size = 8
    learner = TransitionLearner(c)
    fresh = learner.init(real_windows(8, 3, num_codebooks=1))
    warm, copied = learner.warm_start(fresh, trunk_dir)
    assert set(copied) == {
        "heads",
        "pred_stack",
        "repr_fields",
        "repr_in",
        "repr_norm",
        "repr_stack",
    }
    for name in copied:
        jax.tree_util.tree_map(np.testing.assert_array_equal, warm.params[name], trunk.params[name])
    jax.tree_util.tree_map(
        np.testing.assert_array_equal, warm.params["action_stack"], fresh.params["action_stack"]
    )
    with pytest.raises(ValueError, match="no checkpoint"):
        learner.warm_start(fresh, str(tmp_path / "nothing"))


@pytest.mark.parametrize("path", ["vq_pure", "muzero_two_player"])  # the other two: same code
def test_cpu_trunk_paths_hold_every_trunk_parameter(path):
    """Each planning path's cpu_trunk model has the trunk's parameters, same names and
    shapes, so a warm start from the trunk copies all of it."""
    from learners.transition.learner import TransitionLearner
    from tests.learners.test_transition import real_windows

    c = transition_configs.get_config(f"{path}_cpu_trunk")
    assert c.init_from == transition_configs.TRUNK_RUN
    m = max(c.model.num_codebooks, 1)
    window = real_windows(2, 2, num_codebooks=m)
    path_params = jax.eval_shape(lambda: TransitionLearner(c).init(window)).params
    rows = positions.fixed_positions([FIXTURE], 2)
    trunk_params = jax.eval_shape(
        TrunkLearner(trunk_configs.get_config("cpu_6x64")).init, rows
    ).params
    flat_path = {
        jax.tree_util.keystr(k): v.shape
        for k, v in jax.tree_util.tree_leaves_with_path(path_params)
    }
    flat_trunk = {
        jax.tree_util.keystr(k): v.shape
        for k, v in jax.tree_util.tree_leaves_with_path(trunk_params)
    }
    assert {k: flat_path.get(k) for k in flat_trunk} == flat_trunk
    with pytest.raises(ValueError, match="unknown scale"):
        transition_configs.make(path, "cpu_huge")


def test_committed_trunk_loads_and_knows_the_openings():
    from actors.agents import make_agent
    from actors.agents.model_bundle import ModelBundle

    path = os.path.join(REPO_ROOT, "pretrained", "trunk_cpu_6x64")
    bundle = ModelBundle.load(path)
    assert bundle.path == "trunk" and bundle.step > 0
    board = chess.Board()
    board.push_san("e4")
    logits = np.asarray(bundle.root(chess_obs.encode_observation(board)[None]).prior_logits)[0]
    top5 = {chess_actions.decode_move(board, int(a)).uci() for a in np.argsort(-logits)[:5]}
    assert {"e7e5", "c7c5"} <= top5  # the two main replies to 1. e4
    agent = make_agent(f"imitation,checkpoint={path}")
    assert agent.select_move(board) in board.legal_moves
