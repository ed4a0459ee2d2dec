"""Maze state VQVAE + Transformer prior on frame codes: shapes, causality, KV cache,
training, exact resume, sampling, code-episode format, input checks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from configs import maze_vq as configs
from learners.common.summary import read_jsonl
from learners.maze_vq import data as data_lib
from learners.maze_vq import encode_episodes_to_codes, sampling
from learners.maze_vq.prior_learner import MazePriorLearner, latent_windows
from learners.maze_vq.prior_learner import restore_state as restore_prior
from learners.maze_vq.state_learner import MazeStateLearner
from learners.maze_vq.state_learner import restore_state as restore_state_vqvae
from networks.maze_transformer import init_cache, interleave

H, K_FRAME, M, K, L, A = 4, 16, 4, 16, 4, 6  # grid, frame codes, codebooks, codes, steps, actions


def tiny_config():
    c = configs.get_config("cpu_small")
    c.data.update(grid_size=H, num_frame_codes=K_FRAME, seq_len=L, discount=0.5)
    s = c.state
    s.batch_size = 8
    s.model.update(
        embed_dim=8, hidden=16, num_res_blocks=1, res_bottleneck=8, num_downsamples=1,
        torso_dim=32, lstm_hidden=32,
    )  # fmt: skip
    s.vq.update(num_codebooks=M, num_codes=K, code_dim=8)
    p = c.prior
    p.batch_size = 8
    p.model.update(d_model=32, num_layers=2, num_heads=2, mlp_dim=64, head_hidden=16)
    for b in (s, p):
        b.update(tensorboard=False, prefetch=2, log_every=2, checkpoint_every=2, eval_every=2)
        b.update(usage_window=4, valid_batch_size=8)
        b.optim.learning_rate = 3e-3
    return c


def episode(seed: int, steps: int = 9) -> dict:
    """A code episode: a position moved by the actions; codes = (pos + cell) % K_FRAME."""
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, A, steps)
    pos = np.cumsum(np.concatenate([[rng.integers(0, K_FRAME)], actions])) % K_FRAME
    codes = (pos[:, None, None] + np.arange(H * H).reshape(H, H)[None]) % K_FRAME
    rewards = (actions == 1).astype(np.float32)
    return {
        "codes": codes.astype(np.int32),
        "actions": actions.astype(np.int32),
        "rewards": rewards,
    }


@pytest.fixture(scope="module")
def episodes():
    return [data_lib.prepare_episode(episode(i), A, 0.5) for i in range(6)]


@pytest.fixture(scope="module")
def state_learner():
    return MazeStateLearner(tiny_config())


@pytest.fixture(scope="module")
def prior_learner():
    return MazePriorLearner(tiny_config())


@pytest.fixture(scope="module")
def fixed_batch(episodes):
    return next(data_lib.random_windows(episodes, 8, L, seed=1))


@pytest.fixture(scope="module")
def state0(state_learner, fixed_batch):
    return state_learner.init(fixed_batch)


@pytest.fixture(scope="module")
def prior0(prior_learner, prior_rows):
    return prior_learner.init({k: v[:8] for k, v in prior_rows.items()})


def _train_state(learner, episodes, workdir, num_steps, validate=True):
    c = learner.config
    valid = data_lib.all_windows(episodes[:2], L)
    return learner.train(
        lambda start: data_lib.random_windows(episodes, c.batch_size, L, c.seed, start),
        workdir,
        num_steps=num_steps,
        make_valid_batches=(lambda: data_lib.sequential_rows(valid, 8)) if validate else None,
        log_fn=None,
    )


@pytest.fixture(scope="module")
def state_runs(tmp_path_factory, state_learner, episodes):
    """A straight 4-step run and a 2 + restart + 2 run (one learner: one compile)."""
    root = tmp_path_factory.mktemp("maze_state")
    straight = _train_state(state_learner, episodes, str(root / "a"), 4)
    _train_state(state_learner, episodes, str(root / "b"), 2, validate=False)
    resumed = _train_state(state_learner, episodes, str(root / "b"), 4, validate=False)
    return root, straight, resumed


@pytest.fixture(scope="module")
def prior_rows(state_learner, state_runs, episodes):
    return latent_windows(state_learner, state_runs[1], data_lib.all_windows(episodes, L), 8)


def _assert_same_state(a, b):
    leaves = jax.tree_util.tree_leaves
    for x, y in zip(leaves(a), leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_configs():
    for variant in configs.VARIANTS:
        c = configs.get_config(variant)
        assert c.state.vq.num_codebooks == 32 and c.variant == variant
    paper = configs.get_config("paper")
    assert (paper.state.vq.num_codes, paper.state.vq.code_dim) == (512, 64)
    assert (paper.data.grid_size, paper.data.num_frame_codes) == (16, 512)
    with pytest.raises(ValueError, match="nope"):
        configs.get_config("nope")


def test_windows_and_returns():
    np.testing.assert_allclose(
        data_lib.discounted_returns(np.array([1.0, 0.0, 2.0]), 0.5), [1.5, 1.0, 2.0, 0.0]
    )
    ep = data_lib.prepare_episode(episode(0), A, 0.5)
    w = data_lib.window(ep, 0, L)
    raw = episode(0)
    assert w["actions"][0] == A and w["rewards"][0] == 0.0  # START, no reward into x_0
    np.testing.assert_array_equal(w["actions"][1:], raw["actions"][: L - 1])
    np.testing.assert_array_equal(w["rewards"][1:], raw["rewards"][: L - 1])
    np.testing.assert_array_equal(w["codes"], raw["codes"][:L])


def test_encode_episodes_to_codes(tmp_path):
    class FakeCoder:  # codes = mean pixel of each 4x4 patch // 16
        def encode(self, frames):
            n = len(frames)
            return frames[..., 0].reshape(n, H, 4, H, 4).mean((2, 4)).astype(np.int32) // 16

    rng = np.random.default_rng(0)
    src = tmp_path / "episodes"
    src.mkdir()
    np.savez(
        src / "episode-0000000000-000000.npz",
        frames=rng.integers(0, 256, (6, 16, 16, 3)).astype(np.uint8),
        actions=np.arange(5) % A,
        rewards=np.ones(5, np.float32),
    )
    (path,) = encode_episodes_to_codes(FakeCoder(), str(src / "*.npz"), str(tmp_path / "codes"))
    with np.load(path) as npz:
        assert npz["codes"].shape == (6, H, H) and npz["codes"].dtype == np.int32
        assert npz["actions"].dtype == np.int32 and npz["rewards"].shape == (5,)
    (ep,) = data_lib.load_code_episodes(path, A, 0.9, grid_size=H)
    assert ep["values"][0] == pytest.approx(sum(0.9**k for k in range(5)))
    np.savez(tmp_path / "bad.npz", codes=np.zeros((3, H, H), np.int32), actions=np.zeros(5))
    with pytest.raises(ValueError, match="bad.npz"):
        data_lib.load_code_episodes(str(tmp_path / "bad.npz"), A, 0.9)


def test_state_shapes_and_causal_encoder(state_learner, fixed_batch, state0):
    b = state_learner.device_batch(fixed_batch)
    state = state0
    out = jax.jit(state_learner.network.apply)(
        state_learner.variables(state), b["codes"], b["actions"]
    )
    assert out.logits.shape == (8, L, H, H, K_FRAME)
    assert out.indices.shape == (8, L, M) and out.vq.counts.shape == (M, K)
    changed = b["codes"].at[:, -1].set((b["codes"][:, -1] + 3) % K_FRAME)
    z_a = state_learner.encode(state, b["codes"], b["actions"])
    z_b = state_learner.encode(state, changed, b["actions"])
    np.testing.assert_array_equal(z_a[:, :-1], z_b[:, :-1])  # causal: the past ignores x_{L-1}
    np.testing.assert_array_equal(z_a, out.indices)


def test_state_training_improves_own_reconstruction(state_learner, fixed_batch, state0):
    b = state_learner.device_batch(fixed_batch)
    state = state0

    def round_trip_accuracy(state):
        z = state_learner.encode(state, b["codes"], b["actions"])
        logits = state_learner.decode_indices(state, z, b["actions"])
        return float(jnp.mean(jnp.argmax(logits, -1) == b["codes"]))

    state, first = state_learner.train_step(state, b)
    acc0 = round_trip_accuracy(state)
    for _ in range(40):
        state, m = state_learner.train_step(state, b)
    assert float(m["loss"]) < float(first["loss"]) - 0.3
    assert round_trip_accuracy(state) > acc0 + 0.2
    assert float(m["code_accuracy"]) > float(first["code_accuracy"])


def test_state_resume_matches_uninterrupted(state_runs):
    root, straight, resumed = state_runs
    assert int(straight.step) == int(resumed.step) == 4
    _assert_same_state(straight, resumed)
    _, restored = restore_state_vqvae(tiny_config(), str(root / "a" / "checkpoints"))
    _assert_same_state(straight, restored)
    records = read_jsonl(str(root / "a" / "metrics.jsonl"))
    keys = set().union(*records)
    for key in ("train/code_accuracy", "train/perplexity_mean", "train/usage_min",
                "train/restarts", "valid/code_accuracy", "valid/usage_mean"):  # fmt: skip
        assert key in keys, key


def test_prior_is_causal_and_cache_matches(prior_learner, prior_rows, prior0):
    batch = {k: v[:2] for k, v in prior_rows.items()}
    net, params = prior_learner.network, {"params": prior0.params}
    tokens = interleave(jnp.asarray(batch["actions"]), jnp.asarray(batch["latents"]))
    full = jax.jit(net.apply)(params, tokens)
    cut = 2 * (1 + M) + 1  # a latent token of step 2
    changed = tokens.at[:, cut].set((tokens[:, cut] + 1) % K)
    other = jax.jit(net.apply)(params, changed)
    for a, b in zip(full, other, strict=True):
        np.testing.assert_array_equal(np.asarray(a[:, :cut]), np.asarray(b[:, :cut]))
    assert not np.allclose(full.logits[:, cut], other.logits[:, cut])
    cache = init_cache(net.config, 2, tokens.shape[1])
    step = jax.jit(lambda tok, p, cache: net.apply(params, tok, p, cache, method="step"))
    for p in range(tokens.shape[1]):
        out, cache = step(tokens[:, p], p, cache)
        np.testing.assert_allclose(out.logits, full.logits[:, p], atol=1e-4)
        np.testing.assert_allclose(out.value, full.value[:, p], atol=1e-4)


def test_prior_prefill_matches_step_by_step(prior_learner, prior_rows, prior0):
    batch = {k: v[:2] for k, v in prior_rows.items()}
    net, params = prior_learner.network, {"params": prior0.params}
    tokens = interleave(jnp.asarray(batch["actions"]), jnp.asarray(batch["latents"]))
    full = jax.jit(net.apply)(params, tokens)
    length, cut = tokens.shape[1], 2 * (1 + M)  # two known steps
    pre, cache = net.apply(
        params, tokens[:, :cut], init_cache(net.config, 2, length), method="prefill"
    )
    np.testing.assert_allclose(pre.logits, full.logits[:, :cut], atol=1e-4)
    out, _ = net.apply(params, tokens[:, cut], cut, cache, method="step")
    np.testing.assert_allclose(out.logits, full.logits[:, cut], atol=1e-4)
    # Sampling with a prefilled prefix draws what position-by-position sampling draws.
    positions = jnp.arange(length)
    known = (positions < cut) | (positions % (1 + M) == 0)
    keys = jax.random.split(jax.random.PRNGKey(3), length)
    fill = jax.jit(
        lambda n: sampling._fill(net, prior0.params, tokens, known, keys, 2.0, n),
        static_argnums=0,
    )
    by_step, prefilled = fill(0), fill(cut)
    np.testing.assert_array_equal(prefilled[0], by_step[0])
    assert not np.array_equal(np.asarray(by_step[0][:, cut:]), np.asarray(tokens[:, cut:]))
    for a, b in zip(prefilled[1:], by_step[1:], strict=True):
        np.testing.assert_allclose(a, b, atol=1e-4)


def test_prior_training_lowers_each_loss(prior_learner, prior_rows, prior0):
    batch = prior_learner.device_batch({k: v[:8] for k, v in prior_rows.items()})
    state = prior0
    state, first = prior_learner.train_step(state, batch)
    for _ in range(15):
        state, m = prior_learner.train_step(state, batch)
    for key in ("loss", "latent_ce", "value_mse", "reward_mse"):
        assert float(m[key]) < float(first[key]), key


def test_prior_resume_matches_uninterrupted(tmp_path, prior_learner, prior_rows):
    valid = {k: v[:8] for k, v in prior_rows.items()}  # one eval batch shape: one compile

    def run(workdir, steps):
        return prior_learner.train(
            lambda start: data_lib.random_rows(prior_rows, 8, 0, start),
            workdir, num_steps=steps,
            make_valid_batches=lambda: data_lib.sequential_rows(valid, 8), log_fn=None,
        )  # fmt: skip

    straight = run(str(tmp_path / "a"), 4)
    run(str(tmp_path / "b"), 2)
    resumed = run(str(tmp_path / "b"), 4)
    _assert_same_state(straight, resumed)
    _, restored = restore_prior(tiny_config(), str(tmp_path / "a" / "checkpoints"))
    _assert_same_state(straight, restored)
    keys = set().union(*read_jsonl(str(tmp_path / "a" / "metrics.jsonl")))
    assert {"train/latent_ce", "train/value_mse", "valid/reward_mse"} <= keys


def test_sampling(state_learner, state_runs, prior_learner, prior0, episodes):
    _, state, _ = state_runs
    prior = prior0
    w = {key: v[:2] for key, v in data_lib.all_windows(episodes[:2], L).items()}
    t0, k = 2, 3
    prefix = state_learner.encode(
        state, jnp.asarray(w["codes"][:, :t0]), jnp.asarray(w["actions"][:, :t0])
    )

    def run(temperature, key=0):
        return sampling.rollout(
            state_learner, state, prior_learner, prior, w["codes"][:, :t0], w["actions"],
            jax.random.PRNGKey(key), num_samples=k, temperature=temperature,
        )  # fmt: skip

    hot, greedy = run(5.0), run(0.0)
    for out in (hot, greedy):
        assert out["latents"].shape == (2, k, L, M) and out["codes"].shape == (2, k, L, H, H)
        assert out["values"].shape == out["rewards"].shape == (2, k, L)
        for j in range(k):
            np.testing.assert_array_equal(out["latents"][:, j, :t0], prefix)
        lat, codes = np.asarray(out["latents"]), np.asarray(out["codes"])
        assert lat.min() >= 0 and lat.max() < K and codes.min() >= 0 and codes.max() < K_FRAME
    assert not np.array_equal(hot["latents"][:, 0, t0:], hot["latents"][:, 1, t0:])
    for j in range(1, k):
        np.testing.assert_array_equal(greedy["latents"][:, 0], greedy["latents"][:, j])
    np.testing.assert_array_equal(run(0.0, key=7)["latents"], greedy["latents"])

    class FakeFrameCoder:
        def decode(self, codes):
            return np.repeat(codes[..., None], 3, -1).astype(np.float32) / K_FRAME

    frames = sampling.codes_to_frames(FakeFrameCoder(), greedy["codes"])
    assert frames.shape == (2, k, L, H, H, 3)


def test_bad_inputs(state_learner, prior_learner, fixed_batch, prior_rows, prior0):
    codes, actions = fixed_batch["codes"], fixed_batch["actions"]
    with pytest.raises(ValueError, match=r"batch\['codes'\]"):
        state_learner.device_batch({"codes": codes.astype(np.float32), "actions": actions})
    with pytest.raises(ValueError, match=r"batch\['codes'\]"):
        state_learner.device_batch({"codes": codes + K_FRAME, "actions": actions})
    with pytest.raises(ValueError, match=r"batch\['actions'\]"):
        state_learner.device_batch({"codes": codes, "actions": actions[:, :-1]})
    with pytest.raises(ValueError, match=r"batch\['actions'\]"):
        state_learner.device_batch({"codes": codes, "actions": actions + A + 1})
    with pytest.raises(ValueError, match="actions"):
        state_learner.device_batch({"codes": codes})
    rows = {k: v[:2] for k, v in prior_rows.items()}
    with pytest.raises(ValueError, match=r"batch\['latents'\]"):
        prior_learner.device_batch({**rows, "latents": rows["latents"][..., :1]})
    with pytest.raises(ValueError, match=r"batch\['values'\]"):
        prior_learner.device_batch({**rows, "values": rows["values"][:, :1]})
    with pytest.raises(ValueError, match="prefix_latents"):
        sampling.sample_latents(
            prior_learner.network,
            prior0.params,
            rows["latents"] + K,
            rows["actions"],
            jax.random.PRNGKey(0),
        )
    with pytest.raises(ValueError, match="actions"):
        sampling.sample_latents(
            prior_learner.network,
            prior0.params,
            rows["latents"],
            rows["actions"][:, :1],
            jax.random.PRNGKey(0),
        )
    with pytest.raises(FileNotFoundError, match="codes"):
        data_lib.load_code_episodes("/nonexistent/*.npz", A, 0.9)
