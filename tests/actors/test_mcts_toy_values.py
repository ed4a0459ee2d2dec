"""Search values converge to the hand-computed values of a one-step chance model.

Model (``toy_models.one_step_chance_model``): the root picks action a, then code
k ~ P[a] leads to an absorbing state whose value (and every value below it) is
V[a, k]. Hand-computed per action:

    a0: P = (0.2, 0.4, 0.4),   V = (1.0, -1.0, -1.0)  E = 0.2 - 0.4 - 0.4   = -0.60, min -1.0, max 1.0
    a1: P = (0.5, 0.25, 0.25), V = (0.0, 0.6, 0.6)    E = 0 + 0.15 + 0.15  =  0.30, min  0.0, max 0.6
    a2: P = (0.45, 0.45, 0.1), V = (0.7, 0.7, -0.2)   E = 0.315 + 0.315 - 0.02 = 0.61, min -0.2, max 0.7

neutral (expectimax): a2, 0.61; adversarial (max-min): a1, 0.0; cooperative
(max-max): a0, 1.0.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from actors import mcts
from tests.actors import toy_models

P = np.array([[0.2, 0.4, 0.4], [0.5, 0.25, 0.25], [0.45, 0.45, 0.1]])
V = np.array([[1.0, -1.0, -1.0], [0.0, 0.6, 0.6], [0.7, 0.7, -0.2]])
EXPECTED = {
    # mode: (best action, per-action value, tolerance on Q(best), tolerance on root value)
    "neutral": (2, np.array([-0.60, 0.30, 0.61]), 0.01, 0.07),
    "adversarial": (1, np.array([-1.0, 0.0, -0.2]), 0.06, 0.06),
    "cooperative": (0, np.array([1.0, 0.6, 0.7]), 0.08, 0.15),
}
NUM_SIMULATIONS = 1000


def _search(mode, max_depth):
    model = toy_models.one_step_chance_model(P, V)
    root = model.root(jnp.zeros(1, jnp.int32))

    @jax.jit
    def run(root, key):
        return mcts.stochastic_muzero_policy(
            None,
            key,
            root,
            model.decision_fn,
            model.chance_fn,
            NUM_SIMULATIONS,
            max_depth=max_depth,
            dirichlet_fraction=0.0,
            chance_mode=mode,
        )

    return run(root, jax.random.PRNGKey(0))


@pytest.fixture(scope="module")
def outputs():
    return {
        "neutral": _search("neutral", 6),
        "adversarial": _search("adversarial", 4),
        "cooperative": _search("cooperative", 4),
    }


def test_expected_values_are_hand_computed():
    np.testing.assert_allclose((P * V).sum(1), EXPECTED["neutral"][1], atol=1e-9)
    np.testing.assert_allclose(V.min(1), EXPECTED["adversarial"][1])
    np.testing.assert_allclose(V.max(1), EXPECTED["cooperative"][1])


@pytest.mark.parametrize("mode", ["neutral", "adversarial", "cooperative"])
def test_root_converges_to_mode_value(outputs, mode):
    out = outputs[mode]
    best, values, q_tol, v_tol = EXPECTED[mode]
    visits = np.asarray(out.visit_counts[0])
    assert visits.sum() == NUM_SIMULATIONS
    assert int(np.argmax(visits)) == best
    assert visits[best] > 0.7 * NUM_SIMULATIONS
    q = np.asarray(out.qvalues[0])
    assert abs(q[best] - values[best]) < q_tol
    assert abs(float(out.value[0]) - values.max()) < v_tol
    np.testing.assert_allclose(out.action_weights.sum(-1), 1.0, rtol=1e-6)


def test_neutral_q_values_are_expectations(outputs):
    """Quasi-random chance selection gives every action its expected value (bias ~ 1/N(a))."""
    out = outputs["neutral"]
    visits = np.asarray(out.visit_counts[0])
    q = np.asarray(out.qvalues[0])
    for a in range(3):
        # the afterstate's own network value (0) is one of the 1 + N(a) samples of the mean
        assert abs(q[a] - EXPECTED["neutral"][1][a]) < 1.0 / visits[a] + 0.02


def test_neutral_chance_visits_follow_prior(outputs):
    tree = outputs["neutral"].search_tree
    for a in range(3):
        chance_node = int(tree.root_children_index[0, a])
        assert bool(tree.is_chance[0, chance_node])
        kids = np.asarray(tree.children_index[0, chance_node, :3])
        assert (kids > 0).all()
        counts = np.asarray(tree.node_visits[0, kids])
        # the chance node's own expansion is one visit: its children got the rest
        assert counts.sum() == int(tree.node_visits[0, chance_node]) - 1
        assert np.abs(counts - P[a] * counts.sum()).max() <= 1.0


def test_adversarial_and_cooperative_visit_worst_and_best_code(outputs):
    for mode, pick in (("adversarial", np.argmin), ("cooperative", np.argmax)):
        tree = outputs[mode].search_tree
        best = EXPECTED[mode][0]
        chance_node = int(tree.root_children_index[0, best])
        kids = np.asarray(tree.children_index[0, chance_node, :3])
        counts = np.asarray(tree.node_visits[0, np.maximum(kids, 0)]) * (kids > 0)
        assert int(np.argmax(counts)) == int(pick(V[best]))
