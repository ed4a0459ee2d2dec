"""Root masking, compact root / top-k interior slots, tree shapes and memory."""

import jax
import jax.numpy as jnp
import numpy as np

from actors import mcts
from actors.mcts import tree as tree_lib
from tests.actors import toy_models


def test_masking_never_selects_an_illegal_root_action():
    model = toy_models.random_stochastic_model(seed=5, num_states=9, num_actions=10, num_chance=4)
    batch = 8
    rng = np.random.default_rng(0)
    invalid = rng.random((batch, 10)) < 0.6
    invalid[np.arange(batch), rng.integers(0, 10, batch)] = False  # at least one legal move
    invalid[0] = True
    invalid[0, 7] = False  # a single legal move
    root = model.root(jnp.asarray(rng.integers(0, 9, batch), jnp.int32))
    # favour illegal moves in the prior, so masking is what keeps them out
    root = root.replace(prior_logits=root.prior_logits + 5.0 * jnp.asarray(invalid))

    @jax.jit
    def run(root, key, invalid):
        kw = dict(invalid_actions=invalid, dirichlet_fraction=0.5, temperature=1.0)
        full = mcts.stochastic_muzero_policy(
            None, key, root, model.decision_fn, model.chance_fn, 40, **kw
        )
        compact = mcts.stochastic_muzero_policy(
            None, key, root, model.decision_fn, model.chance_fn, 40, root_slots=3, top_k=2, **kw
        )
        return full, compact

    for seed in range(3):
        for out in run(root, jax.random.PRNGKey(seed), jnp.asarray(invalid)):
            visits = np.asarray(out.visit_counts)
            assert (visits[invalid] == 0).all()
            assert (np.asarray(out.action_weights)[invalid] == 0).all()
            assert not invalid[np.arange(batch), np.asarray(out.action)].any()
            np.testing.assert_allclose(visits.sum(-1), 40)
            assert visits[0, 7] == 40


def test_compact_root_and_top_k_slots():
    model = toy_models.random_stochastic_model(seed=2, num_states=6, num_actions=6, num_chance=3)
    root = model.root(jnp.zeros(2, jnp.int32))
    invalid = jnp.zeros((2, 6), bool).at[0, :4].set(True)  # root 0: 2 legal moves, root 1: 6

    out = jax.jit(
        lambda root, key: mcts.stochastic_muzero_policy(
            None,
            key,
            root,
            model.decision_fn,
            model.chance_fn,
            30,
            invalid,
            root_slots=4,
            top_k=2,
            dirichlet_fraction=0.0,
        )
    )(root, jax.random.PRNGKey(0))
    tree = out.search_tree
    assert tree.root_action.shape == (2, 4)
    assert tree.children_index.shape == (2, 31, 3)  # W = max(top_k, C)
    # root 0: the two legal moves, the other slots are unusable
    assert sorted(np.asarray(tree.root_action[0, :2]).tolist()) == [4, 5]
    assert np.asarray(tree.root_slot_invalid[0]).tolist() == [False, False, True, True]
    # root 1: the 4 highest-prior actions, highest first
    prior = np.asarray(jax.nn.softmax(root.prior_logits[1]))
    np.testing.assert_array_equal(tree.root_action[1], np.argsort(-prior)[:4])
    assert np.asarray(out.visit_counts[1])[np.argsort(-prior)[4:]].sum() == 0
    # interior decision nodes keep the top-2 actions of their own prior
    used = np.asarray(tree.node_visits) > 0
    for b in range(2):
        for n in np.nonzero(used[b])[0][1:]:
            actions = np.asarray(tree.children_action[b, n])
            if bool(tree.is_chance[b, n]):
                assert actions.tolist() == [0, 1, 2]
            else:
                state = int(tree.embeddings[b, n])
                top2 = np.argsort(-model.action_logits[state], kind="stable")[:2]
                assert sorted(actions[:2].tolist()) == sorted(top2.tolist())
                assert actions[2] == -1


def test_different_afterstate_structure_uses_two_buffers():
    model = toy_models.random_stochastic_model(seed=4)

    dec, cha = toy_models.two_buffer_fns(model)
    out = jax.jit(lambda root, key: mcts.stochastic_muzero_policy(None, key, root, dec, cha, 20))(
        model.root(jnp.zeros(3, jnp.int32)), jax.random.PRNGKey(0)
    )
    assert out.search_tree.afterstate_embeddings["extra"].shape == (3, 21, 2)
    np.testing.assert_allclose(out.visit_counts.sum(-1), 20)


def test_two_buffer_search_matches_the_one_buffer_search_node_for_node():
    """States live in ``embeddings`` at decision nodes and afterstates in
    ``afterstate_embeddings`` at chance nodes; the search itself is unchanged."""
    model = toy_models.random_stochastic_model(seed=4)

    dec, cha = toy_models.two_buffer_fns(model)
    root = model.root(jnp.array([0, 1, 2, 3], jnp.int32))
    search = jax.jit(
        lambda d, c: mcts.stochastic_muzero_policy(
            None, jax.random.PRNGKey(0), root, d, c, 24, num_expansion_buckets=2
        ),
        static_argnums=(0, 1),
    )
    one, two = search(model.decision_fn, model.chance_fn), search(dec, cha)
    np.testing.assert_array_equal(one.visit_counts, two.visit_counts)
    np.testing.assert_allclose(one.qvalues, two.qvalues, rtol=1e-6)
    t1, t2 = one.search_tree, two.search_tree
    created = np.asarray(t1.parents) >= 0
    chance = np.asarray(t1.is_chance)
    ids_two = np.where(chance, t2.afterstate_embeddings["id"], t2.embeddings)
    np.testing.assert_array_equal(
        np.where(created, t1.embeddings, 0), np.where(created, ids_two, 0)
    )
    extra = np.asarray(t2.afterstate_embeddings["extra"])
    assert (extra[created & chance] == 1).all()  # other rows of a buffer are never read


def test_compact_tree_is_much_smaller_than_dense_for_chess_sizes():
    """Shapes only (eval_shape): B=1024, 800 simulations, 4672 actions, 64 codes."""
    batch, sims, actions, codes = 1024, 800, 4672, 64
    emb = (8, 8, 64)

    def dec(params, key, action, state):
        out = mcts.DecisionRecurrentFnOutput(
            chance_logits=jnp.zeros((action.shape[0], codes)),
            afterstate_value=jnp.zeros(action.shape),
        )
        return out, state

    def cha(params, key, code, after):
        z = jnp.zeros(code.shape)
        return mcts.ChanceRecurrentFnOutput(
            action_logits=jnp.zeros((code.shape[0], actions)), value=z, reward=z, discount=z + 1
        ), after

    root = mcts.RootFnOutput(
        prior_logits=jax.ShapeDtypeStruct((batch, actions), jnp.float32),
        value=jax.ShapeDtypeStruct((batch,), jnp.float32),
        embedding=jax.ShapeDtypeStruct((batch,) + emb, jnp.float32),
    )
    tree = jax.eval_shape(
        lambda r: (
            mcts.stochastic_muzero_policy(
                None, jax.random.PRNGKey(0), r, dec, cha, sims, top_k=16
            ).search_tree
        ),
        root,
    )
    n = sims + 1
    assert tree.children_index.shape == (batch, n, codes)
    assert tree.root_action.shape == (batch, 256)
    assert tree.afterstate_embeddings is None  # one shared embedding buffer
    embeddings = tree_lib.nbytes(tree.embeddings)
    assert embeddings == batch * n * 8 * 8 * 64 * 4
    search_arrays = tree_lib.nbytes(tree) - embeddings
    dense_children = 6 * batch * n * (actions + codes) * 4  # mctx: 6 [B, N, A + C] arrays
    assert search_arrays < dense_children / 50


def test_sub_batch_buckets_give_identical_results():
    """Evaluating the network on compacted sub-batches changes cost, not results."""
    model = toy_models.random_stochastic_model(seed=6, num_states=8, num_actions=5, num_chance=3)
    root = model.root(jnp.arange(8, dtype=jnp.int32))

    @jax.jit
    def run(root, key):
        args = (None, key, root, model.decision_fn, model.chance_fn, 16)
        one = mcts.stochastic_muzero_policy(*args, num_expansion_buckets=1)
        four = mcts.stochastic_muzero_policy(*args, num_expansion_buckets=4)
        return one, four

    one, four = run(root, jax.random.PRNGKey(0))
    np.testing.assert_array_equal(one.visit_counts, four.visit_counts)
    np.testing.assert_allclose(one.value, four.value, rtol=1e-6)
    np.testing.assert_array_equal(four.call_histogram["sizes"], [0, 2, 4, 6, 8])
    hist = np.asarray(four.call_histogram["decision"]) + np.asarray(four.call_histogram["chance"])
    assert hist.sum() == 2 * 16
    assert hist[1:4].sum() > 0  # some calls ran on a sub-batch
    assert int(one.num_decision_calls) == int(four.num_decision_calls)


def test_to_action_space_scatters_root_slots_back_to_their_actions():
    rng = np.random.default_rng(3)
    num_actions, slots = 50, 12
    root_action = np.stack([rng.choice(num_actions, slots, replace=False) for _ in range(4)])
    values = rng.normal(size=(4, slots)).astype(np.float32)
    out = tree_lib.to_action_space(
        jnp.asarray(root_action, jnp.int32), jnp.asarray(values), num_actions
    )
    expected = np.zeros((4, num_actions), np.float32)
    for b in range(4):
        expected[b, root_action[b]] = values[b]
    np.testing.assert_array_equal(np.asarray(out), expected)
