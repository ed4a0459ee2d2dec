"""Like-for-like comparison with mctx 0.0.5 on small random tabular models.

Settings that make the two searches the same algorithm:

* ``dirichlet_fraction=0`` in both (no root noise);
* the same qtransform: mctx's ``qtransform_by_parent_and_siblings`` (mctx's
  default) or ``qtransform_by_min_max`` with fixed bounds; the mctx functions
  are passed to both libraries (actors.mcts maps them to its equivalents);
* ``top_k >= A`` and ``root_slots >= A`` (no truncation) and no ``max_depth``
  (mctx re-evaluates a node at max depth, actors.mcts backs up its value);
* neutral chance mode (mctx's chance rule is ``argmax p_k / (N_k + 1)``).

mctx breaks exact ties at decision nodes with 1e-7 random noise and actors.mcts
by the lowest index; with continuous random priors ties do not happen, so the
visit counts are expected to match exactly. A difference of a single visit
per root is tolerated in case of floating-point near-ties.
"""

import functools

import jax
import jax.numpy as jnp
import mctx
import numpy as np
import pytest

from actors import mcts
from tests.actors import toy_models

QTRANSFORMS = {
    "parent_and_siblings": mctx.qtransform_by_parent_and_siblings,
    "min_max": functools.partial(mctx.qtransform_by_min_max, min_value=-2.0, max_value=2.0),
}
NUM_SIMULATIONS = 48


def _assert_same_visits(ours, theirs):
    ours, theirs = np.asarray(ours), np.asarray(theirs)
    assert ours.shape == theirs.shape
    assert ours.sum() == theirs.sum()
    assert np.abs(ours - theirs).sum(-1).max() <= 2, (ours, theirs)


@pytest.mark.parametrize("qname", sorted(QTRANSFORMS))
def test_stochastic_visit_counts_match_mctx(qname):
    qtransform = QTRANSFORMS[qname]
    model = toy_models.random_stochastic_model(seed=3, num_states=7, num_actions=4, num_chance=3)
    root = model.root(jnp.array([0, 1, 2, 3, 4, 5], jnp.int32))
    invalid = jnp.zeros((6, 4), bool).at[1, 2].set(True).at[4, 0].set(True)
    kwargs = dict(dirichlet_fraction=0.0, qtransform=qtransform)
    args = (model.decision_fn, model.chance_fn, NUM_SIMULATIONS)

    @jax.jit
    def both(root, key):
        ours = mcts.stochastic_muzero_policy(None, key, root, *args, invalid, **kwargs)
        theirs = mctx.stochastic_muzero_policy(None, key, root, *args, invalid, **kwargs)
        return ours, theirs.search_tree.summary()

    ours, theirs = both(root, jax.random.PRNGKey(0))
    _assert_same_visits(ours.visit_counts, theirs.visit_counts)
    np.testing.assert_allclose(ours.value, theirs.value, atol=1e-4)
    np.testing.assert_allclose(ours.qvalues, theirs.qvalues, atol=1e-4)


def test_muzero_visit_counts_match_mctx_single_and_two_player():
    rng = np.random.default_rng(0)
    s, a = 8, 3
    game = toy_models.TabularGame(
        action_logits=rng.normal(size=(s, a)).astype(np.float32),
        value=rng.uniform(-1, 1, s).astype(np.float32),
        next_state=rng.integers(0, s, (s, a)),
        reward=rng.uniform(-0.5, 0.5, (s, a)).astype(np.float32),
    )
    root = game.root(jnp.arange(4, dtype=jnp.int32))

    def mctx_two_player_fn(params, key, action, state):
        out, nxt = game.recurrent_fn(params, key, action, state)
        return out.replace(discount=-out.discount), nxt  # mctx's convention for two players

    @jax.jit
    def run(root, key):
        kw = dict(dirichlet_fraction=0.0, qtransform=mctx.qtransform_by_parent_and_siblings)
        one = mcts.muzero_policy(None, key, root, game.recurrent_fn, NUM_SIMULATIONS, **kw)
        one_ref = mctx.muzero_policy(None, key, root, game.recurrent_fn, NUM_SIMULATIONS, **kw)
        two = mcts.muzero_policy(
            None, key, root, game.recurrent_fn, NUM_SIMULATIONS, two_player=True, **kw
        )
        two_ref = mctx.muzero_policy(None, key, root, mctx_two_player_fn, NUM_SIMULATIONS, **kw)
        return one, one_ref.search_tree.summary(), two, two_ref.search_tree.summary()

    one, one_ref, two, two_ref = run(root, jax.random.PRNGKey(1))
    _assert_same_visits(one.visit_counts, one_ref.visit_counts)
    _assert_same_visits(two.visit_counts, two_ref.visit_counts)
    np.testing.assert_allclose(two.value, two_ref.value, atol=1e-4)
    np.testing.assert_allclose(two.qvalues, two_ref.qvalues, atol=1e-4)


def test_accepts_mctx_output_structures():
    """Recurrent fns returning mctx's dataclasses work unchanged."""
    model = toy_models.random_stochastic_model(seed=1)

    def dec(params, key, action, state):
        out, after = model.decision_fn(params, key, action, state)
        return mctx.DecisionRecurrentFnOutput(**dict(out.items())), after

    def cha(params, key, code, after):
        out, state = model.chance_fn(params, key, code, after)
        return mctx.ChanceRecurrentFnOutput(**dict(out.items())), state

    r = model.root(jnp.zeros(2, jnp.int32))
    root = mctx.RootFnOutput(prior_logits=r.prior_logits, value=r.value, embedding=r.embedding)
    out = jax.jit(lambda root, key: mcts.stochastic_muzero_policy(None, key, root, dec, cha, 16))(
        root, jax.random.PRNGKey(0)
    )
    assert out.visit_counts.shape == (2, model.num_actions)
    assert float(out.visit_counts.sum()) == 32.0
