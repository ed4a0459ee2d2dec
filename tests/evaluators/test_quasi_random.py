"""Quasi-random sampling approaches the true multinomial like 1/n, i.i.d. like 1/sqrt(n)."""

import json

import numpy as np

from evaluators import quasi_random


def test_quasi_random_error_is_lower_and_decays_faster():
    curves = quasi_random.distance_curves(num_outcomes=64, num_samples=1500, num_draws=8, seed=0)
    n = np.asarray(curves["n"])
    qr, iid = np.asarray(curves["quasi_random"]), np.asarray(curves["iid"])
    late = n >= 256
    assert (qr[late] < iid[late]).all()
    assert qr[-1] < 0.25 * iid[-1]
    slope_qr = quasi_random.loglog_slope(n, qr, 256, 1500)
    slope_iid = quasi_random.loglog_slope(n, iid, 256, 1500)
    assert slope_qr < -0.8  # ~ 1/n
    assert -0.65 < slope_iid < -0.35  # ~ 1/sqrt(n)


def test_quasi_random_counts_stay_within_one_of_expectation():
    probs = np.random.default_rng(1).dirichlet(np.ones(64), size=3)
    errors = quasi_random.quasi_random_errors(probs, 640)
    # |N_i - p_i n| <= 1 for every outcome  =>  L2 error <= sqrt(64) / n
    assert (errors[:, -1] <= 8.0 / 640).all()


def test_cli_writes_png_and_json(tmp_path):
    quasi_random.main(["--out", str(tmp_path), "--num-samples", "300", "--num-draws", "3"])
    data = json.loads((tmp_path / "quasi_random.json").read_text())
    assert len(data["quasi_random"]) == len(data["iid"]) == 300
    assert (tmp_path / "quasi_random.png").stat().st_size > 1000
