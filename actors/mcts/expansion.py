"""Calling the model on the leaves of one simulation and turning its output into a node.

A new node is described by :class:`NewNode` (all ``[B, ...]``): its child slots
(prior probabilities and the action / code of each slot, ``W`` wide), its
network value, and the reward / discount of the edge that leads to it.

Each recurrent function is called at most once per simulation, on the whole
batch, and only when at least one root in the batch needs it
(:func:`actors.mcts.primitives.cond_update`): with ``B = 1`` every simulation costs
exactly one network call, where mctx always evaluates both functions.
"""

from __future__ import annotations

from typing import Any

import chex
import jax
import jax.numpy as jnp

from actors.mcts import primitives


@chex.dataclass(frozen=True)
class NewNode:
    """prior ``[B, W]``, action ``[B, W]`` int32 (-1 = empty slot), value / reward /
    discount ``[B]``, embedding ``[B, ...]``."""

    prior: chex.Array
    action: chex.Array
    value: chex.Array
    reward: chex.Array
    discount: chex.Array
    embedding: Any


def slots_from_logits(logits, num_slots: int, top_k: int):
    """Child slots of a node from its logits.

    Args:
      logits: ``[B, M]`` logits over ``M`` actions (or codes).
      num_slots: ``W >= min(top_k, M)``, the slot width of the tree.
      top_k: keep only the ``top_k`` highest-logit entries (if ``top_k < M``);
        their prior is the softmax over all ``M`` entries (not renormalised), both
        from one :func:`actors.mcts.primitives.top_k_logsumexp`.

    Returns:
      ``(prior [B, W], action [B, W] int32)``; unused slots have prior 0 and
      action -1. Without truncation slot ``i`` holds entry ``i``. An entry with
      logit ``-inf`` gets an empty slot (action -1: never selected), so a model
      can expose fewer than ``M`` entries (e.g. a single-action pass-through node).
    """
    batch, m = logits.shape
    if top_k < m:
        top_logits, action, lse = primitives.top_k_logsumexp(logits, top_k)
        prior = jnp.exp(top_logits - lse[:, None])
    else:
        prior = jax.nn.softmax(logits, axis=-1)
        action = jnp.broadcast_to(jnp.arange(m, dtype=jnp.int32), (batch, m))
        top_logits = logits
    action = jnp.where(jnp.isneginf(top_logits), -1, action)
    pad = num_slots - prior.shape[-1]
    if pad:
        prior = jnp.pad(prior, ((0, 0), (0, pad)))
        action = jnp.pad(action, ((0, 0), (0, pad)), constant_values=-1)
    return prior, action


def decision_edge_to_chance(decision_fn, params, key, action, embedding, num_slots):
    """Stochastic MuZero: (state, action) -> afterstate (a chance node)."""
    out, after = decision_fn(params, key, action, embedding)
    m = out.chance_logits.shape[-1]
    prior, slot_action = slots_from_logits(out.chance_logits, num_slots, m)
    value = out.afterstate_value
    return NewNode(
        prior=prior.astype(value.dtype),
        action=slot_action,
        value=value,
        reward=jnp.zeros_like(value),
        discount=jnp.ones_like(value),
        embedding=after,
    )


def _decision_node(prior_logits, out, state, num_slots, top_k) -> NewNode:
    """A decision node from a recurrent output with prior logits, value, reward, discount."""
    prior, slot_action = slots_from_logits(prior_logits, num_slots, top_k)
    return NewNode(
        prior=prior.astype(out.value.dtype),
        action=slot_action,
        value=out.value,
        reward=out.reward,
        discount=out.discount,
        embedding=state,
    )


def chance_edge_to_decision(chance_fn, params, key, code, embedding, num_slots, top_k):
    """Stochastic MuZero: (afterstate, code) -> state (a decision node)."""
    out, state = chance_fn(params, key, code, embedding)
    return _decision_node(out.action_logits, out, state, num_slots, top_k)


def decision_edge_to_decision(recurrent_fn, params, key, action, embedding, num_slots, top_k):
    """MuZero: (state, action) -> state."""
    out, state = recurrent_fn(params, key, action, embedding)
    return _decision_node(out.prior_logits, out, state, num_slots, top_k)


def bucket_sizes(batch: int, num_buckets: int) -> tuple[int, ...]:
    """Sub-batch sizes ``ceil(i * B / num_buckets)``, ``i = 1 .. num_buckets`` (deduplicated)."""
    num_buckets = max(1, min(num_buckets, batch))
    return tuple(sorted({-(-i * batch // num_buckets) for i in range(1, num_buckets + 1)}))


def _row_spec(buffer):
    """ShapeDtypeStructs of one node's rows ``[B, ...]`` of a ``[B, N, ...]`` buffer pytree."""
    return jax.tree_util.tree_map(
        lambda x: jax.ShapeDtypeStruct((x.shape[0],) + tuple(x.shape[2:]), x.dtype), buffer
    )


def expand(needed, fn, params, key, action, parent, source, out_rows, num_buckets: int = 1):
    """Evaluates ``fn`` for the roots that need it, reading its input embeddings
    straight from the tree.

    Args:
      needed: ``[B]`` bool, roots whose leaf needs this function.
      fn: ``(params, key, action [M], embedding [M, ...]) -> NewNode`` for any ``M``.
      params, key: forwarded.
      action: ``[B]`` int32, the edge to expand.
      parent: ``[B]`` int32, the node whose embedding is ``fn``'s input.
      source: ``[B, N, ...]`` embedding buffer pytree holding row ``[b, parent[b]]``.
      out_rows: ``[B, ...]`` pytree of ``fn``'s output embedding structure; row
        ``b`` is overwritten with root ``b``'s new embedding where ``needed``
        and kept elsewhere.
      num_buckets: with 1, ``fn`` runs on the whole batch whenever any root
        needs it. With ``k > 1`` the needing roots are gathered into the smallest
        sub-batch of size ``ceil(i * B / k)`` that holds them, so the network
        cost follows the number of roots that need the call (each size is
        compiled once; :func:`actors.mcts.primitives.switch_update` picks one
        at run time).

    Returns:
      ``(NewNode, branch, out_rows)``: the node fields other than the embedding
      (``embedding=None``) with a leading ``[B]`` axis (rows of roots that did
      not need the call hold zeros or other roots' values and must be ignored);
      ``branch`` ``[]`` int32, the index into ``(0,) + bucket_sizes(B,
      num_buckets)`` of the batch size evaluated; and ``out_rows`` updated.
      Inputs are gathered from ``source`` by (root, parent) for the sub-batch
      only; outputs come back to ``[B]`` rows by one gather and are selected
      into ``out_rows`` where ``needed``.
    """
    batch = needed.shape[0]
    spec = jax.eval_shape(fn, params, key, action, _row_spec(source))
    fields = jax.tree_util.tree_map(
        lambda s: jnp.zeros(s.shape, s.dtype), spec.replace(embedding=None)
    )

    def _call(rows, size, carry, params, key, action, parent, needed, source, position):
        """``fn`` on roots ``rows`` (``[size]``); outputs back to ``[B]`` rows by gathering at
        ``position``."""
        inputs = jax.tree_util.tree_map(lambda x: x[rows, parent[rows]], source)
        out = fn(params, key, action[rows], inputs)
        if position is not None:
            back = jnp.minimum(position, size - 1)  # rows beyond the sub-batch: ignored
            out = jax.tree_util.tree_map(lambda y: y[back], out)

        def _keep_or_write(buf, y):
            mask = needed.reshape((-1,) + (1,) * (buf.ndim - 1))
            return jnp.where(mask, y.astype(buf.dtype), buf)

        written = jax.tree_util.tree_map(_keep_or_write, carry[1], out.embedding)
        return out.replace(embedding=None), written

    operands = (params, key, action, parent, needed, source)
    sizes = bucket_sizes(batch, num_buckets)
    if len(sizes) == 1:
        every = jnp.arange(batch)
        run = lambda c, *ops: _call(every, batch, c, *ops, None)  # noqa: E731
        out, out_rows = primitives.cond_update(jnp.any(needed), run, (fields, out_rows), operands)
        return out, jnp.any(needed).astype(jnp.int32), out_rows
    count = jnp.sum(needed.astype(jnp.int32))
    # A stable partition, roots that need the call first: ``position[b]`` is root
    # ``b``'s place in it (outputs come back by gathering at ``position``) and
    # ``order`` its inverse (``jnp.argsort(~needed, stable=True)``, without a sort).
    position = jnp.where(
        needed,
        jnp.cumsum(needed.astype(jnp.int32)) - 1,
        count + jnp.cumsum((~needed).astype(jnp.int32)) - 1,
    )
    every = jnp.arange(batch, dtype=jnp.int32)
    order = jnp.zeros((batch,), jnp.int32).at[position].set(every, unique_indices=True)

    def _sub_batch(size):
        def run(carry, *ops):
            *ops, order, position = ops
            return _call(order[:size], size, carry, *ops, position)

        return run

    def _nothing(carry, *_):
        return carry

    branch = jnp.where(count == 0, 0, 1 + jnp.searchsorted(jnp.asarray(sizes), count))
    out, out_rows = primitives.switch_update(
        branch,
        [_nothing] + [_sub_batch(m) for m in sizes],
        (fields, out_rows),
        operands + (order, position),
    )
    return out, branch, out_rows


def merge(pick_first, a, b):
    """Per-root select between two pytrees with a leading ``[B]`` axis."""

    def _where(x, y):
        mask = pick_first.reshape((-1,) + (1,) * (x.ndim - 1))
        return jnp.where(mask, x, y)

    return jax.tree_util.tree_map(_where, a, b)
