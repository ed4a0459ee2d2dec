"""Compact, fixed-size search tree for a batch of roots.

Unlike mctx (dense ``[B, N, A + C]`` children arrays), per-edge statistics are
not stored: every node has exactly one parent, so the visit count, value,
reward and discount of an edge live on the child node (``[B, N]`` arrays).
Children are stored in ``W`` slots per node (``W = max(top_k, C)``): an interior
decision node keeps its ``top_k`` highest-prior actions, a chance node its ``C``
codes. The root keeps ``R`` slots (legal moves, highest prior first) with an
index map back to the full action space. Only one embedding is stored per node
(the state of a decision node or the afterstate of a chance node; two buffers
only when their structures differ).

Shapes: ``B`` roots, ``N = num_simulations + 1`` nodes, ``W`` child slots,
``R`` root slots, ``A`` actions. Node 0 is the root; node ``i`` is created by
simulation ``i``. Empty child slots have ``children_index == -1`` and, if the
slot holds no action at all, ``children_action == -1`` and prior 0.
"""

from __future__ import annotations

from typing import Any

import chex
import jax
import jax.numpy as jnp
import numpy as np

from actors.mcts import base

UNVISITED = -1
NO_PARENT = -1
ROOT_INDEX = 0


@chex.dataclass(frozen=True)
class Tree:
    """State of a batch of search trees (see the module docstring for shapes).

    node_visits ``[B, N]`` int32, raw_values / node_values ``[B, N]`` (network
    value, running mean of backed-up values), parents / action_from_parent
    ``[B, N]`` int32, rewards / discounts ``[B, N]`` (edge into the node),
    is_chance / is_terminal ``[B, N]`` bool, last_code / code_run ``[B, N]``
    int32 (VQPure bookkeeping: code of the last chance step on the path and how
    many consecutive times it was taken), children_index / children_action
    ``[B, N, W]`` int32, children_prior ``[B, N, W]`` probabilities,
    root_children_index / root_action ``[B, R]`` int32, root_prior ``[B, R]``,
    root_slot_invalid ``[B, R]`` bool, root_invalid_actions ``[B, A]`` bool,
    embeddings ``[B, N, ...]`` (decision-node states, or all nodes when shared),
    afterstate_embeddings ``[B, N, ...]`` or None, min_value / max_value ``[B]``.
    """

    node_visits: chex.Array
    raw_values: chex.Array
    node_values: chex.Array
    parents: chex.Array
    action_from_parent: chex.Array
    rewards: chex.Array
    discounts: chex.Array
    is_chance: chex.Array
    is_terminal: chex.Array
    last_code: chex.Array
    code_run: chex.Array
    children_index: chex.Array
    children_action: chex.Array
    children_prior: chex.Array
    root_children_index: chex.Array
    root_action: chex.Array
    root_prior: chex.Array
    root_slot_invalid: chex.Array
    root_invalid_actions: chex.Array
    embeddings: Any
    afterstate_embeddings: Any
    min_value: chex.Array
    max_value: chex.Array

    @property
    def num_actions(self) -> int:
        return self.root_invalid_actions.shape[-1]

    @property
    def num_simulations(self) -> int:
        return self.node_visits.shape[-1] - 1

    def root_child_stats(self, value_sign: float = 1.0):
        """Returns ``(visits [B, R], qvalues [B, R])`` of the root slots."""
        visited = self.root_children_index >= 0
        idx = jnp.maximum(self.root_children_index, 0)
        take = lambda x: jnp.take_along_axis(x, idx, axis=1)  # noqa: E731
        visits = jnp.where(visited, take(self.node_visits), 0)
        q = take(self.rewards) + take(self.discounts) * value_sign * take(self.node_values)
        return visits, jnp.where(visited, q, 0.0)

    def summary(self, value_sign: float = 1.0) -> base.SearchSummary:
        """Root statistics scattered back to the full action space ``[B, A]``."""
        batch, num_actions = self.root_invalid_actions.shape
        visits, q = self.root_child_stats(value_sign)
        dtype = self.node_values.dtype
        visits = jnp.where(self.root_slot_invalid, 0, visits).astype(dtype)
        q = jnp.where(self.root_slot_invalid, 0.0, q)
        if self.root_action.shape[1] == num_actions:  # identity map (see compact_root)
            counts, qvalues = visits, q
        else:
            counts = to_action_space(self.root_action, visits, num_actions)
            qvalues = to_action_space(self.root_action, q, num_actions)
        total = jnp.sum(counts, axis=-1, keepdims=True)
        probs = jnp.where(total > 0, counts / jnp.maximum(total, 1), 1.0 / num_actions)
        return base.SearchSummary(
            visit_counts=counts,
            visit_probs=probs,
            value=self.node_values[:, ROOT_INDEX],
            qvalues=qvalues,
        )


def to_action_space(root_action, slot_values, num_actions: int):
    """Root-slot values back to the full action space: ``out[b, root_action[b, r]] =
    slot_values[b, r]``, zero for actions without a slot.

    One scatter (faster than an inverse map by sort and binary search; BENCHMARKS.md).

    Args:
      root_action: ``[B, R]`` int32, distinct actions per row (``compact_root``).
      slot_values: ``[B, R]``.
      num_actions: ``A``.

    Returns:
      ``[B, A]`` of ``slot_values``' dtype.
    """
    batch = root_action.shape[0]
    rows = jnp.arange(batch)[:, None]
    out = jnp.zeros((batch, num_actions), slot_values.dtype)
    return out.at[rows, root_action].set(slot_values, unique_indices=True)


def same_structure(a, b) -> bool:
    """Whether two pytrees of ShapeDtypeStructs / arrays have the same structure, shapes, dtypes."""
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    return ta == tb and all(
        x.shape == y.shape and x.dtype == y.dtype for x, y in zip(la, lb, strict=True)
    )


def compact_root(prior_probs, invalid_actions, root_slots: int):
    """Keeps the ``R = min(root_slots, A)`` legal actions with the highest prior.

    Args:
      prior_probs: ``[B, A]`` root prior (already masked and renormalised).
      invalid_actions: ``[B, A]`` bool, True for illegal actions.
      root_slots: maximum number of root slots.

    Returns:
      ``(action [B, R] int32, prior [B, R], slot_invalid [B, R] bool)``. When
      ``R == A`` the identity map is used, so slot order is action order (the
      same tie-breaking as mctx).
    """
    batch, num_actions = prior_probs.shape
    if root_slots >= num_actions:
        action = jnp.broadcast_to(jnp.arange(num_actions, dtype=jnp.int32), (batch, num_actions))
        return action, prior_probs, invalid_actions
    key = jnp.where(invalid_actions, -1.0, prior_probs)
    _, action = jax.lax.top_k(key, root_slots)
    action = action.astype(jnp.int32)
    prior = jnp.take_along_axis(prior_probs, action, axis=1)
    slot_invalid = jnp.take_along_axis(invalid_actions, action, axis=1)
    return action, jnp.where(slot_invalid, 0.0, prior), slot_invalid


def init_tree(
    root: base.RootFnOutput,
    root_prior_probs: chex.Array,
    invalid_actions: chex.Array,
    afterstate_embedding_spec: Any,
    num_simulations: int,
    num_slots: int,
    config: base.SearchConfig,
) -> Tree:
    """Allocates the tree and fills in the root.

    Args:
      root: root output; ``root.embedding`` is ``[B, ...]``.
      root_prior_probs: ``[B, A]`` masked (and possibly noised) prior.
      invalid_actions: ``[B, A]`` bool.
      afterstate_embedding_spec: ``[B, ...]`` ShapeDtypeStruct pytree of the
        afterstate embedding, or None when it shares the state's buffer.
      num_simulations: number of simulations (``N - 1``).
      num_slots: ``W``, child slots per non-root node.
      config: search settings.
    """
    batch = root.value.shape[0]
    n = num_simulations + 1
    dtype = root.value.dtype
    action, prior, slot_invalid = compact_root(root_prior_probs, invalid_actions, config.root_slots)

    def _nodes(x):
        return jnp.zeros((batch, n) + tuple(x.shape[1:]), x.dtype)

    embeddings = jax.tree_util.tree_map(
        lambda x: _nodes(x).at[:, ROOT_INDEX].set(x), root.embedding
    )
    after = afterstate_embedding_spec
    after = None if after is None else jax.tree_util.tree_map(_nodes, after)

    zeros_f = jnp.zeros((batch, n), dtype)
    return Tree(
        node_visits=jnp.zeros((batch, n), jnp.int32).at[:, ROOT_INDEX].set(1),
        raw_values=zeros_f.at[:, ROOT_INDEX].set(root.value),
        node_values=zeros_f.at[:, ROOT_INDEX].set(root.value),
        parents=jnp.full((batch, n), NO_PARENT, jnp.int32),
        action_from_parent=jnp.full((batch, n), NO_PARENT, jnp.int32),
        rewards=zeros_f,
        discounts=jnp.ones((batch, n), dtype),
        is_chance=jnp.zeros((batch, n), bool),
        is_terminal=jnp.zeros((batch, n), bool),
        last_code=jnp.full((batch, n), -1, jnp.int32),
        code_run=jnp.zeros((batch, n), jnp.int32),
        children_index=jnp.full((batch, n, num_slots), UNVISITED, jnp.int32),
        children_action=jnp.full((batch, n, num_slots), -1, jnp.int32),
        children_prior=jnp.zeros((batch, n, num_slots), dtype),
        root_children_index=jnp.full(action.shape, UNVISITED, jnp.int32),
        root_action=action,
        root_prior=prior.astype(dtype),
        root_slot_invalid=slot_invalid,
        root_invalid_actions=invalid_actions,
        embeddings=embeddings,
        afterstate_embeddings=after,
        min_value=jnp.full((batch,), jnp.inf, dtype),
        max_value=jnp.full((batch,), -jnp.inf, dtype),
    )


def nbytes(tree_like) -> int:
    """Total bytes of a pytree of arrays or ShapeDtypeStructs."""
    return int(
        sum(
            np.prod(x.shape, dtype=np.int64) * np.dtype(x.dtype).itemsize
            for x in jax.tree_util.tree_leaves(tree_like)
        )
    )
