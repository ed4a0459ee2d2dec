"""Maze baselines (LSTM predictor, GECO VAE): shapes, GECO maths, training,
exact resume, sampling behaviour, data windows and input checks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from configs import maze_baselines as configs
from learners.maze_baselines import data as data_lib
from learners.maze_baselines import geco
from learners.maze_baselines.learner import MazeBaselineLearner, restore_state
from networks import maze_sequence_models as msm

S, B, L = 16, 4, 6  # 16x16 frames, batch 4, windows of 6 steps (7 frames)
T0 = 3  # prefix frames of the sampling tests (T_max = L)


def tiny_config(variant: str):
    c = configs.get_config(variant)
    m = c.model
    m.frame_size, m.num_downsamples, m.hidden, m.num_res_blocks = S, 1, 8, 1
    m.res_bottleneck, m.grid_channels, m.embed_dim, m.lstm_size = 4, 4, 32, 32
    m.latent_dim, m.dist_hidden = 4, 32
    c.batch_size, c.window_length = B, L
    c.optim.learning_rate = 3e-3
    c.checkpoint_every, c.log_every, c.tensorboard, c.prefetch = 2, 2, False, 0
    if m.kind == "geco_vae":  # a fixed multiplier: the loss is one fixed objective
        c.geco.lambda_init, c.geco.lambda_lr = 1000.0, 0.0
    return c


def moving_square_episode(steps: int, seed: int):
    """frames uint8 [steps+1, S, S, 3] of a square moved by the actions, actions [steps]."""
    rng = np.random.default_rng(seed)
    moves = {0: (0, 0), 1: (0, 1), 2: (0, -1), 3: (1, 0), 4: (-1, 0), 5: (1, 1)}
    actions = rng.integers(0, 6, steps)
    bg, fg = rng.integers(0, 256, 3), rng.integers(0, 256, 3)
    y, x = rng.integers(2, S - 6, 2)
    frames = np.empty((steps + 1, S, S, 3), np.uint8)
    for t in range(steps + 1):
        frames[t] = bg
        frames[t, y : y + 4, x : x + 4] = fg
        if t < steps:
            dy, dx = moves[int(actions[t])]
            y, x = np.clip(y + dy, 0, S - 4), np.clip(x + dx, 0, S - 4)
    return frames, actions


@pytest.fixture(scope="module")
def episodes():
    return [data_lib.Episode(*moving_square_episode(20, i)) for i in range(6)]


@pytest.fixture(scope="module")
def batch(episodes):
    return next(data_lib.random_windows(episodes, B, L, seed=0))


@pytest.fixture(scope="module", params=["lstm_cpu_small", "geco25_cpu_small"])
def trained(request, batch):
    """(learner, state after 30 steps on one fixed batch, per-step losses)."""
    learner = MazeBaselineLearner(tiny_config(request.param))
    state = learner.init(batch)
    dev = learner.device_batch(batch)
    losses = []
    for _ in range(30):
        state, m = learner.train_step(state, dev)
        losses.append(float(m["loss"]))
    return learner, state, losses


def test_configs():
    for v in configs.VARIANTS:
        c = configs.get_config(v)
        assert c.model.kind == ("lstm" if v.startswith("lstm") else "geco_vae")
        if v.startswith("geco"):
            assert c.geco.target_psnr == (25.0 if v.startswith("geco25") else 33.0)
    from envs.maze.actions import NUM_ACTIONS

    assert configs.get_config("lstm_paper").model.num_actions == NUM_ACTIONS
    with pytest.raises(ValueError, match="nope"):
        configs.get_config("nope")


def test_psnr_to_mse_hand_computed():
    assert geco.psnr_to_mse(20.0) == pytest.approx(0.01)
    assert geco.psnr_to_mse(0.0) == pytest.approx(1.0)
    assert geco.psnr_to_mse(25.0) == pytest.approx(0.0031622777, rel=1e-6)
    assert geco.psnr_to_mse(33.0) == pytest.approx(0.00050118723, rel=1e-6)
    assert geco.GecoSpec.from_psnr(25.0).tolerance == pytest.approx(0.0031622777, rel=1e-6)


def test_geco_update_hand_computed():
    spec = geco.GecoSpec(tolerance=0.01, lambda_lr=10.0, ma_decay=0.9)
    state = geco.GecoState(lam=jnp.float32(2.0), c_ma=jnp.float32(0.0))
    up = geco.update(state, jnp.float32(0.05), jnp.bool_(False), spec)  # above tolerance
    assert float(up.c_ma) == pytest.approx(0.005)
    assert float(up.lam) == pytest.approx(2.0 * np.exp(0.05), rel=1e-6) and float(up.lam) > 2.0
    down = geco.update(state, jnp.float32(-0.05), jnp.bool_(False), spec)  # below tolerance
    assert float(down.c_ma) == pytest.approx(-0.005)
    assert float(down.lam) == pytest.approx(2.0 * np.exp(-0.05), rel=1e-6) and float(down.lam) < 2.0
    first = geco.update(state, jnp.float32(0.05), jnp.bool_(True), spec)  # MA starts at C
    assert float(first.c_ma) == pytest.approx(0.05)
    assert float(first.lam) == pytest.approx(2.0 * np.exp(0.5), rel=1e-6)
    clipped = geco.update(state, jnp.float32(10.0), jnp.bool_(True), spec)
    assert float(clipped.lam) == pytest.approx(spec.lambda_max)


def test_gaussian_kl_and_previous_actions():
    z = jnp.zeros((2, 3))
    np.testing.assert_allclose(msm.gaussian_kl(z, z + 1, z, z + 1), [0.0, 0.0], atol=1e-7)
    np.testing.assert_allclose(msm.gaussian_kl(z + 1, z + 1, z, z + 1), [1.5, 1.5], rtol=1e-6)
    np.testing.assert_allclose(  # KL(N(0, 1) || N(0, 4)) per dim = log 2 + 1/8 - 1/2
        msm.gaussian_kl(z[:, :1], z[:, :1] + 1, z[:, :1], z[:, :1] + 2),
        [np.log(2) - 0.375] * 2,
        rtol=1e-6,
    )
    u = msm.previous_actions(jnp.array([[2, 0]]), 3)
    np.testing.assert_array_equal(u, [[[0, 0, 0], [0, 0, 1], [1, 0, 0]]])


def test_network_shapes(trained, batch):
    learner, state, _ = trained
    net, p = learner.network, state.params
    frames, actions = jnp.asarray(batch["frames"]), jnp.asarray(batch["actions"])
    if learner.kind == "lstm":
        carry, preds = msm.lstm_teacher_forced(net, p, frames[:, :-1], actions)
        assert preds.shape == (B, L, S, S, 3) and carry[0].shape == (B, 32)
        free = msm.lstm_free_running(net, p, carry, preds[:, -1], actions[:, :2])
        assert free.shape == (B, 2, S, S, 3)
    else:
        u = msm.previous_actions(actions, 6)
        out = msm.geco_observe(net, p, frames, u, jax.random.PRNGKey(0))
        assert out.recon.shape == (B, L + 1, S, S, 3)
        assert out.post_mean.shape == out.prior_std.shape == (B, L + 1, 4)
        assert float(out.prior_std.min()) > 0.0
        imagined = msm.geco_imagine(net, p, out.carry, u[:, :3], jax.random.PRNGKey(1))
        assert imagined.shape == (B, 3, S, S, 3)


def test_training_lowers_loss(trained):
    learner, state, losses = trained
    assert int(state.step) == 30
    assert np.mean(losses[-3:]) < 0.7 * np.mean(losses[:3]), losses


def test_geco_step_applies_update(trained, batch):
    learner, state, _ = trained
    if learner.kind != "geco_vae":
        pytest.skip("GECO only")
    new, m = learner.train_step(state, learner.device_batch(batch))
    tol = learner.geco_spec.tolerance
    assert float(m["lambda"]) == pytest.approx(float(state.geco.lam))
    # C = unclipped distortion - tolerance >= clipped mse - tolerance.
    assert float(m["constraint"]) + tol >= float(m["mse"]) - 1e-6
    expect = geco.update(state.geco, m["constraint"], jnp.bool_(False), learner.geco_spec)
    assert float(new.geco.c_ma) == pytest.approx(float(expect.c_ma), rel=1e-6)
    assert float(new.geco.lam) == pytest.approx(float(expect.lam), rel=1e-6)


def test_normalised_geco_loss_is_the_objective_over_one_plus_lambda(trained, batch):
    learner, state, _ = trained
    if learner.kind != "geco_vae":
        pytest.skip("GECO only")
    from learners.maze_baselines.learner import geco_loss

    b = learner.device_batch(batch)
    args = (learner.network, state.params, b["frames"], b["actions"], b["mask"])
    key, lam, tol = jax.random.PRNGKey(1), jnp.float32(1e5), learner.geco_spec.tolerance

    def loss(normalise):
        return lambda p: geco_loss(args[0], p, *args[2:], key, lam, tol, normalise)[0]

    raw, g_raw = jax.value_and_grad(loss(False))(state.params)
    norm, g_norm = jax.value_and_grad(loss(True))(state.params)
    m = geco_loss(*args, key, lam, tol)[1]
    assert float(raw) == pytest.approx(float(m["kl"]) + 1e5 * float(m["constraint"]), rel=1e-5)
    assert float(norm) == pytest.approx(float(raw) / (1 + 1e5), rel=1e-5)
    flat_raw = jnp.concatenate([x.ravel() for x in jax.tree_util.tree_leaves(g_raw)])
    flat_norm = jnp.concatenate([x.ravel() for x in jax.tree_util.tree_leaves(g_norm)])
    np.testing.assert_allclose(flat_norm * (1 + 1e5), flat_raw, rtol=1e-3, atol=1e-3)
    assert float(jnp.linalg.norm(flat_norm)) < float(jnp.linalg.norm(flat_raw)) / 1e4


def _train(learner, episodes, workdir, num_steps):
    return learner.train(
        lambda start: data_lib.random_windows(episodes, B, L, seed=3, start_step=start),
        workdir,
        num_steps=num_steps,
        log_fn=None,
    )


def test_resume_matches_uninterrupted(trained, episodes, tmp_path):
    learner = trained[0]
    straight = _train(learner, episodes, str(tmp_path / "a"), 4)
    _train(learner, episodes, str(tmp_path / "b"), 2)  # "crash" after step 2
    resumed = _train(learner, episodes, str(tmp_path / "b"), 4)
    assert int(straight.step) == int(resumed.step) == 4
    for a, b in zip(
        jax.tree_util.tree_leaves(straight), jax.tree_util.tree_leaves(resumed), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    _, restored = restore_state(learner.config, str(tmp_path / "b" / "checkpoints"))
    np.testing.assert_array_equal(float(restored.geco.lam), float(straight.geco.lam))


def test_sampling(trained, batch):
    learner, state, _ = trained
    prefix, actions = batch["frames"][:, :T0], batch["actions"]
    key = jax.random.PRNGKey(7)
    out = np.asarray(learner.sampler(state.params, prefix, actions, key, 3))
    assert out.shape == (B, 3, L, S, S, 3) and out.dtype == np.uint8
    assert out.min() >= 0 and out.max() <= 255
    other = np.asarray(learner.sampler(state.params, prefix[::-1].copy(), actions, key, 3))
    # A different prefix (rows permuted; actions kept) changes the open-loop part.
    gen, gen_other = out[:, :, T0 - 1 :].astype(int), other[:, :, T0 - 1 :].astype(int)
    assert np.abs(gen - gen_other).mean() > 0.1
    again = np.asarray(learner.sampler(state.params, prefix, actions, key, 3))
    np.testing.assert_array_equal(out, again)  # same input and key: same samples
    spread = np.abs(out[:, 0, T0:].astype(int) - out[:, 1, T0:].astype(int)).mean()
    if learner.kind == "lstm":
        assert spread == 0  # deterministic: the k copies are identical
        other_key = np.asarray(
            learner.sampler(state.params, prefix, actions, jax.random.PRNGKey(8), 3)
        )
        np.testing.assert_array_equal(out, other_key)
    else:
        assert spread > 1.0  # prior samples differ from each other (mean |diff| in 0..255)


def test_bad_inputs_name_the_input(trained, batch):
    learner, state, _ = trained
    with pytest.raises(ValueError, match="frames"):
        learner.device_batch({"frames": batch["frames"][:, :, :8], "actions": batch["actions"]})
    with pytest.raises(ValueError, match="actions"):
        learner.device_batch({"frames": batch["frames"], "actions": batch["actions"][:, :2]})
    with pytest.raises(ValueError, match="actions"):
        learner.device_batch({"frames": batch["frames"], "actions": batch["actions"] + 6})
    with pytest.raises(ValueError, match="frames"):
        learner.device_batch(
            {"frames": batch["frames"].astype(np.float32), "actions": batch["actions"]}
        )
    with pytest.raises(ValueError, match="prefix_frames"):
        learner.sampler(state.params, batch["frames"][:, 0], batch["actions"])
    with pytest.raises(ValueError, match="actions"):
        learner.sampler(state.params, batch["frames"][:, :T0], batch["actions"][:, :1])
    with pytest.raises(ValueError, match="model.kind"):
        c = tiny_config("lstm_cpu_small")
        c.model.kind = "gru"
        MazeBaselineLearner(c)


def test_episode_windows(tmp_path, episodes):
    from envs.maze.episode_files import EpisodeRecord, write_episode

    with pytest.raises(FileNotFoundError, match="no file matches"):
        data_lib.episode_files(str(tmp_path / "*.npz"))
    for i, ep in enumerate(episodes[:3]):
        n = len(ep.actions) if i else 3  # the first episode is shorter than a window
        write_episode(
            str(tmp_path),
            EpisodeRecord(
                ep.frames[: n + 1], ep.actions[:n], np.zeros(n, np.float32),
                np.zeros((n + 1, 2)), 0, i, 0, "test",
            ),
        )  # fmt: skip
    files = data_lib.episode_files(str(tmp_path / "*.npz"))
    assert len(files) == 3
    loaded = data_lib.load_episodes(files, L)
    assert len(loaded) == 2 and loaded[0].actions.dtype == np.int32
    with pytest.raises(ValueError, match="window_length"):
        data_lib.load_episodes(files[:1], L)
    a = next(data_lib.random_windows(loaded, B, L, seed=1, start_step=5))
    b = next(data_lib.random_windows(loaded, B, L, seed=1, start_step=5))
    assert a["frames"].shape == (B, L + 1, S, S, 3) and a["actions"].shape == (B, L)
    np.testing.assert_array_equal(a["frames"], b["frames"])
    valid = list(data_lib.sequential_windows(loaded, 4, L))  # 2 episodes x 3 windows
    assert [float(v["mask"].sum()) for v in valid] == [4.0, 2.0]


def test_cli_no_matching_files(tmp_path):
    import subprocess
    import sys

    pattern = str(tmp_path / "none-*.npz")
    proc = subprocess.run(
        [sys.executable, "-m", "learners.maze_baselines", "--config",
         "configs/maze_baselines.py:lstm_cpu_small", "--workdir", str(tmp_path / "w"),
         "--episodes", pattern],
        capture_output=True, text=True, timeout=120,
        cwd=str(__import__("pathlib").Path(__file__).resolve().parents[2]),
    )  # fmt: skip
    assert proc.returncode != 0
    assert f"episodes: no file matches {pattern!r}" in proc.stderr
