"""Batched child selection at decision nodes (PUCT) and chance nodes.

All functions work on gathered rows of one node per root: ``[B, W]`` slots.

Decision nodes (MuZero, Appendix B)::

    argmax_a  Qn(s, a) + P(a|s) * sqrt(N(s)) / (1 + N(s, a)) * (c1 + log((N(s) + c2 + 1) / c2))

Chance nodes: ``argmax_k Qhat(s, k) + P(k|s) U(s, k)`` with ``Qhat = Qn``
(cooperative), ``-Qn`` (adversarial) or 0 (neutral). The neutral rule reduces to
the quasi-random rule ``argmax_k P(k|s) / (N(s, k) + 1)`` and is implemented as
exactly that (the rule mctx uses). Ties go to the lowest slot.
"""

from __future__ import annotations

import jax.numpy as jnp

from actors.mcts import base


def gather_rows(x, idx):
    """``x[b, idx[b, w]]`` for ``x`` ``[B, N]`` and ``idx`` ``[B, W]``."""
    return jnp.take_along_axis(x, idx, axis=1)


def child_stats(tree, children_index, value_sign: float):
    """Returns ``(visited [B, W] bool, visits [B, W] int32, q [B, W])`` of children."""
    visited = children_index >= 0
    idx = jnp.maximum(children_index, 0)
    visits = jnp.where(visited, gather_rows(tree.node_visits, idx), 0)
    q = gather_rows(tree.rewards, idx) + gather_rows(tree.discounts, idx) * value_sign * (
        gather_rows(tree.node_values, idx)
    )
    return visited, visits, jnp.where(visited, q, 0.0)


def exploration_bonus(prior, child_visits, node_visits, config: base.SearchConfig):
    """``P(a|s) U(s, a)`` of the PUCT rule; ``[B, W]``."""
    n = node_visits.astype(prior.dtype)[:, None]
    pb_c = config.pb_c_init + jnp.log((n + config.pb_c_base + 1.0) / config.pb_c_base)
    return jnp.sqrt(n) * pb_c * prior / (1.0 + child_visits.astype(prior.dtype))


def decision_scores(tree, node_index, children_index, prior, slot_invalid, config):
    """PUCT scores ``[B, W]`` of a decision node's slots; invalid slots are -inf.

    Args:
      tree: the batched tree.
      node_index: ``[B]`` the node each root selects from.
      children_index, prior: ``[B, W]`` the node's slots.
      slot_invalid: ``[B, W]`` bool, slots that must never be selected.
      config: search settings.
    """
    visited, visits, q = child_stats(tree, children_index, config.value_sign)
    parent_value = jnp.take_along_axis(tree.node_values, node_index[:, None], axis=1)[:, 0]
    parent_visits = jnp.take_along_axis(tree.node_visits, node_index[:, None], axis=1)[:, 0]
    qn = config.qtransform(q, visited, parent_value, tree.min_value, tree.max_value)
    score = qn + exploration_bonus(prior, visits, parent_visits, config)
    return jnp.where(slot_invalid, -jnp.inf, score)


def chance_scores(tree, node_index, children_index, prior, slot_invalid, config):
    """Chance-node scores ``[B, W]`` for ``config.chance_mode``; invalid slots -inf."""
    visited, visits, q = child_stats(tree, children_index, 1.0)
    if config.chance_mode == "neutral":
        score = prior / (visits.astype(prior.dtype) + 1.0)
    else:
        parent_value = jnp.take_along_axis(tree.node_values, node_index[:, None], axis=1)[:, 0]
        parent_visits = jnp.take_along_axis(tree.node_visits, node_index[:, None], axis=1)[:, 0]
        qn = config.qtransform(q, visited, parent_value, tree.min_value, tree.max_value)
        qhat = qn if config.chance_mode == "cooperative" else -qn
        score = qhat + exploration_bonus(prior, visits, parent_visits, config)
    return jnp.where(slot_invalid, -jnp.inf, score)


def masked_argmax(score):
    """``argmax`` over the last axis as int32 (lowest index wins ties; all ``-inf``
    gives 0).

    Written as a max and a min over indices, two plain reductions instead of
    ``jnp.argmax``'s variadic (value, index) one (BENCHMARKS.md). Scores must not be
    NaN (a NaN row gives the last slot, where ``jnp.argmax`` would give the NaN's).
    """
    width = score.shape[-1]
    best = jnp.max(score, axis=-1, keepdims=True)
    index = jnp.min(jnp.where(score == best, jnp.arange(width, dtype=jnp.int32), width), axis=-1)
    return jnp.minimum(index, width - 1)
