"""The reward probe: one agent step per legal move, the mates' reward against the rest."""

from __future__ import annotations

import json

import chess
import jax
import numpy as np
import pytest

from actors.agents.model_bundle import ModelBundle
from envs.chess import actions as chess_actions
from envs.chess import observation as chess_obs
from evaluators import reward_probe

BACK_RANK = '6k1/5ppp/8/8/8/8/5PPP/R5K1 w - - bm Ra8#; id "back rank"; c0 "mate1";'
TWO_ROOKS = '6k1/5ppp/8/8/8/8/5PPP/RR4K1 w - - bm Ra8# Rb8#; id "two rooks"; c0 "mate1";'
WIN_QUEEN = '4k3/8/8/3q4/8/8/8/3RK3 w - - bm Rxd5; id "hanging queen"; c0 "material";'


def write_suite(tmp_path):
    path = tmp_path / "suite.epd"
    path.write_text("\n".join([BACK_RANK, TWO_ROOKS, WIN_QUEEN]) + "\n")
    return str(path)


def test_muzero_rewards_match_the_search_step_and_the_counts(tmp_path, muzero_ckpt):
    bundle = ModelBundle.load(str(muzero_ckpt))
    positions = reward_probe.suite_positions(write_suite(tmp_path), "mate1", None)
    assert len(positions) == 2  # the material position is another theme
    board, mates = positions[1]
    legal = np.asarray(chess_actions.legal_action_indices(board))
    obs = np.repeat(chess_obs.encode_observation(board)[None], len(legal), 0)
    rewards = reward_probe.step_rewards(bundle)(obs, legal)
    # The same step through the search's recurrent function.
    root = bundle.root(obs)
    out, _ = bundle.recurrent_fn(bundle.params, jax.random.PRNGKey(0), legal, root.embedding)
    np.testing.assert_allclose(rewards, np.asarray(out.reward), rtol=1e-5, atol=1e-6)
    row = reward_probe.probe(bundle, positions)
    mate_rows = [chess_actions.decode_move(board, a) in mates for a in legal]
    assert sum(mate_rows) == 2
    best_mate = max(r for r, m in zip(rewards, mate_rows, strict=True) if m)
    assert 0 <= row["mate_on_top"] <= 2 and row["step"] == bundle.step
    assert isinstance(row["mate_reward_median"], float)
    first = reward_probe.probe(bundle, positions[1:])
    assert first["mate_reward_median"] == pytest.approx(best_mate, rel=1e-5)


def test_vq_model_and_cli(tmp_path, hybrid_ckpt):
    out = tmp_path / "out"
    suite = write_suite(tmp_path)
    assert (
        reward_probe.main(["--checkpoint", str(hybrid_ckpt), "--suite", suite, "--out", str(out)])
        == 0
    )
    report = json.loads((out / "reward_probe.json").read_text())
    assert report["positions"] == 2 and report["theme"] == "mate1"
    (row,) = report["models"].values()
    assert np.isfinite(row["mate_reward_median"]) and 0 <= row["mate_on_top_rate"] <= 1


def test_bad_suites_are_named(tmp_path):
    suite = write_suite(tmp_path)
    with pytest.raises(ValueError, match="no position with theme 'mate2'"):
        reward_probe.suite_positions(suite, "mate2", None)
    bad = chess.Board("6k1/5ppp/8/8/8/8/5PPP/R5K1 w - - 0 1")
    with pytest.raises(ValueError, match="none of its bm moves"):
        reward_probe.probe(_FakeBundle(), [(bad, {chess.Move.from_uci("b1b8")})])


class _FakeBundle:
    """Stands in for a bundle whose rewards are never read: the suite check comes first."""

    stochastic = False
    step = 0

    def __getattr__(self, name):
        raise AssertionError(f"the probe read {name} before checking the suite")
