"""The committed cpu_small state VQVAE loads and reconstructs next boards of our own games."""

from __future__ import annotations

import os

from evaluators import vqvae_report
from tests.conftest import REPO_ROOT

PRETRAINED = os.path.join(REPO_ROOT, "pretrained", "state_vqvae_cpu_small")
FIXTURE = os.path.join(REPO_ROOT, "fixtures", "chess", "games.pgn")


def test_pretrained_state_vqvae_reconstructs_fixture_games(tmp_path):
    report = vqvae_report.main(
        [
            "--checkpoint",
            PRETRAINED,
            "--pgn",
            FIXTURE,
            "--max-games",
            "20",
            "--reply-samples",
            "200",
            "--out",
            str(tmp_path),
        ]
    )
    committed = max(int(d) for d in os.listdir(os.path.join(PRETRAINED, "checkpoints")))
    assert report["step"] == committed
    # Engine games are off the training distribution (human master games), yet the
    # code still pins down the opponent's reply most of the time.
    assert report["exact_match"] > 0.8 and report["square_accuracy"] > 0.99
    assert all(cb["usage"] > 0.5 for cb in report["codebooks"])
    assert (tmp_path / "report.json").exists() and (tmp_path / "per_square_accuracy.png").exists()
