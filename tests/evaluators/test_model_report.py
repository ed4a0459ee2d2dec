"""Transition-model report: metrics checked against the model's own logits, CLI outputs."""

from __future__ import annotations

import dataclasses
import itertools
import json
import os

import jax.numpy as jnp
import numpy as np
import pytest

from actors.agents.model_bundle import ModelBundle
from beam_jobs import game_processing, pgn_io, schema, splits
from envs.chess import actions as chess_actions
from envs.chess import observation as chess_obs
from evaluators import model_report
from learners.transition import losses, paths
from tests.conftest import REPO_ROOT
from tests.learners.test_transition import real_windows

FIXTURE = os.path.join(REPO_ROOT, "fixtures", "chess", "games.pgn")


def with_legal_masks(window: dict) -> dict:
    """Adds legal_mask [B, M, 4672] rebuilt from the observations."""
    obs = window["observation"]
    mask = np.zeros((*obs.shape[:2], 4672), bool)
    for i, j in itertools.product(range(obs.shape[0]), range(obs.shape[1])):
        board = chess_obs.decode_board(obs[i, j].astype(np.int32))
        mask[i, j, chess_actions.legal_action_indices(board)] = True
    return {**window, "legal_mask": mask}


def write_records(directory, view: str, num_games: int = 8, num_codebooks: int = 0) -> str:
    """A GZIP TFRecord shard of the first fixture games; returns its glob.

    With ``num_codebooks`` the trajectories carry random codes in [0, 4), as the
    code-labelling job would write them.
    """
    import tensorflow as tf

    settings = game_processing.JobSettings(view=view, split_rule=splits.SplitRule.parse("none"))
    chunk = next(pgn_io.index_file(FIXTURE, games_per_chunk=num_games))
    rng = np.random.default_rng(0)
    os.makedirs(directory, exist_ok=True)
    path = os.path.join(directory, f"trajectories-00000{schema.RECORD_SUFFIX}")
    options = tf.io.TFRecordOptions(compression_type=schema.COMPRESSION)
    with tf.io.TFRecordWriter(path, options) as writer:
        for offset, data in itertools.islice(pgn_io.read_chunk_games(chunk), num_games):
            records, _ = game_processing.process_game(FIXTURE, offset, data, settings)
            for _, record in records:
                if num_codebooks:
                    traj = schema.deserialize(record)
                    codes = rng.integers(0, 4, (traj.num_steps, num_codebooks)).astype(np.int16)
                    record = schema.serialize(
                        dataclasses.replace(traj, codes=codes, codes_source="test")
                    )
                writer.write(record)
    return os.path.join(directory, f"trajectories-*{schema.RECORD_SUFFIX}")


def path_batch(bundle, window):
    """The path batch (device arrays) the bundle's model unrolls on."""
    batch = paths.path_batch(window, bundle.path, bundle.spec.num_codebooks)
    return {k: jnp.asarray(v) for k, v in batch.items()}


def test_accuracies_match_numpy_on_the_models_own_logits(hybrid_ckpt):
    bundle = ModelBundle.load(hybrid_ckpt)
    m = bundle.model.config.unroll_steps
    kinds = paths.step_kinds(bundle.path, m)
    window = with_legal_masks(real_windows(6, m, seed=5, k=bundle.spec.codebook_size))
    window["policy_mask"][[1, 4], 1] = 0.0  # two padding steps at agent step 1

    def unroll():
        batch = path_batch(bundle, window)
        return losses.unroll(bundle.network, bundle.params, batch, kinds)

    # Label the model's favourite legal move and code in windows 0-3, step after
    # step (labels feed the later steps), so the accuracies are neither 0 nor 1.
    for step in range(m):
        logits = np.asarray(unroll()[2 * step]["policy_logits"])
        best = np.argmax(np.where(window["legal_mask"][:, step], logits, -np.inf), -1)
        window["action"][:4, step] = best[:4]
        code_logits = np.asarray(unroll()[2 * step + 1]["code_logits"])
        window["codes"][:4, step] = np.argmax(code_logits, -1)[:4]
    report = model_report.compute_report(bundle, [window])
    by = report["by_agent_step"]
    assert by["policy_top1_legal"][1] >= 0.75 and by["code_top1"][1] >= 0.75
    assert by["policy_top1_legal"][0] < 1.0 or by["code_top1"][0] < 1.0

    # Independent numpy computation from the unrolled logits.
    outs = unroll()
    root_logits = np.asarray(bundle.root(window["observation"][:, 0]).prior_logits)
    np.testing.assert_allclose(np.asarray(outs[0]["policy_logits"]), root_logits, atol=1e-5)
    for agent_step in range(m):
        logits = np.asarray(outs[2 * agent_step]["policy_logits"])
        acts = window["action"][:, agent_step]
        real = window["policy_mask"][:, agent_step] > 0
        top1 = np.argmax(logits, -1) == acts
        legal_logits = np.where(window["legal_mask"][:, agent_step], logits, -np.inf)
        top1_legal = np.argmax(legal_logits, -1) == acts
        top5 = (np.argsort(-logits, -1)[:, :5] == acts[:, None]).any(-1)
        assert by["policy_top1"][agent_step] == pytest.approx(top1[real].mean())
        assert by["policy_top1_legal"][agent_step] == pytest.approx(top1_legal[real].mean())
        assert by["policy_top5"][agent_step] == pytest.approx(top5[real].mean())
        assert by["real_moves"][agent_step] == real.sum()
        # Code of agent step m's transition at model step 2m + 1 (factorised head).
        code_logits = np.asarray(outs[2 * agent_step + 1]["code_logits"])
        hit = (np.argmax(code_logits, -1) == window["codes"][:, agent_step]).all(-1)
        assert by["code_top1"][agent_step] == pytest.approx(hit[real].mean())
        v = np.asarray(outs[2 * agent_step]["value"])
        z = window["value_target"][:, agent_step]
        assert by["value_mse"][agent_step] == pytest.approx(np.mean((v - z) ** 2), rel=1e-5)
        assert by["value_sign_accuracy"][agent_step] == pytest.approx(
            np.mean(np.sign(v) == np.sign(z))
        )
    assert report["root"]["policy_top1"] == report["by_agent_step"]["policy_top1"][0]
    assert report["windows"] == 6 and report["real_moves"] == 6 * m - 2
    for key in ("policy_top1", "policy_top5", "policy_top1_legal", "policy_top5_legal"):
        assert report["root"][key] is not None
    # The dataset's actions are legal here, so restricting pi can only help.
    for s in range(m):
        by = report["by_agent_step"]
        assert by["policy_top5"][s] >= by["policy_top1"][s]
        assert by["policy_top5_legal"][s] >= by["policy_top5"][s]
        assert by["policy_top1_legal"][s] >= by["policy_top1"][s]
        assert 1.0 <= by["code_perplexity"][s] <= bundle.spec.codebook_size**2


def test_a_move_the_model_ranks_first_scores_one(muzero_ckpt):
    bundle = ModelBundle.load(muzero_ckpt)
    m = bundle.model.config.unroll_steps
    window = with_legal_masks(real_windows(4, m, seed=2))
    batch = path_batch(bundle, window)
    outs = losses.unroll(bundle.network, bundle.params, batch, paths.step_kinds(bundle.path, m))
    # Root: the model's own favourite legal move is the label -> legal top-1 == 1.
    legal_logits = np.where(window["legal_mask"][:, 0], np.asarray(outs[0]["policy_logits"]), -1e9)
    window["action"][:, 0] = np.argmax(legal_logits, -1)
    report = model_report.compute_report(bundle, [window])
    assert report["root"]["policy_top1_legal"] == 1.0
    assert report["root"]["policy_top5_legal"] == 1.0
    assert report["by_agent_step"]["policy_top1"][0] == report["root"]["policy_top1"]
    assert len(report["by_agent_step"]["policy_top1"]) == m
    assert "code_top1" not in report["by_agent_step"]


def test_masked_steps_are_excluded_and_padding_changes_nothing(hybrid_ckpt):
    bundle = ModelBundle.load(hybrid_ckpt)
    m = bundle.model.config.unroll_steps
    window = with_legal_masks(real_windows(5, m, seed=7, k=bundle.spec.codebook_size))
    window["policy_mask"][:, m - 1] = [1, 0, 0, 1, 0]
    base = model_report.compute_report(bundle, [window])
    changed = {k: v.copy() for k, v in window.items()}
    masked = changed["policy_mask"][:, m - 1] == 0
    # The last step's action feeds only later (absent) steps; its code is masked too.
    changed["action"][masked, m - 1] = (changed["action"][masked, m - 1] + 17) % 4672
    changed["codes"][masked, m - 1] = (changed["codes"][masked, m - 1] + 1) % 4
    other = model_report.compute_report(bundle, [changed])
    for key in ("policy_top1", "policy_top5", "policy_top1_legal", "policy_ce", "code_top1"):
        assert other["by_agent_step"][key] == pytest.approx(base["by_agent_step"][key])
    assert base["by_agent_step"]["real_moves"][m - 1] == 2
    assert base["by_model_step"]["code_count"][2 * m - 1] == 2
    # Changing a real step's action does change the metrics (the test can fail).
    changed["action"][0, m - 1] = (changed["action"][0, m - 1] + 17) % 4672
    third = model_report.compute_report(bundle, [changed])
    assert third["by_agent_step"]["policy_ce"][m - 1] != pytest.approx(
        base["by_agent_step"]["policy_ce"][m - 1]
    )
    # Two batches, the last zero-padded to the batch size, equal one big batch.
    halves = [{k: v[:3] for k, v in window.items()}, {k: v[3:] for k, v in window.items()}]
    padded = model_report.compute_report(bundle, halves, batch_size=3)
    assert padded["padded_windows"] == 1 and padded["windows"] == 5
    for key in ("policy_top1", "value_mse", "code_ce", "reward_mse"):
        assert padded["by_agent_step"][key] == pytest.approx(base["by_agent_step"][key], rel=1e-5)


@pytest.mark.parametrize("path", ["vq_hybrid", "muzero_two_player"])
def test_cli_writes_report_and_plots(path, hybrid_ckpt, muzero_ckpt, tmp_path):
    vq = path == "vq_hybrid"
    ckpt = hybrid_ckpt if vq else muzero_ckpt
    view = "single" if vq else "two"
    # Real window_dataset reads: VQ paths must ask for the labelled codes (else the
    # path batch has none), MuZero paths must not (the records are unlabelled).
    records = write_records(str(tmp_path / "records"), view, num_codebooks=2 if vq else 0)
    out = tmp_path / "out"
    step_dir = os.path.join(ckpt, "checkpoints", "2")
    argv = ["--checkpoint", step_dir, "--records", records, "--out", str(out)]
    model_report.main([*argv, "--windows", "7", "--batch_size", "4", "--seed", "1"])
    report = json.loads((out / "model_report.json").read_text())
    assert report["path"] == path and report["step"] == 2 and report["records"] == records
    assert report["windows"] == 7 and report["padded_windows"] == 1
    assert report["checkpoint"] == os.path.abspath(step_dir)
    m = 2
    by = report["by_agent_step"]
    for key in ("policy_top1", "policy_top5", "value_mse", "value_sign_accuracy", "reward_mse"):
        assert len(by[key]) == m and all(v is not None for v in by[key]), key
    assert set(report["root"]) >= {"policy_top1", "policy_top5", "policy_top1_legal"}
    assert report["root"]["policy_top1_legal"] is not None  # records carry legal masks
    assert 0 < report["real_moves"] <= 7 * m
    assert (out / "policy_accuracy.png").exists() and (out / "value_mse.png").exists()
    scalars = model_report.summary_scalars(report)
    assert scalars["model/root/policy_top1"] == report["root"]["policy_top1"]
    if vq:
        assert len(by["code_top1"]) == m and len(by["code_perplexity"]) == m
        assert (out / "code_accuracy.png").exists()
    else:
        assert "code_top1" not in by and not (out / "code_accuracy.png").exists()


def test_bad_inputs_name_the_input(hybrid_ckpt, tmp_path):
    missing = str(tmp_path / "no_such_run")
    with pytest.raises(FileNotFoundError, match="no_such_run"):
        model_report.main(["--checkpoint", missing, "--records", "x", "--out", str(tmp_path)])
    glob = str(tmp_path / "nothing-*.tfrecord.gz")
    with pytest.raises(FileNotFoundError, match="nothing-"):
        model_report.main(["--checkpoint", hybrid_ckpt, "--records", glob, "--out", str(tmp_path)])
    two = write_records(str(tmp_path / "two"), "two", num_games=1)
    with pytest.raises(ValueError, match="'two'-view"):
        model_report.main(["--checkpoint", hybrid_ckpt, "--records", two, "--out", str(tmp_path)])
    with pytest.raises(ValueError, match="no windows"):
        model_report.compute_report(ModelBundle.load(hybrid_ckpt), [])


def test_continuous_evaluator_adds_the_model_report(hybrid_ckpt, tmp_path):
    """The dashboard gets the report's scalars and plots for every checkpoint."""
    from evaluators.continuous import ContinuousEvalConfig, ContinuousEvaluator
    from tests.evaluators.test_continuous import scalars_in

    records = write_records(tmp_path / "recs", "single", num_games=4, num_codebooks=2)
    config = ContinuousEvalConfig(
        checkpoint_dir=os.path.join(hybrid_ckpt, "checkpoints"),
        logdir=str(tmp_path / "eval"),
        agent_template="imitation,checkpoint={checkpoint}",
        opponents=("random,seed=3",),
        games_per_opponent=1,
        max_plies=10,
        report_records=records,
        report_windows=16,
    )
    evaluator = ContinuousEvaluator(config)
    assert evaluator.run_once() == [2]
    evaluator.close()
    tags = scalars_in(str(tmp_path / "eval")).Tags()["tensors"]
    assert "model/root/policy_top1" in tags and "plots/policy_accuracy" in tags
    report = json.loads(
        (
            tmp_path / "eval" / "suites" / "step_2" / "model_report_2" / "model_report.json"
        ).read_text()
    )
    assert report["path"] == "vq_hybrid" and report["windows"] == 8  # one per trajectory
