"""Reusing a finished search's tree as the next search's storage (``tree_workspace``)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from actors import mcts
from actors.mcts import toy_models, tree_reuse

SIMS = 24


def _scribble(tree, rng, num_ids):
    """``tree`` with every embedding row replaced by a random valid id (ints) or NaN
    (floats): a search that read a row it had not written would change its result."""

    def fill(x):
        if jnp.issubdtype(x.dtype, jnp.integer):
            return jnp.asarray(rng.integers(0, num_ids, x.shape), x.dtype)
        return jnp.full(x.shape, jnp.nan, x.dtype)

    return tree.replace(
        embeddings=jax.tree_util.tree_map(fill, tree.embeddings),
        afterstate_embeddings=jax.tree_util.tree_map(fill, tree.afterstate_embeddings),
    )


def _assert_same_search(a, b):
    np.testing.assert_array_equal(a.visit_counts, b.visit_counts)
    np.testing.assert_array_equal(a.qvalues, b.qvalues)
    np.testing.assert_array_equal(a.value, b.value)
    np.testing.assert_array_equal(a.action, b.action)
    for name in ("node_visits", "node_values", "parents", "children_index", "children_prior"):
        np.testing.assert_array_equal(getattr(a.search_tree, name), getattr(b.search_tree, name))


@pytest.mark.parametrize("two_buffers", [False, True])
def test_a_scribbled_workspace_gives_the_fresh_trees_search(two_buffers):
    model = toy_models.random_stochastic_model(seed=7, num_states=9, num_actions=5, num_chance=3)
    dec, cha = (
        toy_models.two_buffer_fns(model) if two_buffers else (model.decision_fn, model.chance_fn)
    )
    roots = model.root(jnp.array([0, 3, 5, 8, 1, 2], jnp.int32))

    @jax.jit
    def run(key, workspace):
        return mcts.stochastic_muzero_policy(
            None, key, roots, dec, cha, SIMS, num_expansion_buckets=3, tree_workspace=workspace
        )

    fresh = run(jax.random.PRNGKey(1), None)
    rng = np.random.default_rng(0)
    num_ids = model.action_logits.shape[0] * model.num_actions
    for seed in range(3):
        key = jax.random.PRNGKey(seed)
        want = run(key, None)
        got = run(key, _scribble(fresh.search_tree, rng, num_ids))
        _assert_same_search(want, got)
        embeddings = np.asarray(got.search_tree.embeddings)
        assert not np.isnan(np.asarray(got.value)).any()
        np.testing.assert_array_equal(embeddings[:, 0], np.asarray(roots.embedding))


def test_muzero_policy_reuses_a_workspace_with_the_same_result():
    rng = np.random.default_rng(3)
    game = toy_models.two_ply_game(rng.normal(size=(4, 4)).astype(np.float32))
    roots = game.root(jnp.zeros(3, jnp.int32))

    @jax.jit
    def run(workspace):
        return mcts.muzero_policy(
            None,
            jax.random.PRNGKey(0),
            roots,
            game.recurrent_fn,
            40,
            two_player=True,
            dirichlet_fraction=0.0,
            tree_workspace=workspace,
        )

    fresh = run(None)
    _assert_same_search(fresh, run(_scribble(fresh.search_tree, rng, 6)))


def test_a_workspace_that_does_not_fit_is_refused_by_name():
    model = toy_models.random_stochastic_model(seed=2)
    roots = model.root(jnp.zeros(2, jnp.int32))

    def run(sims, workspace):
        return mcts.stochastic_muzero_policy(
            None,
            jax.random.PRNGKey(0),
            roots,
            model.decision_fn,
            model.chance_fn,
            sims,
            tree_workspace=workspace,
        )

    small = run(8, None).search_tree
    with pytest.raises(ValueError, match="tree_workspace does not fit this search"):
        run(9, small)
    with pytest.raises(ValueError, match="tree_workspace must be the search_tree"):
        run(8, {"embeddings": small.embeddings})
    dec, cha = toy_models.two_buffer_fns(model)
    with pytest.raises(ValueError, match="does not fit this search"):
        mcts.stochastic_muzero_policy(
            None, jax.random.PRNGKey(0), roots, dec, cha, 8, tree_workspace=small
        )


def test_reused_tree_search_donates_the_last_tree_and_matches_fresh_searches():
    model = toy_models.random_stochastic_model(seed=5, num_states=8, num_actions=4, num_chance=3)

    def search(key, ids, tree_workspace):
        return mcts.stochastic_muzero_policy(
            None,
            key,
            model.root(ids),
            model.decision_fn,
            model.chance_fn,
            SIMS,
            tree_workspace=tree_workspace,
        )

    reused = tree_reuse.ReusedTreeSearch(search, batch_of=lambda key, ids: ids.shape[0])
    fresh = jax.jit(lambda key, ids: search(key, ids, None))
    calls = [(0, [0, 1, 2, 3]), (1, [4, 5, 6, 7]), (2, [1, 3]), (3, [2, 2]), (4, [0, 7, 1, 6])]
    previous = None
    for seed, ids in calls:
        args = (jax.random.PRNGKey(seed), jnp.asarray(ids, jnp.int32))
        got = reused(*args)
        _assert_same_search(fresh(*args), got)
        if previous is not None:
            same_shape = previous.visit_counts.shape == got.visit_counts.shape
            embeddings = jax.tree_util.tree_leaves(previous.search_tree.embeddings)
            donated = all(x.is_deleted() for x in embeddings)
            assert donated == same_shape  # the last tree's buffers were reused exactly when it fit
        previous = got
    assert len(reused.runtimes) == 2  # one executable per batch size


def test_reused_tree_search_inside_a_trace_is_the_plain_search():
    model = toy_models.random_stochastic_model(seed=5)

    def search(ids, tree_workspace):
        return mcts.stochastic_muzero_policy(
            None,
            jax.random.PRNGKey(0),
            model.root(ids),
            model.decision_fn,
            model.chance_fn,
            SIMS,
            tree_workspace=tree_workspace,
        )

    reused = tree_reuse.ReusedTreeSearch(search, batch_of=lambda ids: ids.shape[0])
    ids = jnp.array([1, 2], jnp.int32)
    inside = jax.jit(lambda ids: reused(ids).visit_counts)(ids)
    np.testing.assert_array_equal(inside, jax.jit(search)(ids, None).visit_counts)
    assert reused.runtimes == {}
