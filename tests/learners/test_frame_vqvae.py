"""Frame VQVAE: shapes, PSNR, training, exact resume, FrameCoder, input checks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from configs import frame_vqvae as configs
from learners.frame_vqvae import data as data_lib
from learners.frame_vqvae import frames_from_npz
from learners.frame_vqvae.encoding import FrameCoder
from learners.frame_vqvae.learner import FrameVQVAELearner, model_config, restore_state
from networks.frame_vqvae import FrameVQVAE, frame_mse, psnr
from networks.vector_quantizer import VQ_STATE

S = 16  # tiny frames: 16x16 -> 8x8 code grid


def tiny_config():
    c = configs.get_config("cpu_small")
    c.batch_size = 8
    c.model.frame_size = S
    c.model.num_downsamples = 1
    c.model.hidden = 16
    c.model.num_res_blocks = 1
    c.model.res_bottleneck = 8
    c.vq.num_codes = 32
    c.vq.code_dim = 8
    c.optim.learning_rate = 3e-3
    c.checkpoint_every = 2
    c.log_every = 2
    c.eval_every = 2
    c.usage_window = 4
    c.valid_batch_size = 8
    c.tensorboard = False
    c.prefetch = 2
    return c


def structured_frames(n: int, seed: int = 0) -> np.ndarray:
    """uint8 [n, S, S, 3]: a coloured background with one coloured rectangle."""
    rng = np.random.default_rng(seed)
    frames = np.empty((n, S, S, 3), np.uint8)
    for i in range(n):
        frames[i] = rng.integers(0, 256, 3)
        y, x = rng.integers(0, S - 4, 2)
        h, w = rng.integers(3, 8, 2)
        frames[i, y : y + h, x : x + w] = rng.integers(0, 256, 3)
    return frames


@pytest.fixture(scope="module")
def frames():
    return structured_frames(48)


@pytest.fixture(scope="module")
def learner():
    return FrameVQVAELearner(tiny_config())


def _run(learner, frames, workdir, num_steps, validate=True):
    c = learner.config
    return learner.train(
        lambda start: data_lib.random_batches(frames, c.batch_size, c.seed, start),
        workdir,
        num_steps=num_steps,
        make_valid_batches=(lambda: data_lib.sequential_batches(frames[:12], 8))
        if validate
        else None,
        log_fn=None,
    )


@pytest.fixture(scope="module")
def runs(tmp_path_factory, learner, frames):
    """A straight 4-step run and a 2 + restart + 2 run (one learner: one compile)."""
    root = tmp_path_factory.mktemp("frame_runs")
    straight = _run(learner, frames, str(root / "a"), 4)
    _run(learner, frames, str(root / "b"), 2, validate=False)  # "crash" after step 2
    resumed = _run(learner, frames, str(root / "b"), 4, validate=False)
    return root, straight, resumed


def test_configs():
    for variant in ("paper", "cpu_small"):
        c = configs.get_config(variant)
        assert (c.vq.num_codebooks, c.vq.num_codes, c.vq.code_dim) == (1, 512, 64)
        assert c.model.frame_size // 2**c.model.num_downsamples == 16
    with pytest.raises(ValueError, match="nope"):
        configs.get_config("nope")


def test_psnr_hand_computed():
    np.testing.assert_allclose(psnr(jnp.array([0.01, 1.0, 1e-4])), [20.0, 0.0, 40.0], rtol=1e-6)
    # Same number on the [0, 255] scale with peak 255.
    np.testing.assert_allclose(psnr(0.01 * 255.0**2, peak=255.0), 20.0, rtol=1e-6)
    black = np.zeros((2, S, S, 3), np.uint8)
    recon = jnp.full((2, S, S, 3), 0.5)
    np.testing.assert_allclose(frame_mse(black, recon), [0.25, 0.25], rtol=1e-6)
    np.testing.assert_allclose(psnr(frame_mse(black, recon)), [10 * np.log10(4.0)] * 2, rtol=1e-6)
    # The recon is clipped to [0, 1] first: -1 on black is a perfect frame (100 dB cap).
    np.testing.assert_allclose(psnr(frame_mse(black, -jnp.ones((2, S, S, 3)))), [100.0, 100.0])
    white = np.full((1, S, S, 3), 255, np.uint8)
    half = jnp.zeros((1, S, S, 3)).at[:, :, : S // 2].set(1.0)  # half the pixels off by 1
    np.testing.assert_allclose(psnr(frame_mse(white, half)), [10 * np.log10(2.0)], rtol=1e-5)


def test_network_shapes(learner, frames):
    state = learner.init({"frames": frames[:4]})
    net, variables = learner.network, {"params": state.params, VQ_STATE: state.vq_state}
    out = net.apply(variables, frames[:4])
    assert out.recon.shape == (4, S, S, 3) and out.z.shape == (4, 8, 8, 8)
    codes = net.apply(variables, frames[:4], method=FrameVQVAE.encode)
    assert codes.shape == (4, 8, 8) and codes.dtype == jnp.int32
    np.testing.assert_array_equal(codes, out.indices)
    decoded = net.apply(variables, codes, method=FrameVQVAE.decode_codes)
    assert decoded.shape == (4, S, S, 3)
    assert float(decoded.min()) >= 0.0 and float(decoded.max()) <= 1.0


def test_training_reduces_loss(learner, frames):
    batch = {"frames": frames[:8]}
    state = learner.init(batch)
    dev = learner.device_batch(batch)
    losses = []
    for _ in range(25):
        state, m = learner.train_step(state, dev)
        losses.append(float(m["reconstruction_loss"]))
    assert np.mean(losses[-3:]) < 0.5 * np.mean(losses[:3])
    assert float(m["psnr"]) > 10.0 * np.log10(1.0 / losses[0])


def test_resume_matches_uninterrupted(runs):
    root, straight, resumed = runs
    assert int(straight.step) == int(resumed.step) == 4
    leaves = jax.tree_util.tree_leaves
    for a, b in zip(
        leaves((straight.params, straight.vq_state, straight.opt_state)),
        leaves((resumed.params, resumed.vq_state, resumed.opt_state)),
        strict=True,
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    _, restored = restore_state(tiny_config(), str(root / "a" / "checkpoints"))
    assert int(restored.step) == 4
    text = (root / "a" / "metrics.jsonl").read_text()
    for key in ("valid/psnr", "train/psnr", "train/usage", "train/restarts", "train/steps_per_sec"):
        assert f'"{key}"' in text, key


def test_frame_coder_round_trip(runs, frames):
    root, straight, _ = runs
    coder = FrameCoder(str(root / "a"), batch_size=4).load()
    assert (coder.step, coder.grid_size, coder.num_codes) == (4, 8, 32)
    x = frames[:6]  # 6 = 4 + 2 padded rows
    codes = coder.encode(x)
    assert codes.shape == (6, 8, 8) and codes.dtype == np.int32
    net = FrameVQVAE(model_config(tiny_config()))
    variables = {"params": straight.params, VQ_STATE: straight.vq_state}
    own = np.asarray(net.apply(variables, x, method=FrameVQVAE.reconstruct))
    np.testing.assert_allclose(coder.decode(codes), own, atol=1e-5)
    np.testing.assert_allclose(coder.reconstruct(x), own, atol=1e-5)
    with pytest.raises(ValueError, match="codes"):
        coder.decode(np.full((1, 8, 8), 32, np.int32))  # out of range
    with pytest.raises(ValueError, match="frames"):
        coder.encode(x.astype(np.float32))


def test_bad_inputs(learner, frames):
    with pytest.raises(ValueError, match=r"batch\['frames'\]"):
        learner.device_batch({"frames": frames[:2].astype(np.float32)})
    with pytest.raises(ValueError, match=r"batch\['frames'\]"):
        learner.device_batch({"frames": np.zeros((2, S, S + 1, 3), np.uint8)})
    with pytest.raises(ValueError, match="frames"):
        learner.device_batch({"pixels": frames[:2]})
    state = learner.init({"frames": frames[:2]})
    variables = {"params": state.params, VQ_STATE: state.vq_state}
    with pytest.raises(ValueError, match="frames"):
        learner.network.apply(variables, frames[:2, :8])
    with pytest.raises(ValueError, match="codes"):
        learner.network.apply(
            variables, np.zeros((2, 4, 4), np.int32), method=FrameVQVAE.decode_codes
        )


def test_frames_from_npz(tmp_path, frames):
    np.savez(tmp_path / "ep0.npz", frames=frames[:10], actions=np.zeros(9))
    np.savez(tmp_path / "ep1.npz", frames=frames[10:20])
    out = frames_from_npz(str(tmp_path / "ep*.npz"), max_frames=15)
    np.testing.assert_array_equal(out, frames[:15])
    train, valid = data_lib.train_valid_frames(str(tmp_path / "ep*.npz"), 0, 0.5, 4)
    np.testing.assert_array_equal(train, frames[:10])
    np.testing.assert_array_equal(valid, frames[10:14])
    with pytest.raises(FileNotFoundError, match="missing"):
        frames_from_npz(str(tmp_path / "missing*.npz"))
    (tmp_path / "ep.tfrecord").write_bytes(b"")
    with pytest.raises(ValueError, match="unsupported"):
        frames_from_npz(str(tmp_path / "ep*"))
    np.savez(tmp_path / "bad.npz", pixels=frames[:2])
    with pytest.raises(ValueError, match="bad.npz"):
        frames_from_npz(str(tmp_path / "bad.npz"))
    np.savez(tmp_path / "float.npz", frames=frames[:2].astype(np.float32))
    with pytest.raises(ValueError, match="uint8"):
        frames_from_npz(str(tmp_path / "float.npz"))


def test_export_zeroes_only_the_optimiser_state(runs, tmp_path):
    from learners.common import export

    root, straight, _ = runs
    out = tmp_path / "slim"
    assert export.export_run(str(root / "a"), str(out)) == 4
    assert (out / "config.json").read_text() == (root / "a" / "config.json").read_text()
    _, slim = restore_state(tiny_config(), str(out / "checkpoints"))
    leaves = jax.tree_util.tree_leaves
    assert int(slim.step) == 4
    for a, b in zip(
        leaves((slim.params, slim.vq_state)),
        leaves((straight.params, straight.vq_state)),
        strict=True,
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert all(not np.any(np.asarray(x)) for x in leaves(slim.opt_state))
    assert any(np.any(np.asarray(x)) for x in leaves(straight.opt_state))
    with pytest.raises(ValueError, match="slim"):
        export.export_run(str(root / "a"), str(out))  # never overwrites
    with pytest.raises(ValueError, match="nowhere"):
        export.export_run(str(tmp_path / "nowhere"), str(tmp_path / "x"))
