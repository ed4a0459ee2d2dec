"""Per-batch-size choice of the XLA:CPU runtime for compiled searches (actors.mcts.xla_runtime)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from actors import mcts
from actors.mcts import toy_models, xla_runtime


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


def test_an_xla_without_the_option_falls_back_to_the_default(monkeypatch):
    if jax.default_backend() != "cpu":
        pytest.skip("the option is XLA:CPU's")
    monkeypatch.setattr(xla_runtime, "LEGACY_OPTIONS", {"xla_cpu_use_thunk_runtime_gone": False})
    compiled = xla_runtime.BatchJit(lambda x: x * 2, batch_of=len, runtime="legacy")
    np.testing.assert_array_equal(compiled(jnp.arange(3)), [0, 2, 4])
    assert list(compiled.runtimes.values()) == ["default"]
