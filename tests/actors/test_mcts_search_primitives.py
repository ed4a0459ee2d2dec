"""The search's per-root write and argmax primitives against plain numpy."""

import jax.numpy as jnp
import numpy as np

from actors.mcts import search, selection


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
