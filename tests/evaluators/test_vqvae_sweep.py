"""The number-of-codes sweep: one trained and reported model per K, resumable."""

import json
import os

import pytest

from configs.loading import apply_overrides
from evaluators import vqvae_report, vqvae_sweep
from learners.state_vqvae import data as data_lib
from learners.state_vqvae.learner import restore_state
from tests.learners.test_state_vqvae_learner import PGN, tiny_config


@pytest.fixture(scope="module")
def transitions():
    return data_lib.pgn_string_transitions(PGN)


@pytest.fixture(scope="module")
def swept(tmp_path_factory, transitions):
    root = tmp_path_factory.mktemp("sweep")
    config = tiny_config()
    rows = vqvae_sweep.run_sweep(
        config,
        [8, 4],
        4,
        str(root / "runs"),
        str(root / "out"),
        transitions,
        transitions,
        reply_samples=10,
        log_fn=lambda m: None,
    )
    return root, config, rows


def test_one_row_per_number_of_codes_in_order(swept):
    root, _, rows = swept
    assert [r["num_codes"] for r in rows] == [4, 8]
    for r in rows:
        assert r["step"] == 4
        assert len(r["perplexity"]) == len(r["usage"]) == 2  # cpu_small: 2 codebooks
        assert all(1.0 <= p <= r["num_codes"] + 1e-6 for p in r["perplexity"])
        assert 0.0 <= r["exact_match"] <= r["board_match"] <= 1.0
    summary = json.loads((root / "out" / "sweep.json").read_text())
    assert summary["rows"] == json.loads(json.dumps(rows))
    assert summary["steps"] == 4 and summary["num_codebooks"] == 2
    assert (root / "out" / "sweep.png").stat().st_size > 0
    assert (root / "out" / "codes_4" / "report.json").exists()


def test_each_model_has_its_cardinality_and_its_report_matches(swept, transitions):
    root, config, rows = swept
    for row in rows:
        c = tiny_config()
        c.vq.num_codes = row["num_codes"]
        learner, state = restore_state(
            c, str(root / "runs" / f"codes_{row['num_codes']}" / "checkpoints")
        )
        codebook = state.vq_state["quantizer"]["codebooks"].codebook
        assert codebook.shape[:2] == (2, row["num_codes"])  # M codebooks x K codes
        direct = vqvae_report.compute_report(learner, state, transitions, 1024, 10)
        assert direct["exact_match"] == pytest.approx(row["exact_match"])
        assert [cb["perplexity"] for cb in direct["codebooks"]] == pytest.approx(row["perplexity"])


def test_rerun_does_not_retrain(swept, transitions):
    root, config, rows = swept
    ckpt = root / "runs" / "codes_4" / "checkpoints"
    before = sorted(os.listdir(ckpt))
    again = vqvae_sweep.run_sweep(
        config,
        [4],
        4,
        str(root / "runs"),
        str(root / "again"),
        transitions,
        transitions,
        10,
        log_fn=lambda m: None,
    )
    assert sorted(os.listdir(ckpt)) == before
    assert again[0]["exact_match"] == pytest.approx(rows[0]["exact_match"])


@pytest.mark.parametrize("codes", [[], [1, 8], [8, 8]])
def test_bad_code_lists_are_refused(codes):
    with pytest.raises(ValueError, match="--codes"):
        vqvae_sweep.check_codes(codes)


def test_overrides_name_unknown_fields():
    config = tiny_config()
    apply_overrides(config, ["batch_size=8", "vq.code_dim=4"])
    assert config.batch_size == 8 and config.vq.code_dim == 4
    with pytest.raises(ValueError, match="no_such_field"):
        apply_overrides(config, ["vq.no_such_field=3"])


def test_cli_names_a_missing_config_file(tmp_path, capsys):
    with pytest.raises(SystemExit):
        vqvae_sweep.main(
            [
                "--config",
                "configs/nope.py:cpu_small",
                "--steps",
                "1",
                "--workdir",
                str(tmp_path),
                "--out",
                str(tmp_path),
            ]
        )
    assert "configs/nope.py" in capsys.readouterr().err
