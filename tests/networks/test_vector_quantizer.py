"""Hand-computed checks of the EMA vector quantiser."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from networks import vector_quantizer as vq

# One codebook (M=1), three 2-D codes (K=3).
CODEBOOK = np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]]], np.float32)  # [1, 3, 2]


def _state(codebook=CODEBOOK, count=None, initialized=True):
    m, k, _ = codebook.shape
    count = np.ones((m, k), np.float32) if count is None else np.asarray(count, np.float32)
    return vq.CodebookState(
        codebook=jnp.asarray(codebook),
        ema_count=jnp.asarray(count),
        ema_sum=jnp.asarray(codebook * count[..., None]),
        initialized=jnp.array(initialized),
    )


def test_assignment_nearest_euclidean():
    z = np.array([[[0.1, 0.1]], [[0.9, -0.2]], [[0.2, 1.2]], [[0.5, 0.0]]], np.float32)
    # distances^2 row 2: (0.04+1.44, 0.64+1.44, 0.04+0.64) -> code 2.
    # row 3: 0.25 vs 0.25 (tie between code 0 and 1) -> lowest index 0.
    d = vq.squared_distances(jnp.asarray(z), jnp.asarray(CODEBOOK))
    np.testing.assert_allclose(d[2, 0], [1.48, 2.08, 0.68], rtol=1e-5)
    np.testing.assert_array_equal(vq.nearest_codes(jnp.asarray(z), CODEBOOK)[:, 0], [0, 1, 2, 0])


def test_assignment_per_codebook():
    cb = np.stack([CODEBOOK[0], -CODEBOOK[0]])  # [2, 3, 2]
    z = np.array([[[0.0, 1.9], [0.0, -1.9]]], np.float32)  # [1, 2, 2]
    np.testing.assert_array_equal(vq.nearest_codes(jnp.asarray(z), cb), [[2, 2]])
    np.testing.assert_allclose(vq.lookup(jnp.asarray(cb), jnp.array([[1, 2]])), [[[1, 0], [0, -2]]])


def test_ema_update_hand_computed():
    state = _state(count=[[2.0, 1.0, 1.0]])
    z = jnp.array([[[1.0, 1.0]], [[3.0, 1.0]]])  # both assigned to code 1
    idx = jnp.array([[1], [1]])
    new = vq.ema_update(state, z, idx, decay=0.5, epsilon=0.0)
    # counts: 0.5*[2,1,1] + 0.5*[0,2,0] = [1, 1.5, 0.5]
    np.testing.assert_allclose(new.ema_count, [[1.0, 1.5, 0.5]])
    # sums: code1: 0.5*[1,0] + 0.5*[4,2] = [2.5, 1]; code2: 0.5*[0,2] = [0,1]
    np.testing.assert_allclose(new.ema_sum, [[[0, 0], [2.5, 1.0], [0, 1.0]]])
    np.testing.assert_allclose(new.codebook, [[[0, 0], [2.5 / 1.5, 1 / 1.5], [0, 2.0]]], rtol=1e-6)


def test_laplace_smoothing():
    count = jnp.array([[3.0, 1.0, 0.0]])
    ema_sum = jnp.array([[[3.0, 0.0], [0.0, 1.0], [0.0, 0.0]]])
    eps = 0.5
    # n = 4; smoothed = (c + 0.5) / (4 + 1.5) * 4 = [14/5.5, 6/5.5, 2/5.5]
    cb = vq.smoothed_codebook(count, ema_sum, eps)
    expected = np.array([[[3 * 5.5 / 14, 0], [0, 5.5 / 6], [0, 0]]])
    np.testing.assert_allclose(cb, expected, rtol=1e-6)


def test_straight_through_gradient_is_identity():
    z = jnp.array([[[0.2, 0.3]]])
    e = jnp.array([[[1.0, -1.0]]])
    w = jnp.array([[[2.0, 5.0]]])

    def f(z):
        return jnp.sum(w * vq.straight_through(z, e))

    np.testing.assert_allclose(vq.straight_through(z, e), e)
    np.testing.assert_allclose(jax.grad(f)(z), w)


def test_commitment_loss_value_and_gradient():
    z = jnp.array([[[1.0, 2.0]], [[0.0, 0.0]]])  # B=2, M=1
    e = jnp.array([[[0.0, 0.0]], [[3.0, 4.0]]])
    # beta * mean(||z - e||^2) = 0.25 * (5 + 25) / 2 = 3.75
    loss = vq.commitment_loss(z, e, beta=0.25)
    np.testing.assert_allclose(loss, 3.75)
    # d/dz = beta * 2 (z - e) / 2; nothing flows to e.
    gz, ge = jax.grad(lambda z, e: vq.commitment_loss(z, e, 0.25), argnums=(0, 1))(z, e)
    np.testing.assert_allclose(gz, 0.25 * (z - e))
    np.testing.assert_allclose(ge, 0.0)


def test_dead_code_restart():
    state = _state(count=[[2.0, 0.001, 0.5]])
    z = jnp.array([[[5.0, 5.0]], [[6.0, 6.0]], [[7.0, 7.0]]])
    new, restarts = vq.restart_dead_codes(
        state, z, jax.random.PRNGKey(0), dead_threshold=0.01, restart_count=1.0
    )
    np.testing.assert_array_equal(restarts, [1])
    # Live codes untouched; the dead code is one of the batch rows with count 1.
    np.testing.assert_allclose(new.codebook[0, 0], CODEBOOK[0, 0])
    np.testing.assert_allclose(new.codebook[0, 2], CODEBOOK[0, 2])
    assert any(np.allclose(new.codebook[0, 1], z[i, 0]) for i in range(3))
    np.testing.assert_allclose(new.ema_count, [[2.0, 1.0, 0.5]])
    np.testing.assert_allclose(new.ema_sum[0, 1], new.codebook[0, 1])


def test_perplexity():
    counts = jnp.array([[2.0, 2.0, 0.0, 0.0], [4.0, 0.0, 0.0, 0.0]])
    np.testing.assert_allclose(vq.perplexity(counts), [2.0, 1.0], rtol=1e-6)


def test_kmeans_init_finds_clusters():
    rng = np.random.default_rng(0)
    centres = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    z = centres[rng.integers(0, 3, 60)] + 0.01 * rng.normal(size=(60, 2))
    z = jnp.asarray(z[:, None, :], jnp.float32)
    state = vq.kmeans_init(vq.empty_state(1, 3, 2), z, jax.random.PRNGKey(1), 10, 1.0)
    got = np.sort(np.round(np.asarray(state.codebook[0])), axis=0)
    np.testing.assert_allclose(got, np.sort(centres, axis=0), atol=0.1)


@pytest.mark.parametrize("kmeans_iters", [0, 3])
def test_module_initialises_then_updates(kmeans_iters):
    cfg = vq.VQConfig(num_codebooks=2, num_codes=4, code_dim=3, kmeans_iters=kmeans_iters)
    module = vq.VectorQuantizer(cfg)
    z = jax.random.normal(jax.random.PRNGKey(0), (16, 6))
    variables = module.init(jax.random.PRNGKey(1), z, train=True)
    assert not bool(variables[vq.VQ_STATE]["codebooks"].initialized)
    out, upd = module.apply(
        variables, z, train=True, mutable=[vq.VQ_STATE], rngs={vq.VQ_RNG: jax.random.PRNGKey(2)}
    )
    state = upd[vq.VQ_STATE]["codebooks"]
    assert bool(state.initialized)
    # Every code now is a batch row (restart) or a k-means centre: none at zero.
    assert np.all(np.linalg.norm(np.asarray(state.codebook), axis=-1) > 0)
    assert out.quantized.shape == (16, 2, 3)
    # Eval mode quantises to the stored codes and leaves the state alone.
    out2 = module.apply({vq.VQ_STATE: upd[vq.VQ_STATE]}, z, train=False)
    np.testing.assert_allclose(
        out2.quantized, vq.lookup(state.codebook, out2.indices), rtol=1e-6, atol=1e-6
    )
