"""Factorised state VQVAE learner: the agent code carries the action; logging and reports."""

import json

import chess
import numpy as np
import pytest

from configs import state_vqvae as configs
from envs.chess import actions, observation
from evaluators import vqvae_report
from learners.state_vqvae import data as data_lib
from learners.state_vqvae.learner import StateVQVAELearner, model_config, restore_state
from tests.learners.test_state_vqvae_learner import PGN, tiny_config


def tiny_factorised_config():
    c = configs.get_config("cpu_small_factorised")
    base = tiny_config()  # the non-factorised tiny model, plus the agent set below
    for key in ("batch_size", "checkpoint_every", "log_every", "eval_every", "usage_window"):
        c[key] = base[key]
    c.tensorboard = False
    c.prefetch = 0
    c.model.update({k: v for k, v in base.model.items() if k in c.model})
    c.model.agent_num_blocks = 1
    c.vq.num_codes = base.vq.num_codes
    c.vq.code_dim = base.vq.code_dim
    # 16 agent codes per codebook: one codebook alone can tell the 16 actions apart.
    # A fast-tracking quantiser (low EMA decay) so that codes follow the encoder
    # of a tiny model trained at a high learning rate instead of collapsing.
    c.agent_vq.num_codes = 16
    c.agent_vq.code_dim = 8
    c.agent_vq.decay = 0.8
    c.vq.decay = 0.8
    c.optim.learning_rate = 1e-2
    return c


def test_variants():
    for variant, base in (("cpu_small_factorised", "cpu_small"), ("paper_factorised", "paper")):
        c, b = configs.get_config(variant), configs.get_config(base)
        m = model_config(c)
        assert m.factorised and not model_config(b).factorised
        assert (m.num_env_codebooks, m.num_agent_codebooks) == (2, 2)
        assert m.agent_vq.num_codes == 64 and m.agent_vq.code_dim == m.vq.code_dim
        mb = model_config(b)
        assert (m.num_blocks, m.hidden, m.afterstate, m.vq) == (
            mb.num_blocks,
            mb.hidden,
            mb.afterstate,
            mb.vq,
        )
        assert "agent_vq" not in b  # non-factorised configs are unchanged
    assert model_config(configs.get_config("paper_factorised")).agent_blocks == 16
    with pytest.raises(ValueError):
        configs.get_config("paper_main_text_factorised")


def _same_state_batch():
    """16 transitions from the initial position: same s_t, 16 different actions."""
    board = chess.Board()
    moves = list(board.legal_moves)[:16]
    obs, act, nxt = [], [], []
    for move in moves:
        obs.append(observation.encode_observation(board))
        act.append(actions.encode_move(board, move))
        after = board.copy()
        after.push(move)
        after.push(next(iter(after.legal_moves)))
        nxt.append(observation.encode_observation(after))
    return {"obs": np.stack(obs), "action": np.array(act, np.int32), "next_obs": np.stack(nxt)}


@pytest.fixture(scope="module")
def learner():
    return StateVQVAELearner(tiny_factorised_config())


def test_agent_code_reconstructs_actions(learner):
    # s_t is the same in every row, so the action head can only beat 1/16 through
    # the agent code.
    batch = _same_state_batch()
    state = learner.init(batch)
    acc = []
    for _ in range(120):
        state, m = learner.train_step(state, batch)
        acc.append(float(m["action_accuracy"]))
    assert acc[0] <= 0.125
    v = learner.evaluate(state, [batch])
    assert v["action_accuracy"] >= 0.5, (v["action_accuracy"], acc[-10:])
    assert v["agent_usage_0"] > 0.25 or v["agent_usage_1"] > 0.25


def test_train_logs_agent_metrics_and_report(learner, tmp_path):
    transitions = data_lib.pgn_string_transitions(PGN)
    c = learner.config
    learner.train(
        lambda start: data_lib.random_batches(transitions, c.batch_size, c.seed, start),
        str(tmp_path / "run"),
        num_steps=4,
        make_valid_batches=lambda: data_lib.sequential_batches(transitions.slice(40), 32),
        log_fn=None,
    )
    text = (tmp_path / "run" / "metrics.jsonl").read_text()
    for key in (
        "train/action_accuracy",
        "train/agent_usage_1",
        "train/agent_perplexity_0",
        "train/usage_0",
        "valid/action_accuracy",
        "valid/agent_usage_0",
        "valid/exact_match",
    ):
        assert f'"{key}"' in text, key
    restored_learner, state = restore_state(c, str(tmp_path / "run" / "checkpoints"))
    assert int(state.step) == 4 and restored_learner.factorised
    report = vqvae_report.compute_report(restored_learner, state, transitions, 32, 0)
    assert 0.0 <= report["action_accuracy"] <= 1.0
    assert len(report["agent_codebooks"]) == 2 and len(report["codebooks"]) == 2
    # The saved config.json round-trips into a factorised learner.
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved["agent_vq"]["num_codebooks"] == 2


def test_warm_start_copies_matching_arrays_only(learner, tmp_path):
    """init_from copies every same-path, same-shape array of another run (the env
    encoder and codebooks of a non-factorised model); the agent parts stay fresh."""
    import jax

    transitions = data_lib.pgn_string_transitions(PGN)
    plain = configs.get_config("cpu_small")
    for key in ("batch_size", "tensorboard", "prefetch", "checkpoint_every", "log_every"):
        plain[key] = learner.config[key]
    plain.model.update({k: v for k, v in learner.config.model.items() if k != "agent_num_blocks"})
    plain.vq.update(learner.config.vq.to_dict())
    source_learner = StateVQVAELearner(plain)
    source_learner.train(
        lambda start: data_lib.random_batches(transitions, 16, 0, start),
        str(tmp_path / "plain"),
        num_steps=3,
        log_fn=None,
    )
    _, source = restore_state(plain, str(tmp_path / "plain" / "checkpoints"))
    fresh = learner.init(_same_state_batch())
    warm, copied = learner.warm_start(fresh, str(tmp_path / "plain"))
    assert "['encoder']['input_proj']" in copied
    assert not any("agent" in name for name in copied)
    src = jax.tree_util.tree_leaves(source.params["encoder"])
    dst = jax.tree_util.tree_leaves(warm.params["encoder"])
    for a, b in zip(src, dst, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(  # the codebooks came along
        np.asarray(jax.tree_util.tree_leaves(source.vq_state["quantizer"])[0]),
        np.asarray(jax.tree_util.tree_leaves(warm.vq_state["quantizer"])[0]),
    )
    for a, b in zip(  # the agent encoder keeps its fresh initialisation
        jax.tree_util.tree_leaves(fresh.params["agent_encoder"]),
        jax.tree_util.tree_leaves(warm.params["agent_encoder"]),
        strict=True,
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert int(warm.step) == 0
    with pytest.raises(FileNotFoundError, match="missing-run"):
        learner.warm_start(fresh, str(tmp_path / "missing-run"))
