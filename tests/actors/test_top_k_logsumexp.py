"""The C++ top-k + log-sum-exp kernel against jax.lax.top_k and jax.nn.logsumexp."""

import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from actors.mcts.cpu import native_build, top_k_logsumexp

needs_native = pytest.mark.skipif(
    jax.default_backend() != "cpu" or native_build.compiler() is None,
    reason="the C++ kernel is built with the machine's C++ compiler, for XLA:CPU",
)


def _rows(m: int, seed: int = 0) -> np.ndarray:
    """Rows that exercise the order: random, ties, -inf masks, signed zeros, NaN, +inf."""
    rng = np.random.default_rng(seed)
    x = (3 * rng.normal(size=(12, m))).astype(np.float32)
    x[1] = np.round(x[1])  # many ties
    x[2] = 0.25  # all tied
    x[3, 3:] = -np.inf  # fewer finite entries than k
    x[4] = -np.inf  # nothing finite
    x[5, ::2] = -0.0
    x[5, 1::2] = 0.0  # -0.0 sorts below 0.0
    x[6, m // 3] = np.nan  # NaN sorts above everything
    x[7, m // 2] = np.inf
    x[8] = np.sort(x[8])  # ascending: every entry beats the running k-th
    x[9] = np.sort(x[9])[::-1]
    x[10, -1] = 50.0  # the maximum in the tail that is not a whole vector
    x[11] = rng.integers(-3, 3, size=m).astype(np.float32) - 1e3
    return x


def _compiled(k, **options):
    fn = jax.jit(lambda x: top_k_logsumexp.top_k_logsumexp(x, k))
    return lambda x: fn.lower(x).compile(compiler_options=options or None)(x)


@needs_native
@pytest.mark.parametrize("runtime", ["default", "legacy"])
@pytest.mark.parametrize(
    ("m", "k"), [(4672, 16), (4673, 16), (4672, 64), (4672, 33), (300, 64), (37, 5), (7, 7), (9, 1)]
)
def test_native_kernel_returns_lax_top_k_exactly_and_logsumexp_to_rounding(runtime, m, k):
    assert top_k_logsumexp.native_status().startswith("native")
    x = _rows(m)
    options = {"xla_cpu_use_thunk_runtime": False} if runtime == "legacy" else {}
    values, indices, lse = _compiled(k, **options)(x)
    want_values, want_indices = jax.lax.top_k(x, k)
    np.testing.assert_array_equal(np.asarray(indices), np.asarray(want_indices))
    np.testing.assert_array_equal(np.asarray(values), np.asarray(want_values))  # NaN == NaN
    want_lse = np.asarray(jax.nn.logsumexp(x, axis=-1))
    np.testing.assert_allclose(np.asarray(lse), want_lse, rtol=2e-6, atol=1e-6)
    assert np.isnan(np.asarray(lse)[6]) and np.asarray(lse)[7] == np.inf
    assert np.asarray(lse)[4] == -np.inf


@needs_native
def test_compiled_search_step_uses_the_kernel_and_no_sort():
    hlo = (
        jax.jit(lambda x: top_k_logsumexp.top_k_logsumexp(x, 16))
        .lower(jnp.zeros((8, 4672)))
        .compile()
        .as_text()
    )
    assert f'custom_call_target="{top_k_logsumexp.TARGET}"' in hlo
    assert "TopK" not in hlo and " sort(" not in hlo


def test_xla_path_is_reference_bit_for_bit(monkeypatch):
    monkeypatch.setenv("VQM_NATIVE_KERNELS", "0")
    assert top_k_logsumexp.native_status() == "xla: VQM_NATIVE_KERNELS=0"
    x = _rows(4672, seed=1)
    fn = jax.jit(lambda x: top_k_logsumexp.top_k_logsumexp(x, 16))
    assert top_k_logsumexp.TARGET not in fn.lower(x).compile().as_text()
    for got, want in zip(
        fn(x), jax.jit(lambda x: top_k_logsumexp.reference(x, 16))(x), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


def test_leading_axes_vmap_and_eager_calls_agree_with_one_batch():
    x = _rows(500, seed=2)[[0, 1, 3, 8, 9, 10]].reshape(2, 3, 500)
    flat = jax.jit(lambda x: top_k_logsumexp.top_k_logsumexp(x, 8))(x.reshape(6, 500))
    shaped = jax.jit(lambda x: top_k_logsumexp.top_k_logsumexp(x, 8))(x)
    mapped = jax.jit(jax.vmap(lambda r: top_k_logsumexp.top_k_logsumexp(r, 8)))(x)
    eager = top_k_logsumexp.top_k_logsumexp(x, 8)
    for out in (shaped, mapped, eager):
        assert out[0].shape == (2, 3, 8) and out[1].dtype == jnp.int32 and out[2].shape == (2, 3)
        for got, want in zip(out, flat, strict=True):
            np.testing.assert_array_equal(np.asarray(got).reshape(want.shape), np.asarray(want))


def test_large_k_and_other_dtypes_take_the_xla_path_with_the_same_result():
    x = _rows(600, seed=3)
    k = top_k_logsumexp.MAX_NATIVE_K + 1
    fn = jax.jit(lambda x: top_k_logsumexp.top_k_logsumexp(x, k))
    assert top_k_logsumexp.TARGET not in fn.lower(x).compile().as_text()
    np.testing.assert_array_equal(np.asarray(fn(x)[1]), np.asarray(jax.lax.top_k(x, k)[1]))
    half = jnp.asarray(x[:4], jnp.bfloat16)
    got = jax.jit(lambda x: top_k_logsumexp.top_k_logsumexp(x, 4))(half)
    assert got[0].dtype == jnp.bfloat16 and got[2].dtype == jnp.bfloat16
    np.testing.assert_array_equal(np.asarray(got[1]), np.asarray(jax.lax.top_k(half, 4)[1]))


@pytest.mark.parametrize(("shape", "k"), [((4, 10), 0), ((4, 10), 11), ((), 1)])
def test_bad_k_or_shape_is_an_error_naming_it(shape, k):
    with pytest.raises(ValueError, match="k must be|at least one axis"):
        top_k_logsumexp.top_k_logsumexp(jnp.zeros(shape), k)


@pytest.mark.skipif(shutil.which("g++") is None and shutil.which("c++") is None, reason="no C++")
def test_build_is_cached_and_a_compile_error_names_the_source(tmp_path, monkeypatch):
    monkeypatch.setenv("VQM_NATIVE_CACHE", str(tmp_path / "cache"))
    good = tmp_path / "ok.cc"
    good.write_text('extern "C" int vqm_answer() { return 42; }\n')
    first = native_build.library_path(good)
    mtime = first.stat().st_mtime_ns
    assert native_build.library_path(good) == first and first.stat().st_mtime_ns == mtime
    good.write_text('extern "C" int vqm_answer() { return 43; }\n')
    assert native_build.library_path(good) != first  # a changed source builds anew
    bad = tmp_path / "bad.cc"
    bad.write_text("this is not C++\n")
    with pytest.raises(native_build.NativeBuildError, match="bad.cc"):
        native_build.library_path(bad)
    assert sorted(p.suffix for p in (tmp_path / "cache").iterdir()) == [".so", ".so"]
    monkeypatch.setenv("CXX", str(tmp_path / "no-such-compiler"))
    with pytest.raises(native_build.NativeBuildError, match="no-such-compiler"):
        native_build.library_path(good)
