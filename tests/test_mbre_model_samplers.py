"""Trained maze models as MBRE samplers: sliding-window prior sampling past the training
window, loading runs from their workdirs, the ``maze_vq`` / ``maze_baseline`` specs
through ``make_sampler``, ``mbre.evaluate`` and the CLI, and errors naming the path.

Runs are written through the learners' own ``train`` (``run_training``) with
``num_steps=0``: the initial state saved as checkpoint 0 with ``config.json``, what
a trained run holds at a later step (training steps would only add compile time).
"""

import functools
import json
import os
import re
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from configs import frame_vqvae as frame_configs
from configs import maze_baselines as baseline_configs
from configs import maze_vq as vq_configs
from envs.maze import episode_files
from evaluators import mbre
from evaluators.mbre import __main__ as cli
from evaluators.mbre import model_samplers, reconstruction, samplers
from learners.frame_vqvae import data as frame_data
from learners.frame_vqvae.learner import FrameVQVAELearner
from learners.maze_baselines import data as baseline_data
from learners.maze_baselines.learner import MazeBaselineLearner, load_maze_baseline
from learners.maze_vq import data as vq_data
from learners.maze_vq import sampling
from learners.maze_vq.prior_learner import MazePriorLearner
from learners.maze_vq.state_learner import MazeStateLearner
from networks import maze_sequence_models as msm
from networks.maze_transformer import init_cache, interleave

S, H, K_FRAME, M, K, W, A = 16, 4, 16, 3, 16, 4, 6  # frames, grid, codes, codebooks, window
T0, T_MAX = 6, 14  # the MBRE prefix is longer than the prior's window W
CONFIG = os.path.join(os.path.dirname(__file__), "..", "configs", "mbre.py") + ":cpu_small"
QUIET = dict(tensorboard=False, prefetch=0, log_every=1, checkpoint_every=1)


def frame_config():
    c = frame_configs.get_config("cpu_small")
    c.batch_size = 4
    c.model.update(frame_size=S, num_downsamples=2, hidden=8, num_res_blocks=1, res_bottleneck=4)
    c.vq.update(num_codes=K_FRAME, code_dim=4)
    c.update(usage_window=2, **QUIET)
    return c


def vq_config():
    c = vq_configs.get_config("cpu_small")
    c.data.update(grid_size=H, num_frame_codes=K_FRAME, seq_len=W)
    s, p = c.state, c.prior
    s.batch_size = p.batch_size = 4
    s.model.update(
        embed_dim=8, hidden=8, num_res_blocks=1, res_bottleneck=4, num_downsamples=1,
        torso_dim=16, lstm_hidden=16,
    )  # fmt: skip
    s.vq.update(num_codebooks=M, num_codes=K, code_dim=4)
    p.model.update(d_model=16, num_layers=1, num_heads=2, mlp_dim=32, head_hidden=8)
    for b in (s, p):
        b.update(usage_window=2, **QUIET)
    return c


def baseline_config(variant):
    c = baseline_configs.get_config(variant)
    c.model.update(
        frame_size=S, num_downsamples=1, hidden=4, num_res_blocks=1, res_bottleneck=4,
        grid_channels=2, embed_dim=16, lstm_size=16, latent_dim=2, dist_hidden=16,
    )  # fmt: skip
    c.update(batch_size=2, window_length=3, **QUIET)
    return c


def square_episode(steps, seed):
    """frames uint8 [steps+1, S, S, 3] of a square moved by the actions, actions [steps]."""
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, A, steps)
    frames = np.zeros((steps + 1, S, S, 3), np.uint8)
    frames[:] = rng.integers(0, 256, 3)
    y, x = rng.integers(0, S - 4, 2)
    for t in range(steps + 1):
        frames[t, y : y + 4, x : x + 4] = 255
        y, x = (y + (actions[min(t, steps - 1)] % 3) - 1) % (S - 4), (x + 1) % (S - 4)
    return frames, actions


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Workdirs: frame VQVAE, maze_vq (state/ + prior/), lstm and geco baselines, and
    the MBRE episodes glob."""
    root = tmp_path_factory.mktemp("mbre_models")
    eps = [square_episode(T_MAX, i) for i in range(2)]
    for i, (frames, actions) in enumerate(eps):
        episode_files.write_episode(
            str(root / "episodes"),
            episode_files.EpisodeRecord(
                frames=frames, actions=actions, rewards=np.zeros(T_MAX),
                positions=np.zeros((T_MAX + 1, 2)), seed=i, episode_index=0, learner_step=0,
                policy="random",
            ),
        )  # fmt: skip
    all_frames = np.concatenate([f for f, _ in eps])
    fl = FrameVQVAELearner(frame_config())
    fl.train(
        lambda start: frame_data.random_batches(all_frames, 4, 0, start),
        str(root / "frame"), num_steps=0, log_fn=None,
    )  # fmt: skip

    rng = np.random.default_rng(0)
    code_eps = [
        vq_data.prepare_episode(
            {
                "codes": rng.integers(0, K_FRAME, (T_MAX + 1, H, H)).astype(np.int32),
                "actions": a.astype(np.int32),
                "rewards": np.zeros(T_MAX, np.float32),
            },
            A,
            0.9,
        )
        for _, a in eps
    ]
    c = vq_config()
    MazeStateLearner(c).train(
        lambda start: vq_data.random_windows(code_eps, 4, W, 0, start),
        str(root / "vq" / "state"), num_steps=0, log_fn=None,
    )  # fmt: skip
    rows = {
        "latents": rng.integers(0, K, (4, W, M)).astype(np.int32),
        "actions": rng.integers(0, A + 1, (4, W)).astype(np.int32),
        "rewards": np.zeros((4, W), np.float32),
        "values": np.zeros((4, W), np.float32),
    }
    MazePriorLearner(c).train(
        lambda start: vq_data.random_rows(rows, 4, 0, start),
        str(root / "vq" / "prior"), num_steps=0, log_fn=None,
    )  # fmt: skip

    episodes = [baseline_data.Episode(f, a.astype(np.int32)) for f, a in eps]
    for variant, name in (("lstm_cpu_small", "lstm"), ("geco25_cpu_small", "geco")):
        MazeBaselineLearner(baseline_config(variant)).train(
            lambda start: baseline_data.random_windows(episodes, 2, 3, 0, start),
            str(root / name), num_steps=0, log_fn=None,
        )  # fmt: skip
    return root


@pytest.fixture(scope="module")
def vq_model(runs):
    return sampling.load_maze_vq(str(runs / "vq"))


def _reference_sample(network, params, prefix, actions, key, num_samples, temperature):
    """The single-window sampler as it was before sliding windows (verbatim logic)."""
    c = network.config
    b, t0, m = prefix.shape
    t, s = actions.shape[1], c.step_len
    n, length = b * num_samples, t * s
    prefix = jnp.repeat(prefix.astype(jnp.int32), num_samples, 0)
    actions = jnp.repeat(actions.astype(jnp.int32), num_samples, 0)
    latents = jnp.zeros((n, t, m), jnp.int32).at[:, :t0].set(prefix)
    tokens = interleave(actions, latents)
    positions = jnp.arange(length)
    known = (positions < t0 * s) | (positions % s == 0)
    keys = jax.random.split(key, length)

    def body(p, carry):
        tokens, cache, values, rewards = carry
        out, cache = network.apply({"params": params}, tokens[:, p], p, cache, method="step")
        if temperature > 0:
            drawn = jax.random.categorical(keys[p], out.logits / temperature, axis=-1)
        else:
            drawn = jnp.argmax(out.logits, -1)
        nxt = jnp.minimum(p + 1, length - 1)
        write = (p + 1 < length) & ~known[nxt]
        tokens = tokens.at[:, nxt].set(jnp.where(write, drawn.astype(jnp.int32), tokens[:, nxt]))
        return tokens, cache, values.at[:, p].set(out.value), rewards.at[:, p].set(out.reward)

    zeros = jnp.zeros((n, length), jnp.float32)
    carry = (tokens, init_cache(c, n, length), zeros, zeros)
    tokens, _, values, rewards = jax.lax.fori_loop(0, length, body, carry)
    shape = (b, num_samples, t, s)
    return tokens.reshape(shape)[..., 1:], values.reshape(shape)[..., -1]


def test_short_rollouts_are_the_single_window_sampler(vq_model):
    net, params = vq_model.prior_learner.network, vq_model.prior_state.params
    rng = np.random.default_rng(1)
    prefix = rng.integers(0, K, (2, 2, M)).astype(np.int32)
    actions = rng.integers(0, A + 1, (2, W)).astype(np.int32)
    ref = jax.jit(_reference_sample, static_argnums=(0, 5, 6))
    out = sampling.sample_latents(net, params, prefix, actions, jax.random.PRNGKey(4), 3)
    latents, values = ref(net, params, prefix, actions, jax.random.PRNGKey(4), 3, 1.0)
    np.testing.assert_array_equal(out["latents"], latents)
    # The sampler runs the known prefix as one prefill pass: same values up to rounding.
    np.testing.assert_allclose(out["values"], values, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("t0", [2, T0])  # a prefix shorter / longer than the window
def test_sliding_window_sampling(vq_model, t0):
    net, params = vq_model.prior_learner.network, vq_model.prior_state.params
    rng = np.random.default_rng(2)
    t, k = 11, 3
    prefix = rng.integers(0, K, (2, t0, M)).astype(np.int32)
    actions = rng.integers(0, A + 1, (2, t)).astype(np.int32)
    run = functools.partial(sampling.sample_latents, net, params, prefix, actions)
    hot = run(jax.random.PRNGKey(0), k, 3.0)
    assert hot["latents"].shape == (2, k, t, M) and hot["values"].shape == (2, k, t)
    lat = np.asarray(hot["latents"])
    assert lat.min() >= 0 and lat.max() < K
    for j in range(k):
        np.testing.assert_array_equal(lat[:, j, :t0], prefix)
    np.testing.assert_array_equal(run(jax.random.PRNGKey(0), k, 3.0)["latents"], lat)
    assert not np.array_equal(run(jax.random.PRNGKey(1), k, 3.0)["latents"], lat)
    assert not np.array_equal(lat[:, 0, t0:], lat[:, 1, t0:])
    assert np.isfinite(np.asarray(hot["values"])[:, :, t0:]).all()

    # greedy: every chunk is the single-window sampler on the previous context_steps
    # (the whole prefix for the first chunk when it fits the window)
    ctx = 1
    greedy = np.asarray(run(jax.random.PRNGKey(0), 1, 0.0, context_steps=ctx)["latents"])[:, 0]
    known = t0 if t0 < W else ctx
    start, done = t0 - known, t0
    while done < t:
        stop = min(start + W, t)
        window = sampling.sample_latents(
            net, params, greedy[:, start:done], actions[:, start : start + W][:, : stop - start],
            jax.random.PRNGKey(9), 1, 0.0,
        )["latents"]  # fmt: skip
        np.testing.assert_array_equal(greedy[:, done:stop], np.asarray(window)[:, 0, known:])
        start, done, known = stop - ctx, stop, ctx


def test_long_rollout_decodes_past_the_window(vq_model):
    m = vq_model
    rng = np.random.default_rng(3)
    codes = rng.integers(0, K_FRAME, (1, T0, H, H)).astype(np.int32)
    actions = np.concatenate([[A], rng.integers(0, A, T_MAX - 1)]).astype(np.int32)[None]

    def run(seed, **kw):
        return sampling.rollout(
            m.state_learner, m.state_state, m.prior_learner, m.prior_state, codes, actions,
            jax.random.PRNGKey(seed), num_samples=2, **kw,
        )  # fmt: skip

    out = run(0)
    assert out["latents"].shape == (1, 2, T_MAX, M) and out["codes"].shape == (1, 2, T_MAX, H, H)
    np.testing.assert_array_equal(out["codes"], run(0)["codes"])
    prefix = m.state_learner.encode(m.state_state, jnp.asarray(codes), jnp.asarray(actions[:, :T0]))
    np.testing.assert_array_equal(out["latents"][:, 0, :T0], prefix)  # encoder on > W steps
    # the decoder on > W steps: chunked decoding equals one call
    one = sampling.decode_latents(m.state_learner, m.state_state, out["latents"], actions[:, None])
    np.testing.assert_array_equal(one, out["codes"])
    small = sampling.decode_latents(
        m.state_learner, m.state_state, out["latents"], actions[:, None], max_logits=1
    )
    np.testing.assert_array_equal(small, out["codes"])
    for bad in (0, W):
        with pytest.raises(ValueError, match="context_steps"):
            run(0, context_steps=bad)


def _specs(runs):
    return [
        f"maze_vq,run={runs / 'vq'},frame_vqvae={runs / 'frame'},temperature=2.0",
        f"maze_baseline,run={runs / 'lstm'}",
        f"maze_baseline,run={runs / 'geco'},k=2",
    ]


def test_samplers_run_through_mbre(runs):
    episodes = mbre.load_episodes(str(runs / "episodes" / "*.npz"))
    vq, lstm, geco = (samplers.make_sampler(s, episodes) for s in _specs(runs))
    assert isinstance(vq, model_samplers.MazeVQSampler) and vq.name == _specs(runs)[0]
    assert (vq.deterministic, vq.num_samples, vq.context_steps) == (False, None, W // 2)
    assert (lstm.deterministic, lstm.num_samples) == (True, 1)
    assert (geco.deterministic, geco.num_samples) == (False, 2)
    truth, actions = episodes[0]["frames"][:T_MAX], episodes[0]["actions"][:T_MAX]
    for s in (vq, lstm, geco):
        a = s.sample(truth[:T0], actions, 2, T_MAX, np.random.default_rng(5))
        assert a.shape == (2, T_MAX, S, S, 3) and a.dtype == np.uint8
        np.testing.assert_array_equal(a[:, :T0], np.broadcast_to(truth[:T0], a[:, :T0].shape))
        b = s.sample(truth[:T0], actions, 2, T_MAX, np.random.default_rng(5))
        np.testing.assert_array_equal(a, b)
    # the baseline's own rollout, re-indexed: sampler out[:, t] is frame t + 1
    learner, state = load_maze_baseline(str(runs / "lstm"))
    own = learner.sampler(state.params, truth[None, :T0], actions[None, : T_MAX - 1])
    a = lstm.sample(truth[:T0], actions, 1, T_MAX, np.random.default_rng(0))
    np.testing.assert_array_equal(a[0, T0:], np.asarray(own)[0, 0, T0 - 1 :])

    out = mbre.evaluate([vq, lstm, geco], episodes, T0, T_MAX, 2, np.random.default_rng(0), 2)
    assert [out[s.name]["k"] for s in (vq, lstm, geco)] == [2, 1, 2]
    for r in out.values():
        assert len(r["cumulative"]["mean"]) == T_MAX - T0 and r["episodes"] == 2
        assert np.isfinite(r["target"]["mean"]).all()


def test_cli_loads_the_specs(runs, tmp_path):
    specs = json.dumps(_specs(runs)[:1])
    args = ["--config", CONFIG, "--out", str(tmp_path), "--set", f"t0={T0}"]
    args += ["--set", f"episodes={runs / 'episodes' / '*.npz'}", "--set", f"t_max={T_MAX}"]
    args += ["--set", "k=2", "--set", "sample_chunk=2", "--set", "rollout_samples=2"]
    assert cli.main([*args, "--set", f"samplers={specs}"]) == 0
    models = json.loads((tmp_path / "mbre.json").read_text())["models"]
    assert list(models) == _specs(runs)[:1] and models[_specs(runs)[0]]["k"] == 2
    recon = models[_specs(runs)[0]]["reconstruction"]
    assert set(recon) == {"frame_vqvae", "state_vqvae_posterior"}
    assert recon["frame_vqvae"]["frames"] == 2 * T_MAX


def test_bad_runs_name_the_path(runs, tmp_path):
    frame, vq, lstm = runs / "frame", runs / "vq", runs / "lstm"
    empty = tmp_path / "empty"
    (empty / "checkpoints").mkdir(parents=True)
    shutil.copy(lstm / "config.json", empty / "config.json")
    cases = [
        (f"maze_baseline,run={tmp_path / 'nothing'}", "nothing"),
        (f"maze_baseline,run={empty}", "no checkpoint"),
        (f"maze_baseline,run={lstm},step=7", "no checkpoint step 7"),
        (f"maze_baseline,run={vq / 'state'}", "not a maze_baselines config"),
        (f"maze_vq,run={tmp_path / 'nothing'},frame_vqvae={frame}", "nothing"),
        (f"maze_vq,run={lstm},frame_vqvae={frame}", "single learner run"),
        (f"maze_vq,run={frame.parent},frame_vqvae={frame}", "prior"),
        (f"maze_vq,run={vq},frame_vqvae={tmp_path / 'nothing'}", "nothing"),
        (f"maze_vq,run={vq},frame_vqvae={lstm}", "not a frame VQVAE config"),
        (f"maze_vq,run={vq},frame_vqvae={frame},context_steps={W}", "context_steps"),
        (f"maze_vq,run={vq},frame_vqvae={frame},step=3", "no checkpoint step 3"),
        (f"maze_vq,run={vq},frame_vqvae={frame},frame_step=2", "no checkpoint step 2"),
        (f"maze_vq,run={vq},frame_vqvae={frame},bogus=1", "bogus"),
    ]
    for spec, named in cases:
        with pytest.raises(ValueError, match=named) as e:
            samplers.make_sampler(spec)
        assert spec in str(e.value), e.value
    lstm_sampler = samplers.make_sampler(f"maze_baseline,run={lstm}")
    small = np.zeros((T0, 8, 8, 3), np.uint8)
    with pytest.raises(ValueError, match=r"maze_baseline,run=.*prefix_frames"):
        lstm_sampler.sample(small, np.zeros(T_MAX, int), 1, T_MAX, np.random.default_rng(0))
    with pytest.raises(ValueError, match="t0"):
        frames = np.zeros((T_MAX + 1, S, S, 3), np.uint8)
        lstm_sampler.sample(frames, np.zeros(T_MAX, int), 1, T_MAX, np.random.default_rng(0))


def test_reconstructions_of_the_trained_models(runs):
    episodes = mbre.load_episodes(str(runs / "episodes" / "*.npz"))
    vq, lstm, geco = (samplers.make_sampler(s, episodes) for s in _specs(runs))
    truth, actions = episodes[0]["frames"][:T_MAX], episodes[0]["actions"][:T_MAX]

    r = vq.reconstruct(truth, actions)
    assert set(r) == {"frame_vqvae", "state_vqvae_posterior"}
    assert all(x.first == 0 and x.frames.shape == truth.shape for x in r.values())
    np.testing.assert_array_equal(
        r["frame_vqvae"].frames, model_samplers._to_uint8(vq.coder.reconstruct(truth))
    )
    m = vq.model  # the posterior path: encoder latents of all frames, decoded
    codes = vq.coder.encode(truth).astype(np.int32)
    before = np.concatenate([[A], actions[: T_MAX - 1]]).astype(np.int32)
    latents = m.state_learner.encode(m.state_state, codes[None], before[None])
    decoded = sampling.decode_latents(m.state_learner, m.state_state, latents, before[None])
    expected = sampling.codes_to_frames(vq.coder, np.asarray(decoded)[0])
    np.testing.assert_array_equal(
        r["state_vqvae_posterior"].frames, model_samplers._to_uint8(expected)
    )

    learner, state = load_maze_baseline(str(runs / "lstm"))
    ((kind, tf_pred),) = lstm.reconstruct(truth, actions, np.random.default_rng(0)).items()
    assert kind == "teacher_forced" and tf_pred.first == 1
    np.testing.assert_array_equal(tf_pred.frames[0], truth[0])
    _, preds = msm.lstm_teacher_forced(
        learner.network, state.params, jnp.asarray(truth[None, :-1]),
        jnp.asarray(actions[None, : T_MAX - 1], jnp.int32),
    )  # fmt: skip
    np.testing.assert_allclose(
        tf_pred.frames[1:].astype(int), model_samplers._to_uint8(np.asarray(preds)[0]), atol=1
    )

    a = geco.reconstruct(truth, actions, np.random.default_rng(3))
    b = geco.reconstruct(truth, actions, np.random.default_rng(3))
    assert set(a) == {"posterior"} and a["posterior"].frames.shape == truth.shape
    np.testing.assert_array_equal(a["posterior"].frames, b["posterior"].frames)

    for s in (vq, lstm, geco):  # bad input names the sampler
        with pytest.raises(ValueError, match=re.escape(f"{s.name}: actions must be in")):
            s.reconstruct(truth, np.full_like(actions, A), np.random.default_rng(0))
        with pytest.raises(ValueError, match=re.escape(s.name)):
            s.reconstruct(truth[..., :2], actions, np.random.default_rng(0))

    out = reconstruction.evaluate([vq, lstm, geco], episodes, T_MAX, np.random.default_rng(0))
    assert out[lstm.name]["teacher_forced"]["frames"] == 2 * (T_MAX - 1)
    assert out[vq.name]["frame_vqvae"]["frames"] == 2 * T_MAX
    for kinds in out.values():
        for q in kinds.values():
            assert 0 < q["mse"] < 1 and np.isfinite(q["psnr_db"])
