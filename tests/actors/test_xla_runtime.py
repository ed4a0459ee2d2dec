"""Compiling a search (actors.mcts.cpu): the XLA:CPU runtime per batch size, the CPU
primitives, and the plain jit elsewhere."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from actors import mcts
from actors.mcts import cpu, primitives
from actors.mcts.cpu import runtime as xla_runtime
from tests.actors import toy_models


def test_runtime_for_follows_batch_size_and_backend():
    assert xla_runtime.runtime_for(1, "cpu") == "default"
    assert xla_runtime.runtime_for(xla_runtime.LEGACY_MIN_BATCH - 1, "cpu") == "default"
    assert xla_runtime.runtime_for(xla_runtime.LEGACY_MIN_BATCH, "cpu") == "legacy"
    assert xla_runtime.runtime_for(64, "gpu") == "default"
    assert xla_runtime.runtime_for(4, "cpu", legacy_min_batch=4) == "legacy"
    with pytest.raises(ValueError, match="batch must be >= 1"):
        xla_runtime.runtime_for(0, "cpu")
    with pytest.raises(ValueError, match="runtime must be"):
        xla_runtime.BatchJit(lambda x: x, batch_of=len, runtime="fast")


def _search_fn(num_simulations=24):
    model = toy_models.random_stochastic_model(seed=5, num_states=7, num_actions=4, num_chance=3)

    def search(key, states, invalid):
        root = model.root(states)
        return mcts.stochastic_muzero_policy(
            None, key, root, model.decision_fn, model.chance_fn, num_simulations,
            invalid_actions=invalid, dirichlet_fraction=0.0,
        )  # fmt: skip

    return search


@pytest.mark.parametrize("batch", [2, xla_runtime.LEGACY_MIN_BATCH])
def test_both_runtimes_give_the_plain_jit_search(batch):
    search = _search_fn()
    states = jnp.arange(batch, dtype=jnp.int32) % 7
    invalid = jnp.zeros((batch, 4), bool).at[0, 1].set(True)
    key = jax.random.PRNGKey(1)
    expected = jax.jit(search)(key, states, invalid)
    compiled = xla_runtime.BatchJit(search, batch_of=lambda *args: args[-1].shape[0])
    for _ in range(2):  # the second call reuses the executable
        out = compiled(key, states, invalid)
        np.testing.assert_array_equal(out.action, expected.action)
        np.testing.assert_array_equal(out.visit_counts, expected.visit_counts)
        np.testing.assert_allclose(out.qvalues, expected.qvalues, rtol=1e-6, atol=1e-6)
    want = xla_runtime.runtime_for(batch, jax.default_backend())
    assert list(compiled.runtimes.values()) == [want]
    compiled(key, states[:1], invalid[:1])  # a new shape compiles once more
    assert len(compiled.runtimes) == 2
    shapes = jax.eval_shape(compiled, key, states, invalid)  # traced: the plain jit
    assert shapes.visit_counts.shape == expected.visit_counts.shape
    assert len(compiled.runtimes) == 2


def test_the_cpu_layer_gives_the_plain_search_with_top_k_and_sub_batch_buckets():
    # B = 16 uses 4 expansion buckets (switch_update); 24 actions with top_k = 5
    # take the child slots from top_k_logsumexp (the C++ kernel where it builds).
    model = toy_models.random_stochastic_model(seed=9, num_states=11, num_actions=24, num_chance=3)

    def search(key, states, invalid):
        return mcts.stochastic_muzero_policy(
            None, key, model.root(states), model.decision_fn, model.chance_fn, 40,
            invalid_actions=invalid, dirichlet_fraction=0.0, top_k=5, root_slots=12,
        )  # fmt: skip

    batch = 16
    args = (jax.random.PRNGKey(3), jnp.arange(batch, dtype=jnp.int32) % 11)
    args += (jnp.zeros((batch, 24), bool).at[:, 0].set(True),)
    want = jax.jit(search)(*args)
    got = xla_runtime.BatchJit(search, batch_of=lambda *a: a[-1].shape[0])(*args)
    assert int(got.call_histogram["sizes"].shape[0]) == 5  # 0 and four bucket sizes
    np.testing.assert_array_equal(got.call_histogram["decision"], want.call_histogram["decision"])
    np.testing.assert_array_equal(got.visit_counts, want.visit_counts)
    np.testing.assert_array_equal(got.action, want.action)
    np.testing.assert_allclose(got.qvalues, want.qvalues, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(got.value, want.value, rtol=1e-5, atol=1e-6)


def test_an_xla_without_the_option_falls_back_to_the_default(monkeypatch):
    if jax.default_backend() != "cpu":
        pytest.skip("the option is XLA:CPU's")
    monkeypatch.setattr(xla_runtime, "LEGACY_OPTIONS", {"xla_cpu_use_thunk_runtime_gone": False})
    compiled = xla_runtime.BatchJit(lambda x: x * 2, batch_of=len, runtime="legacy")
    np.testing.assert_array_equal(compiled(jnp.arange(3)), [0, 2, 4])
    assert list(compiled.runtimes.values()) == ["default"]


def test_the_cpu_compile_traces_the_loop_conditionals_and_the_plain_jit_does_not():
    if jax.default_backend() != "cpu":
        pytest.skip("the CPU layer's lowering")
    batch = xla_runtime.LEGACY_MIN_BATCH
    search = _search_fn(num_simulations=4)
    args = (
        jax.random.PRNGKey(0),
        jnp.arange(batch, dtype=jnp.int32) % 7,
        jnp.zeros((batch, 4), bool),
    )
    plain = jax.jit(search).lower(*args).as_text()
    cpu_hlo = jax.jit(xla_runtime.with_cpu_primitives(search)).lower(*args).as_text()
    # The network calls' jax.lax.cond / switch become 0/1-trip while loops (the
    # traversal's cond between decision and chance scores stays in both).
    assert cpu_hlo.count("stablehlo.case") < plain.count("stablehlo.case")
    assert cpu_hlo.count("stablehlo.while") > plain.count("stablehlo.while")


def test_compile_search_is_the_plain_jit_off_cpu():
    search = _search_fn(num_simulations=8)
    compiled = cpu.compile_search(search, batch_of=lambda *a: a[-1].shape[0], backend="gpu")
    assert not isinstance(compiled, cpu.BatchJit)
    args = (jax.random.PRNGKey(2), jnp.arange(3, dtype=jnp.int32), jnp.zeros((3, 4), bool))
    got, want = compiled(*args), jax.jit(search)(*args)
    np.testing.assert_array_equal(got.visit_counts, want.visit_counts)
    assert isinstance(cpu.compile_search(search, len, backend="cpu"), cpu.BatchJit)


def test_primitives_default_to_lax_and_reject_unknown_overrides():
    x = jnp.arange(4.0)
    assert float(primitives.cond_update(True, lambda c, v: c + v, 1.0, (2.0,))) == 3.0
    assert float(primitives.cond_update(False, lambda c, v: c + v, 1.0, (2.0,))) == 1.0
    branches = [lambda c: c * 0, lambda c: c + 1]
    np.testing.assert_array_equal(primitives.switch_update(7, branches, x), x + 1)
    with pytest.raises(ValueError, match="unknown primitives"):
        with primitives.overriding({"argmax": jnp.argmax}):
            pass
    with primitives.overriding({"cond_update": lambda p, f, c, ops: "cpu"}):
        assert primitives.cond_update(True, None, 0) == "cpu"
    assert float(primitives.cond_update(True, lambda c: c + 1, 0.0)) == 1.0  # reset after
