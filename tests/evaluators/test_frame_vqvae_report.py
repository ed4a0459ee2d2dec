"""Frame VQVAE report: hand-computed PSNR / code statistics, and the CLI on a tiny run."""

import json

import numpy as np
import pytest

from evaluators import frame_vqvae_report as report


def test_reconstruction_metrics_hand_computed():
    frames = np.zeros((2, 2, 2, 3), np.uint8)
    recon = np.zeros((2, 2, 2, 3), np.float32)
    recon[0] = 0.1  # mse 0.01 -> 20 dB
    recon[1] = 0.01  # mse 1e-4 -> 40 dB
    m = report.reconstruction_metrics(frames, recon)
    assert m["frames"] == 2
    assert m["mse"] == pytest.approx((0.01 + 1e-4) / 2, rel=1e-5)
    assert m["mean_psnr"] == pytest.approx(30.0, abs=1e-3)
    assert m["psnr_of_mean_mse"] == pytest.approx(10 * np.log10(2 / 0.0101), abs=1e-3)


def test_code_statistics_hand_computed():
    codes = np.array([[[0, 0], [1, 1]]])  # two of four codes, equally often
    s = report.code_statistics(codes, 4)
    assert s["usage"] == 0.5 and s["perplexity"] == pytest.approx(2.0)


def test_cli_on_a_tiny_run(tmp_path):
    from learners.frame_vqvae.learner import FrameVQVAELearner
    from tests.learners.test_frame_vqvae import structured_frames, tiny_config

    frames = structured_frames(12)
    for i in range(2):
        np.savez_compressed(
            tmp_path / f"episode-{i:010d}-000000.npz", frames=frames[6 * i : 6 * i + 6]
        )
    learner = FrameVQVAELearner(tiny_config())
    batches = iter(lambda: {"frames": frames[:8]}, None)
    learner.train(lambda start: batches, str(tmp_path / "run"), num_steps=2, log_fn=None)
    out = tmp_path / "out"
    pattern = str(tmp_path / "episode-*.npz")
    args = ["--checkpoint", str(tmp_path / "run"), "--episodes", pattern, "--every", "2"]
    assert report.main(args + ["--max-frames", "5", "--out", str(out)]) == 0
    r = json.loads((out / "report.json").read_text())
    assert r["frames"] == 5 and r["files"] == 2 and r["num_codes"] == 32
    assert 0 < r["usage"] <= 1 and r["mean_psnr"] > 0
    assert (out / "reconstructions.png").stat().st_size > 0
    with pytest.raises(SystemExit, match="nothing-"):
        report.main(
            [
                "--checkpoint",
                str(tmp_path / "run"),
                "--episodes",
                str(tmp_path / "nothing-*.npz"),
                "--out",
                str(out),
            ]
        )
