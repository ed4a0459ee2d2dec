"""Two-player sign handling reproduces minimax; VQPure code-repeat terminals."""

import jax
import jax.numpy as jnp
import numpy as np

from actors import mcts
from tests.actors import toy_models

# Root player's payoff of (own move a, opponent reply b). Hand-computed minimax:
# min over b per row = (-1, 0.2, -1)  ->  best move a = 1, value 0.2.
# (A greedy one-player search that ignores the opponent would pick a row with a
# +1 entry instead: max over b per row = (1, 0.9, 1).)
W = np.array([[1.0, -1.0, 0.5], [0.2, 0.9, 0.8], [-1.0, 1.0, 1.0]], np.float32)


def test_two_player_search_reproduces_minimax():
    game = toy_models.two_ply_game(W)

    @jax.jit
    def run(root, key):
        return mcts.muzero_policy(
            None, key, root, game.recurrent_fn, 600, two_player=True, dirichlet_fraction=0.0
        )

    out = run(game.root(jnp.zeros(1, jnp.int32)), jax.random.PRNGKey(0))
    visits = np.asarray(out.visit_counts[0])
    assert int(np.argmax(visits)) == 1
    assert visits[1] > 0.8 * visits.sum()
    q = np.asarray(out.qvalues[0])
    # Means converge slowly from above: PUCT keeps giving the opponent's worse
    # replies (0.9, 0.8) some visits, O(sqrt(N)).
    assert abs(q[1] - 0.2) < 0.1
    assert (q[[0, 2]] < 0.0).all()  # the opponent finds the -1 replies
    assert abs(float(out.value[0]) - 0.2) < 0.12
    # The opponent node: values are from the opponent's point of view (negated).
    tree = out.search_tree
    opp = int(tree.root_children_index[0, 1])
    assert abs(float(tree.node_values[0, opp]) + 0.2) < 0.1


def test_pure_code_repeat_makes_terminal_nodes():
    """With a single code every chance step repeats it: depth is bounded by the repeat limit."""
    rng = np.random.default_rng(0)
    s, a = 5, 3
    model = toy_models.TabularStochasticModel(
        action_logits=rng.normal(size=(s, a)).astype(np.float32),
        value=np.full(s, 0.5, np.float32),
        chance_logits=np.zeros((s, a, 1), np.float32),
        afterstate_value=np.full((s, a), 0.5, np.float32),
        next_state=rng.integers(0, s, (s, a, 1)),
        reward=np.full((s, a, 1), 0.1, np.float32),
    )
    repeat = 3

    @jax.jit
    def run(root, key):
        return mcts.stochastic_muzero_policy(
            None,
            key,
            root,
            model.decision_fn,
            model.chance_fn,
            200,
            pure_code_repeat_terminal=repeat,
            dirichlet_fraction=0.0,
            top_k=2,
        )

    out = run(model.root(jnp.zeros(2, jnp.int32)), jax.random.PRNGKey(0))
    tree = out.search_tree
    parents = np.asarray(tree.parents)
    used = np.asarray(tree.node_visits) > 0
    terminal = np.asarray(tree.is_terminal)
    run_len = np.asarray(tree.code_run)
    for b in range(2):
        depth = np.zeros(parents.shape[1], int)
        for n in range(1, parents.shape[1]):
            if used[b, n]:
                depth[n] = depth[parents[b, n]] + 1
        assert depth.max() == 2 * repeat  # (action, code) x repeat, then the branch ends
        assert (terminal[b] == (used[b] & (depth == 2 * repeat))).all()
        assert (
            run_len[b][used[b] & ~np.asarray(tree.is_chance[b])][1:]
            == depth[used[b] & ~np.asarray(tree.is_chance[b])][1:] // 2
        ).all()
        # terminal nodes have value 0 and no children; their edge keeps its reward
        assert (np.asarray(tree.node_values[b])[terminal[b]] == 0).all()
        assert (np.asarray(tree.children_index[b])[terminal[b]] == -1).all()
    # every backed-up return is 3 rewards of 0.1 at most, plus discounted values
    np.testing.assert_array_less(np.asarray(out.value), 0.8)
