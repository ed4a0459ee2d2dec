"""MBRE: hand-computed errors and curves, min over k, samplers, the CLI and its errors."""

import json
import os

import numpy as np
import pytest

from envs.maze import episode_files
from evaluators import mbre
from evaluators.mbre import __main__ as cli
from evaluators.mbre import metrics, plots, reconstruction, samplers

CONFIG = os.path.join(os.path.dirname(__file__), "..", "..", "configs", "mbre.py") + ":cpu_small"


def _tiny_case():
    """2 samples x 4 frames of 2x2x1 images against an all-zero truth."""
    truth = np.zeros((4, 2, 2, 1), np.float32)
    a = np.stack([np.full((2, 2, 1), v, np.float32) for v in (0.0, 0.5, 0.1, 1.0)])
    b = np.zeros((4, 2, 2, 1), np.float32)
    b[1, 0, 0, 0] = 0.4  # one pixel: 0.16 / 4 = 0.04
    b[2] = 0.5
    return np.stack([a, b]), truth


def test_squared_errors_are_per_pixel_channel_means():
    samples, truth = _tiny_case()
    expected = [[0.0, 0.25, 0.01, 1.0], [0.0, 0.04, 0.25, 0.0]]
    np.testing.assert_allclose(metrics.squared_errors(samples, truth), expected, rtol=1e-6)
    # chunked over k gives the same; uint8 frames are divided by 255
    np.testing.assert_allclose(
        metrics.squared_errors(samples, truth, max_bytes=1), expected, rtol=1e-6
    )
    white = np.full((1, 2, 2, 2, 3), 255, np.uint8)
    np.testing.assert_allclose(metrics.squared_errors(white, np.zeros((2, 2, 2, 3))), [[1.0, 1.0]])
    with pytest.raises(ValueError, match="samples must be"):
        metrics.squared_errors(samples[:, :3], truth)


def test_curves_take_the_min_over_k_per_T():
    samples, truth = _tiny_case()
    curves = metrics.mbre_curves(metrics.squared_errors(samples, truth), t0=1)
    # cumulative: a [0.25, 0.26, 1.26], b [0.04, 0.29, 0.29] -> best b, a, b
    np.testing.assert_allclose(curves["cumulative"], [0.04, 0.26, 0.29], rtol=1e-6)
    # target: a [0.25, 0.01, 1.0], b [0.04, 0.25, 0.0] -> best b, a, b
    np.testing.assert_allclose(curves["target"], [0.04, 0.01, 0.0], atol=1e-7)
    agg = metrics.aggregate([curves, {k: v + 1.0 for k, v in curves.items()}])
    np.testing.assert_allclose(agg["target"]["mean"], [0.54, 0.51, 0.5], atol=1e-6)
    np.testing.assert_allclose(agg["target"]["stderr"], [0.5, 0.5, 0.5], atol=1e-6)
    assert metrics.aggregate([curves])["cumulative"]["stderr"].tolist() == [0.0] * 3


def _episodes(directory, count=3, steps=12, size=8):
    rng = np.random.default_rng(0)
    for i in range(count):
        record = episode_files.EpisodeRecord(
            frames=rng.integers(0, 256, (steps + 1, size, size, 3), dtype=np.uint8),
            actions=rng.integers(0, 4, steps),
            rewards=np.zeros(steps),
            positions=np.zeros((steps + 1, 2)),
            seed=i,
            episode_index=0,
            learner_step=0,
            policy="random",
        )
        episode_files.write_episode(str(directory), record)
    return os.path.join(str(directory), "*.npz")


def test_oracle_is_zero_and_more_noisy_samples_never_hurt(tmp_path):
    episodes = mbre.load_episodes(_episodes(tmp_path))
    oracle = samplers.make_sampler("oracle", episodes)
    noisy = [samplers.make_sampler(f"noisy_truth,sigma=0.3,k={k}", episodes) for k in (1, 4, 16)]
    out = mbre.evaluate([oracle, *noisy], episodes, 3, 10, 8, np.random.default_rng(1), chunk=4)
    assert out["oracle"]["k"] == 1 and out["oracle"]["T"] == list(range(3, 10))
    assert max(out["oracle"]["cumulative"]["mean"] + out["oracle"]["target"]["mean"]) == 0.0
    curves = [out[s.name] for s in noisy]
    assert [c["k"] for c in curves] == [1, 4, 16] and curves[0]["episodes"] == 3
    for small, large in zip(curves, curves[1:], strict=False):  # same draws, extended
        for name in ("cumulative", "target"):
            assert np.all(np.array(large[name]["mean"]) <= np.array(small[name]["mean"]))
    assert curves[2]["cumulative"]["mean"][-1] < curves[0]["cumulative"]["mean"][-1]
    for c in curves:  # per-episode values at the last T, whose mean is the curve's end
        for name in ("cumulative", "target"):
            finals = c["final_per_episode"][name]
            assert len(finals) == 3
            assert np.mean(finals) == pytest.approx(c[name]["mean"][-1])
    assert out["oracle"]["final_per_episode"]["cumulative"] == [0.0, 0.0, 0.0]
    repeat = samplers.make_sampler("repeat_last")
    assert mbre.model_k(repeat, 1000) == 1
    rows = mbre.rollouts(noisy[1], episodes[0], 3, 10, 2, seed=0)
    strip, columns = plots.rollout_strip(episodes[0]["frames"][:10], rows, 3, every=3)
    assert columns == [2, 5, 8] and strip.shape == (3 * 10 - 2, 3 * 10 - 2, 3)


def test_cli_writes_json_and_plots(tmp_path):
    pattern = _episodes(tmp_path / "eps")
    specs = '["repeat_last", "oracle", "noisy_truth,sigma=0.2"]'
    args = ["--config", CONFIG, "--out", str(tmp_path / "out"), "--set", f"episodes={pattern}"]
    args += ["--set", "t0=3", "--set", "t_max=10", "--set", "k=4", "--set", f"samplers={specs}"]
    assert cli.main(args) == 0
    summary = json.loads((tmp_path / "out" / "mbre.json").read_text())
    assert summary["config"]["t0"] == 3 and "normalisation" in summary
    models = summary["models"]
    assert list(models) == ["repeat_last", "oracle", "noisy_truth,sigma=0.2"]
    for r in models.values():
        assert {"k", "t0", "t_max", "T", "cumulative", "target", "episodes"} <= set(r)
        assert "frames_per_second" in r and len(r["cumulative"]["stderr"]) == 7
    assert models["noisy_truth,sigma=0.2"]["k"] == 4 and models["repeat_last"]["k"] == 1
    for png in ("mbre.png", "rollouts.png"):
        assert (tmp_path / "out" / png).stat().st_size > 0
    _check_tensorboard(tmp_path / "out" / "tensorboard", models)


def _check_tensorboard(logdir, models):
    """The final MBRE scalars and the rollout strip image are in the event file."""
    import tensorflow as tf

    tags = {}
    for path in logdir.glob("events.out.tfevents.*"):
        for event in tf.compat.v1.train.summary_iterator(str(path)):
            for v in event.summary.value:
                tags[v.tag] = v
    strip = tags["mbre/rollouts"]
    assert strip.metadata.plugin_data.plugin_name == "images"
    for name, r in models.items():
        scalar = tags[f"mbre/{samplers.short_name(name)}/cumulative"]
        value = tf.make_ndarray(scalar.tensor)
        assert np.isclose(float(value), r["cumulative"]["mean"][-1])


def test_short_names_of_specs():
    assert samplers.short_name("repeat_last") == "repeat_last"
    assert samplers.short_name("noisy_truth,sigma=0.2") == "noisy_truth"
    assert samplers.short_name("maze_baseline,run=/w/baselines/lstm/") == "maze_baseline-lstm"


@pytest.mark.parametrize(
    "override, named",
    [
        ("episodes={root}/nothing-*.npz", "nothing-*.npz"),
        ("t0=10", "t0=10"),
        ("t_max=40", "episode-0000000000-000000.npz"),
        ('samplers=["nonesuch,x=1"]', "nonesuch"),
    ],
)
def test_bad_inputs_name_the_input(tmp_path, override, named):
    pattern = _episodes(tmp_path, count=1)
    args = ["--config", CONFIG, "--out", str(tmp_path / "out"), "--set", f"episodes={pattern}"]
    args += ["--set", "t0=3", "--set", "t_max=10", "--set", override.format(root=tmp_path)]
    with pytest.raises(SystemExit) as e:
        cli.main(args)
    assert named in str(e.value)


class _ConstantReconstructor:
    """Reconstructs every frame as grey level ``value`` (uint8); frame 0 deliberately
    wrong and excluded when ``first=1``."""

    deterministic = True
    num_samples = None

    def __init__(self, name, value, first):
        self.name, self.value, self.first = name, value, first

    def reconstruct(self, frames, actions, rng):
        out = np.full_like(frames, self.value)
        out[0] = 255
        return {"const": reconstruction.Reconstruction(out, self.first)}


def test_reconstruction_scores_frames_from_first_by_hand():
    frames = np.zeros((5, 4, 4, 3), np.uint8)
    episodes = [{"frames": frames, "actions": np.zeros(5, np.int64)}] * 2
    models = [
        _ConstantReconstructor("grey", 51, first=1),  # 51 / 255 = 0.2 -> mse 0.04
        _ConstantReconstructor("all", 51, first=0),
        samplers.make_sampler("repeat_last", episodes),  # no reconstruct: left out
    ]
    out = reconstruction.evaluate(models, episodes, 5, np.random.default_rng(0))
    assert set(out) == {"grey", "all"}
    grey = out["grey"]["const"]
    assert grey["frames"] == 8  # frames 1..4 of two episodes
    assert grey["mse"] == pytest.approx(0.04)
    assert grey["psnr_db"] == pytest.approx(10 * np.log10(1 / 0.04))
    everything = out["all"]["const"]  # frame 0 (error 1.0) now counts: 1 of 5 frames
    assert everything["frames"] == 10
    assert everything["mse"] == pytest.approx((1.0 + 4 * 0.04) / 5)
    assert everything["psnr_of_mean_mse_db"] == pytest.approx(10 * np.log10(5 / 1.16))
    assert everything["psnr_db"] == pytest.approx((0.0 + 4 * 10 * np.log10(25)) / 5)
    with pytest.raises(ValueError, match="shape"):
        reconstruction.frame_mse(frames[:, :2], frames)
