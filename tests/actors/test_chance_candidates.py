"""Chance candidates (top-C joint codes) and VQPure tree semantics of ModelBundle searches."""

from __future__ import annotations

import itertools

import chess
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from actors import mcts
from actors.agents import make_agent
from actors.agents.learned import MCTSAgent
from actors.agents.model_bundle import ModelBundle
from actors.agents.random_agent import RandomAgent
from configs import transition as transition_configs
from envs.chess import actions as chess_actions
from envs.chess import observation as chess_obs
from evaluators.match import play_game
from learners.transition.learner import TransitionLearner
from networks.transition_model import TransitionModelSpec, top_joint_codes
from tests.actors.test_learned_agents import tiny_checkpoint
from tests.learners.test_transition import tiny_config


def _brute_force_top(logp_joint: np.ndarray, c: int):
    """Top-c joint indices and renormalised log-probs of [B, K**M] by full sort."""
    order = np.argsort(-logp_joint, axis=-1, kind="stable")[:, :c]
    top = np.take_along_axis(logp_joint, order, axis=-1)
    top = top - np.log(np.exp(top).sum(-1, keepdims=True))
    return order, top


@pytest.mark.parametrize("k,m,c", [(5, 3, 7), (5, 3, 125), (3, 2, 20), (4, 1, 2)])
def test_top_joint_codes_factorised_equal_brute_force(k, m, c):
    spec = TransitionModelSpec(num_codebooks=m, codebook_size=k)
    logits = np.asarray(jax.random.normal(jax.random.PRNGKey(k + m + c), (3, m, k)) * 2)
    logp, codes = top_joint_codes(jnp.asarray(logits), spec, c)
    # Brute force in numpy: every combination, its summed per-codebook log-softmax.
    per = logits - np.log(np.exp(logits).sum(-1, keepdims=True))  # [B, M, K]
    combos = np.array(list(itertools.product(range(k), repeat=m)))  # codebook 0 first
    joint = sum(per[:, j, combos[:, j]] for j in range(m))  # [B, K**M]
    order, expected = _brute_force_top(joint, c)
    assert codes.shape == (3, min(c, k**m), m) and codes.dtype == jnp.int32
    np.testing.assert_array_equal(np.asarray(codes), combos[order])
    np.testing.assert_allclose(np.asarray(logp), expected, atol=1e-5)
    np.testing.assert_allclose(np.exp(np.asarray(logp)).sum(-1), 1.0, atol=1e-5)


def test_top_joint_codes_joint_head_equal_brute_force():
    k, m, c = 5, 3, 7
    spec = TransitionModelSpec(num_codebooks=m, codebook_size=k, code_head="joint")
    logits = np.asarray(jax.random.normal(jax.random.PRNGKey(3), (2, k**m)) * 2)
    logp, codes = top_joint_codes(jnp.asarray(logits), spec, c)
    joint = logits - np.log(np.exp(logits).sum(-1, keepdims=True))
    order, expected = _brute_force_top(joint, c)
    combos = np.array(list(itertools.product(range(k), repeat=m)))  # joint index order
    np.testing.assert_array_equal(np.asarray(codes), combos[order])
    np.testing.assert_allclose(np.asarray(logp), expected, atol=1e-5)


def _bundle(path: str, k: int = 4, m: int | None = None, seed: int = 0) -> ModelBundle:
    """A tiny model of ``path`` with random parameters (no training)."""
    config = tiny_config(path, m=2)
    config.model.update(hidden=8, head_hidden=8, codebook_size=k)
    if m is not None:
        config.model.num_codebooks = m
    config.seed = seed
    learner = TransitionLearner(config)
    return ModelBundle(learner, learner.init(learner.dummy_batch()).params, 0, "random")


BOARDS = [chess.Board(), chess.Board("4k3/8/8/8/8/8/4P3/4K3 w - - 0 1")]


def _legal(boards):
    legal = np.zeros((len(boards), chess_actions.NUM_ACTIONS), bool)
    for i, b in enumerate(boards):
        legal[i, chess_actions.legal_action_indices(b)] = True
    return legal


def test_hybrid_search_uses_c_wide_chance_nodes():
    bundle = _bundle("vq_hybrid", k=4, m=2)  # 16 joint codes
    agent = MCTSAgent(bundle, "x", simulations=12, top_k=2, chance_top_k=3)
    out = agent.search(BOARDS)
    tree = out.search_tree
    assert tree.children_prior.shape == (2, 13, 3)  # W = max(top_k, C) = 3, not 16
    assert tree.embeddings["codes"].shape == (2, 13, 3, 2)  # candidate table per node
    chance = np.asarray(tree.is_chance) & (np.asarray(tree.node_visits) > 0)
    acts = np.asarray(tree.children_action)
    assert chance.any()
    assert (acts[chance] == [0, 1, 2]).all()  # the 3 candidates, most probable first
    prior = np.asarray(tree.children_prior)[chance]
    np.testing.assert_allclose(prior.sum(-1), 1.0, atol=1e-5)  # renormalised
    assert (np.diff(prior, axis=-1) <= 1e-7).all()
    counts = np.asarray(out.visit_counts)
    assert (counts[~_legal(BOARDS)] == 0).all()
    assert _legal(BOARDS)[np.arange(2), counts.argmax(-1)].all()
    move = agent.select_moves(BOARDS)
    assert all(b.is_legal(mv) for b, mv in zip(BOARDS, move, strict=True))


def test_cpu_small_hybrid_tree_is_c_wide_not_4096():
    """Shapes only (jax.eval_shape): no 4096-wide [B, N, W] arrays at cpu_small size."""
    config = transition_configs.make("vq_hybrid", "cpu_small")
    learner = TransitionLearner(config)
    w = learner.dummy_batch()
    params = jax.eval_shape(
        lambda key: learner.network.init(
            key, w["observation"][:, 0], w["action"][:, 0], w["codes"][:, 0]
        ),
        jax.random.PRNGKey(0),
    )["params"]
    bundle = ModelBundle(learner, params, 0, "shapes")
    assert bundle.spec.num_chance_outcomes == 4096
    b, h = 4, config.model.hidden
    root = mcts.RootFnOutput(
        prior_logits=jax.ShapeDtypeStruct((b, chess_actions.NUM_ACTIONS), jnp.float32),
        value=jax.ShapeDtypeStruct((b,), jnp.float32),
        embedding=jax.ShapeDtypeStruct((b, 8, 8, h), jnp.float32),
    )
    invalid = jax.ShapeDtypeStruct((b, chess_actions.NUM_ACTIONS), bool)
    key = jax.random.PRNGKey(0)
    shapes = {}
    for c in (32, 0):
        agent = MCTSAgent(bundle, "x", simulations=10, chance_top_k=c)
        out = jax.eval_shape(agent._search, params, key, root, invalid)
        shapes[c] = (out.search_tree.children_prior.shape, mcts.nbytes(out.search_tree))
    assert shapes[32][0] == (b, 11, 32)
    assert shapes[0][0] == (b, 11, 4096)  # dense: the old behaviour
    assert shapes[32][1] < shapes[0][1] / 3


@pytest.mark.parametrize("mode", ["neutral", "adversarial"])
def test_all_candidates_equal_dense_search(mode):
    """C >= K**M: the candidate search visits exactly as the dense (all joint codes) one."""
    bundle = _bundle("vq_hybrid", k=3, m=2)  # 9 joint codes
    outs = {}
    for c in (0, 9, 50):
        agent = MCTSAgent(bundle, "x", simulations=30, chance_mode=mode, top_k=4, chance_top_k=c)
        outs[c] = agent.search(BOARDS)
    dense = np.asarray(outs[0].visit_counts)
    assert outs[0].search_tree.children_prior.shape[-1] == 9
    for c in (9, 50):
        assert outs[c].search_tree.children_prior.shape[-1] == 9  # C' = min(C, K**M)
        np.testing.assert_array_equal(np.asarray(outs[c].visit_counts), dense)
        np.testing.assert_allclose(
            np.asarray(outs[c].qvalues), np.asarray(outs[0].qvalues), atol=1e-5
        )


def _depths(parents: np.ndarray, used: np.ndarray) -> np.ndarray:
    depth = np.zeros(parents.shape, int)
    for b in range(parents.shape[0]):
        for n in range(1, parents.shape[1]):
            if used[b, n]:
                depth[b, n] = depth[b, parents[b, n]] + 1
    return depth


def test_vq_pure_tree_follows_the_pure_path():
    """Action only at the root; below it pass-through decision nodes (action 0, no g)."""
    bundle = _bundle("vq_pure", k=4)  # M = 4 codebooks: 256 joint codes
    assert bundle.spec.num_codebooks == 4
    agent = MCTSAgent(bundle, "x", simulations=40, top_k=4, chance_top_k=3)
    out = agent.search(BOARDS)
    tree = out.search_tree
    used = np.asarray(tree.node_visits) > 0
    parents = np.asarray(tree.parents)
    depth = _depths(parents, used)
    is_chance = np.asarray(tree.is_chance)
    assert depth.max() >= 4  # the search went below the first code step
    acts = np.asarray(tree.children_action)
    inner_dec = used & ~is_chance & (depth >= 2)
    assert inner_dec.any()
    assert (acts[inner_dec][:, 0] == 0).all()  # pass-through: the single action 0
    assert (acts[inner_dec][:, 1:] == -1).all()
    child_act = np.asarray(tree.action_from_parent)
    inner_chance = used & is_chance & (depth >= 3)
    assert inner_chance.any()
    assert (child_act[inner_chance] == 0).all()
    # Interior afterstate == its state (no action_step); the root's children differ.
    state = np.asarray(tree.embeddings["state"])
    for b, n in zip(*np.nonzero(inner_chance), strict=True):
        np.testing.assert_array_equal(state[b, n], state[b, parents[b, n]])
    for b, n in zip(*np.nonzero(used & (depth == 1)), strict=True):
        assert not np.array_equal(state[b, n], state[b, 0])
    assert (np.asarray(tree.embeddings["at_root"])[used] == (depth[used] == 0)).all()
    counts = np.asarray(out.visit_counts)
    assert (counts[~_legal(BOARDS)] == 0).all() and counts.sum() == pytest.approx(80, abs=2)


def test_vq_pure_code_repeat_rule_compares_codes():
    """One candidate per chance node and a constant code head: the same joint code
    repeats every step, so the branch ends after 3 code steps (repeat limit 3)."""
    bundle = _bundle("vq_pure", k=4)
    params = jax.tree_util.tree_map(lambda x: x, bundle.params)
    head = params["heads"]["code_out"]
    head["kernel"] = jnp.zeros_like(head["kernel"])
    head["bias"] = jnp.tile(jnp.array([5.0, 0.0, 1.0, 2.0]), 4)  # code 0 in every codebook
    bundle = ModelBundle(bundle.model, params, 0, "constant codes")
    fns = bundle.stochastic_fns(1, code_repeat_terminal=3)
    root = bundle.root(np.stack([chess_obs.encode_observation(BOARDS[0])]))
    root = root.replace(embedding=fns.root_embedding(root.embedding))
    sims = 12

    @jax.jit
    def run(params, root):
        return mcts.stochastic_muzero_policy(
            params,
            jax.random.PRNGKey(0),
            root,
            fns.decision_fn,
            fns.chance_fn,
            sims,
            dirichlet_fraction=0.0,
            root_slots=1,  # one root action: the tree is a chain, node n at depth n
        )

    tree = run(params, root).search_tree
    np.testing.assert_array_equal(np.asarray(tree.parents[0, 1:]), np.arange(sims))
    codes = np.asarray(tree.embeddings["last"][0])
    assert (codes[2::2] == 0).all()  # every code step took (0, 0, 0, 0)
    np.testing.assert_array_equal(np.asarray(tree.embeddings["run"][0, 2:7:2]), [1, 2, 3])
    raw = np.asarray(tree.raw_values[0])
    disc = np.asarray(tree.discounts[0])
    rew = np.asarray(tree.rewards[0])
    assert (raw[6:] == 0).all() and (raw[1:6] != 0).all()  # node 6: third code step
    np.testing.assert_array_equal(disc[:6], 1.0)
    assert (disc[6::2] == 0).all()  # the terminal state and every state below it
    assert rew[6] != 0 and (rew[7:] == 0).all()  # the terminal edge keeps its reward
    # Nothing below node 6 reaches the values above it: node 5 (the chance node
    # before the terminal state) averages its own value and r6 on every later visit.
    n5 = int(tree.node_visits[0, 5])
    np.testing.assert_allclose(
        float(tree.node_values[0, 5]), (raw[5] + (n5 - 1) * rew[6]) / n5, rtol=1e-5
    )


@pytest.fixture(scope="module")
def pure_ckpt(tmp_path_factory):
    return tiny_checkpoint(tmp_path_factory, "vq_pure")


def test_vq_pure_agent_plays_legal_moves(pure_ckpt):
    agent = make_agent(f"vq_pure,checkpoint={pure_ckpt},simulations=8,chance_top_k=4")
    assert agent.chance_top_k == 4 and agent.bundle.path == "vq_pure"
    rec = play_game(agent, RandomAgent(5), max_plies=6)
    assert rec.pgn.headers["Termination"] != "forfeit"
    board = rec.pgn.board()
    for move in rec.pgn.mainline_moves():
        assert board.is_legal(move)
        board.push(move)
    with pytest.raises(ValueError, match="chance_top_k"):
        make_agent(f"vq_pure,checkpoint={pure_ckpt},chance_top_k=-1")
