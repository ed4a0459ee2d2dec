"""The search's per-root write, argmax, prior and sampling primitives against references."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from actors.mcts import expansion, policies, search, selection
from actors.mcts.cpu import runtime as cpu_runtime


def test_link_children_writes_one_entry_per_linked_root():
    children = -np.ones((3, 4, 2), np.int32)
    children[1, 2, 0] = 5
    parent = np.array([1, 2, 0], np.int32)
    slot = np.array([1, 1, 0], np.int32)
    link = np.array([True, True, False])
    got = np.asarray(search._link_children(jnp.asarray(children), parent, slot, link, 7))
    want = children.copy()
    want[0, 1, 1] = 7
    want[1, 2, 1] = 7
    np.testing.assert_array_equal(got, want)  # root 2 unlinked; root 1's other slot kept


def test_masked_argmax_matches_numpy_with_ties_and_minus_inf():
    rng = np.random.default_rng(0)
    score = rng.integers(0, 3, size=(50, 7)).astype(np.float32)  # many ties
    score[rng.random(score.shape) < 0.3] = -np.inf
    score[0] = -np.inf  # a row with nothing selectable gives slot 0, as argmax
    got = np.asarray(selection.masked_argmax(jnp.asarray(score)))
    np.testing.assert_array_equal(got, np.argmax(score, axis=-1))
    assert got.dtype == np.int32


@pytest.mark.parametrize("path", ["plain", "cpu-xla", "cpu-native"])
def test_top_k_prior_equals_softmax_over_all_entries(path, monkeypatch):
    monkeypatch.setenv("VQM_NATIVE_KERNELS", "0" if path == "cpu-xla" else "1")
    rng = np.random.default_rng(0)
    logits = (3 * rng.normal(size=(5, 300))).astype(np.float32)
    logits[1, 7:] = -np.inf  # fewer finite entries than slots
    logits[2] = 0.5  # all tied
    slots = lambda x: expansion.slots_from_logits(x, 20, 16)  # noqa: E731
    if path != "plain":  # the CPU layer's top_k_logsumexp (C++ kernel, or its XLA ops)
        slots = cpu_runtime.with_cpu_primitives(slots)
    prior, action = jax.jit(slots)(logits)

    @jax.jit
    def reference(x):  # the softmax over all entries, at the top-k entries
        top, index = jax.lax.top_k(x, 16)
        return top, index, jnp.exp(top - jax.nn.logsumexp(x, axis=-1, keepdims=True))

    top, index, want = reference(logits)
    if path == "plain":  # jax.lax.top_k and jax.nn.logsumexp: bit for bit
        np.testing.assert_array_equal(np.asarray(prior)[:, :16], np.asarray(want))
    else:  # the CPU layer's exponentials and sum: to rounding
        np.testing.assert_allclose(np.asarray(prior)[:, :16], np.asarray(want), rtol=1e-5)
    np.testing.assert_array_equal(np.asarray(prior)[:, 16:], 0.0)
    want_action = np.where(np.isneginf(np.asarray(top)), -1, np.asarray(index))
    np.testing.assert_array_equal(np.asarray(action)[:, :16], want_action)
    assert (np.asarray(action)[1, 7:] == -1).all()


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="XLA:CPU lowering")
def test_top_k_slots_on_the_xla_path_compile_to_the_topk_kernel_not_a_sort(monkeypatch):
    # XLA:CPU keeps top_k as its TopK kernel only while both outputs are used
    # whole; a slice of the values (e.g. top[:, :1] as the row maximum) leaves a
    # full sort of every row.
    monkeypatch.setenv("VQM_NATIVE_KERNELS", "0")
    slots = cpu_runtime.with_cpu_primitives(lambda x: expansion.slots_from_logits(x, 32, 16))
    hlo = jax.jit(slots).lower(jnp.zeros((8, 4672))).compile().as_text()
    assert 'custom_call_target="TopK"' in hlo
    assert " sort(" not in hlo


def test_sample_action_draws_what_jax_random_categorical_draws():
    rng = np.random.default_rng(1)
    probs = rng.dirichlet(np.ones(40), size=6).astype(np.float32)
    probs[0, 5:] = 0.0  # zero-probability actions are never drawn
    sample = jax.jit(policies._sample_action)
    for seed in range(20):
        key = jax.random.PRNGKey(seed)
        got = np.asarray(sample(key, jnp.asarray(probs), 1.0))
        logits = jnp.log(jnp.maximum(probs, jnp.finfo(jnp.float32).tiny))
        logits = logits - jnp.max(logits, axis=-1, keepdims=True)
        np.testing.assert_array_equal(got, np.asarray(jax.random.categorical(key, logits)))
        assert got[0] < 5
