"""The batched search loop: traverse -> expand -> back up, once per simulation.

Everything is a fixed-size array and the whole search is one ``fori_loop``
(``loop_fn``), so a caller can ``jax.jit`` it and run it unchanged on CPU or an
accelerator. The ``B`` roots move in lock step: at traversal step ``d`` every
still-descending root sits at depth ``d``, so in a stochastic tree all of them
are at the same node type (decision nodes at even depth, chance nodes at odd
depth) and only that type's selection rule is evaluated.

Conventions match mctx where they matter for like-for-like comparisons: a new
node starts with one visit and its network value; simulation ``i`` creates node
``i``; ``N(s)`` counts the node's own expansion; values back up as running means
of ``r + discount * G`` (``G`` negated every ply when ``config.value_sign == -1``).
Differences: a path that stops on an existing node (``max_depth`` reached, or a
VQPure terminal node) backs up that node's current value instead of
re-evaluating it, and ties are broken by the lowest slot (no random noise).
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp

from actors.mcts import base, expansion, selection
from actors.mcts import tree as tree_lib


def _row(x, node_index):
    """``x[b, node_index[b]]`` for ``x`` ``[B, N, ...]``."""
    return x[jnp.arange(x.shape[0]), node_index]


def traverse(tree: tree_lib.Tree, config: base.SearchConfig, max_depth: int):
    """Descends from every root to an unexpanded slot (or a leaf it must stop at).

    Returns:
      ``(parent [B], slot [B], child [B], action [B], depth [], tree)``: the last
      node whose child was selected, the selected slot (a root slot if
      ``parent == 0``), the child's index (-1 when it must be expanded), the
      action (or code) of that slot (-1 for an empty slot), the last depth
      reached, and the (unchanged) tree, to be used instead of the argument.
    """
    batch = tree.node_visits.shape[0]
    root = jnp.zeros((batch,), jnp.int32)
    scores = selection.decision_scores(
        tree, root, tree.root_children_index, tree.root_prior, tree.root_slot_invalid, config
    )
    slot = selection.masked_argmax(scores)
    child = jnp.take_along_axis(tree.root_children_index, slot[:, None], axis=1)[:, 0]
    action = jnp.take_along_axis(tree.root_action, slot[:, None], axis=1)[:, 0]

    def _continues(tree, child, depth):
        stop_here = jnp.take_along_axis(tree.is_terminal, jnp.maximum(child, 0)[:, None], axis=1)
        return (child >= 0) & (depth < max_depth) & ~stop_here[:, 0]

    def _select(tree, node, depth):
        """(slot [B], slot actions [B, W]) of ``node``."""
        ci = _row(tree.children_index, node)
        prior = _row(tree.children_prior, node)
        slot_action = _row(tree.children_action, node)
        args = (tree, node, ci, prior, slot_action < 0, config)
        if not config.stochastic:
            return selection.masked_argmax(selection.decision_scores(*args)), slot_action
        picked = jax.lax.cond(
            depth % 2 == 1,
            lambda: selection.masked_argmax(selection.chance_scores(*args)),
            lambda: selection.masked_argmax(selection.decision_scores(*args)),
        )
        return picked, slot_action

    def cond_fn(state):
        return jnp.any(state[5])

    def body_fn(state):
        node, slot, child, action, depth, active, tree = state
        node = jnp.where(active, child, node)
        new_slot, slot_action = _select(tree, node, depth)
        slot = jnp.where(active, new_slot, slot)
        new_child = jnp.take_along_axis(_row(tree.children_index, node), new_slot[:, None], axis=1)
        child = jnp.where(active, new_child[:, 0], child)
        new_action = jnp.take_along_axis(slot_action, new_slot[:, None], axis=1)[:, 0]
        action = jnp.where(active, new_action, action)
        depth = depth + 1
        return node, slot, child, action, depth, active & _continues(tree, child, depth), tree

    # The tree rides in the loop state and the caller continues from the loop's
    # copy, so XLA can update the [B, N, W] arrays in place after the loop.
    depth = jnp.array(1, jnp.int32)
    state = (root, slot, child, action, depth, _continues(tree, child, depth), tree)
    node, slot, child, action, depth, _, tree = jax.lax.while_loop(cond_fn, body_fn, state)
    return node, slot, child, action, depth, tree


def _one_hot(index, size: int):
    """``[B, size]`` bool, True at ``index[b]``: the mask of a per-root write into the
    ``[B, R]`` root slots (the ``[B, N]`` node arrays use :func:`_set_where`)."""
    return jnp.arange(size, dtype=index.dtype)[None, :] == index[:, None]


def _set_where(x, index, value, where):
    """``x[b, *index[b]] = value[b]`` where ``where[b]``, for ``x`` ``[B, N]`` (``index``
    ``(node,)``) or ``[B, N, W]`` (``index`` ``(node, slot)``), each index ``[B]``.

    A flat scatter of at most ``B`` elements (rows where ``where`` is False go out of
    bounds and are dropped), where a masked select would rewrite all ``B N`` (or
    ``B N W``) entries (BENCHMARKS.md, "MCTS search").
    """
    flat = jnp.arange(x.shape[0])
    for i, dim in zip(index, x.shape[1:], strict=True):
        flat = flat * dim + i
    flat = jnp.where(where, flat, x.size)
    out = x.reshape(-1).at[flat].set(jnp.asarray(value, x.dtype), mode="drop", unique_indices=True)
    return out.reshape(x.shape)


def _link_children(children_index, parent, slot, link, child):
    """``children_index[b, parent[b], slot[b]] = child`` where ``link[b]``; ``[B, N, W]``."""
    return _set_where(children_index, (parent, slot), child, link)


def backup(tree: tree_lib.Tree, leaf, leaf_value, value_sign: float) -> tree_lib.Tree:
    """Adds ``leaf_value`` ``[B]`` at ``leaf`` ``[B]`` and backs it up to the roots."""
    b = jnp.arange(leaf.shape[0])
    rewards, discounts, parents = tree.rewards, tree.discounts, tree.parents

    def _visit(values, visits, lo, hi, node, g, active):
        n = visits[b, node]
        v = values[b, node]
        v_new = (v * n + g) / (n + 1.0)
        values = _set_where(values, (node,), v_new, active)
        visits = _set_where(visits, (node,), n + 1, active)
        q = rewards[b, node] + discounts[b, node] * value_sign * v_new
        upd = active & (node != tree_lib.ROOT_INDEX)
        lo = jnp.where(upd, jnp.minimum(lo, q), lo)
        hi = jnp.where(upd, jnp.maximum(hi, q), hi)
        return values, visits, lo, hi

    always = jnp.ones_like(leaf, bool)
    values, visits, lo, hi = _visit(
        tree.node_values, tree.node_visits, tree.min_value, tree.max_value, leaf, leaf_value, always
    )

    def cond_fn(state):
        return jnp.any(state[4] != tree_lib.ROOT_INDEX)

    def body_fn(state):
        values, visits, lo, hi, index, g = state
        active = index != tree_lib.ROOT_INDEX
        parent = jnp.where(active, parents[b, index], tree_lib.ROOT_INDEX)
        g = jnp.where(active, rewards[b, index] + discounts[b, index] * value_sign * g, g)
        values, visits, lo, hi = _visit(values, visits, lo, hi, parent, g, active)
        return values, visits, lo, hi, parent, g

    state = (values, visits, lo, hi, leaf, leaf_value)
    values, visits, lo, hi, _, _ = jax.lax.while_loop(cond_fn, body_fn, state)
    return tree.replace(node_values=values, node_visits=visits, min_value=lo, max_value=hi)


def _set_node(x, value, *, index):
    """``x[:, index] = value`` for ``x`` ``[B, N, ...]`` and a scalar ``index``."""
    return jax.lax.dynamic_update_index_in_dim(x, value.astype(x.dtype), index, axis=1)


def _simulate(sim, carry, *, params, model: dict[str, Any], config, max_depth, num_slots):
    """One simulation: creates node ``sim + 1`` in every root that needs a new node."""
    tree, key, n_dec, n_ch, rows = carry  # n_dec / n_ch: [1 + num sizes] call histograms
    key, k_dec, k_ch = jax.random.split(key, 3)
    b = jnp.arange(tree.node_visits.shape[0])
    parent, slot, child, action, _, tree = traverse(tree, config, max_depth)
    expand = child < 0
    new_index = sim + 1
    at_root = parent == tree_lib.ROOT_INDEX
    rslot = jnp.minimum(slot, tree.root_action.shape[1] - 1)
    islot = jnp.minimum(slot, num_slots - 1)
    action = jnp.maximum(action, 0)
    parent_is_chance = tree.is_chance[b, parent]
    need_dec = expand & ~parent_is_chance
    need_ch = expand & parent_is_chance

    # One buffer when state and afterstate embeddings share a structure; else
    # decision nodes keep states in ``embeddings`` and chance nodes afterstates
    # in ``afterstate_embeddings``. The calls read their inputs from the tree and
    # write their outputs into ``rows`` ([B, ...], carried from the last
    # simulation), which then fill node ``new_index``.
    shared = tree.afterstate_embeddings is None
    state_rows, after_rows = rows
    buckets = model.get("num_buckets", 1)
    dec, branch, after_rows = expansion.expand(
        need_dec,
        model["decision"],
        params,
        k_dec,
        action,
        parent,
        tree.embeddings,
        state_rows if shared else after_rows,
        buckets,
    )
    if shared:
        state_rows, after_rows = after_rows, None
    n_dec = n_dec.at[branch].add(1)
    if config.stochastic:
        source = tree.embeddings if shared else tree.afterstate_embeddings
        ch, branch, state_rows = expansion.expand(
            need_ch, model["chance"], params, k_ch, action, parent, source, state_rows, buckets
        )
        n_ch = n_ch.at[branch].add(1)
        new = expansion.merge(need_dec, dec, ch)
    else:
        new = dec
    child_is_chance = need_dec if config.stochastic else jnp.zeros_like(need_dec)

    # VQPure: count how many consecutive chance steps took the same code.
    prev_code = tree.last_code[b, parent]
    prev_run = tree.code_run[b, parent]
    repeat = parent_is_chance & (action == prev_code)
    run = jnp.where(parent_is_chance, jnp.where(repeat, prev_run + 1, 1), prev_run)
    last = jnp.where(parent_is_chance, action, prev_code)
    terminal = jnp.zeros_like(expand)
    if config.pure_code_repeat_terminal is not None:
        terminal = expand & parent_is_chance & (run >= config.pure_code_repeat_terminal)
    value = jnp.where(terminal, 0.0, new.value)

    put = functools.partial(_set_node, index=new_index)
    updates = dict(
        node_visits=put(tree.node_visits, jnp.zeros_like(parent)),
        raw_values=put(tree.raw_values, value),
        node_values=put(tree.node_values, value),
        parents=put(tree.parents, jnp.where(expand, parent, tree_lib.NO_PARENT)),
        action_from_parent=put(tree.action_from_parent, action),
        rewards=put(tree.rewards, new.reward),
        discounts=put(tree.discounts, new.discount),
        is_chance=put(tree.is_chance, child_is_chance),
        is_terminal=put(tree.is_terminal, terminal),
        last_code=put(tree.last_code, last),
        code_run=put(tree.code_run, run),
        children_prior=put(tree.children_prior, new.prior),
        children_action=put(tree.children_action, new.action),
    )
    updates["embeddings"] = jax.tree_util.tree_map(put, tree.embeddings, state_rows)
    if not shared:
        updates["afterstate_embeddings"] = jax.tree_util.tree_map(
            put, tree.afterstate_embeddings, after_rows
        )
    link_root = expand & at_root
    link_inner = expand & ~at_root
    num_root_slots = tree.root_children_index.shape[1]
    updates["root_children_index"] = jnp.where(
        _one_hot(rslot, num_root_slots) & link_root[:, None], new_index, tree.root_children_index
    )
    updates["children_index"] = _link_children(
        tree.children_index, parent, islot, link_inner, new_index
    )
    tree = tree.replace(**updates)

    leaf = jnp.where(expand, new_index, child)
    leaf_value = jnp.where(expand, value, tree.node_values[b, jnp.maximum(child, 0)])
    tree = backup(tree, leaf, leaf_value, config.value_sign)
    return tree, key, n_dec, n_ch, (state_rows, after_rows)


def run_search(
    params,
    rng_key,
    tree: tree_lib.Tree,
    model: dict[str, Any],
    num_simulations: int,
    config: base.SearchConfig,
    num_slots: int,
    loop_fn=jax.lax.fori_loop,
):
    """Runs ``num_simulations`` simulations on an initialised tree.

    Args:
      params: forwarded to the recurrent functions.
      rng_key: consumed.
      tree: from :func:`actors.mcts.tree.init_tree`, ``N = num_simulations + 1``.
      model: ``{"decision": fn, "chance": fn, "num_buckets": int}``: wrapped
        expansion functions ``(params, key, action [M], embedding [M, ...]) ->
        NewNode`` and the sub-batch buckets of
        :func:`actors.mcts.expansion.expand`.
      num_simulations: number of simulations.
      config: search settings.
      num_slots: ``W``.
      loop_fn: ``jax.lax.fori_loop`` or a drop-in replacement.

    Returns:
      ``(tree, decision_calls [1 + S], chance_calls [1 + S])``: how many
      simulations called each function on a batch of size
      ``(0,) + expansion.bucket_sizes(B, num_buckets)`` (``S`` sizes).
    """
    max_depth = num_simulations if config.max_depth is None else config.max_depth
    body = functools.partial(
        _simulate,
        params=params,
        model=model,
        config=config,
        max_depth=max_depth,
        num_slots=num_slots,
    )
    batch = tree.node_visits.shape[0]
    zero = jnp.zeros(
        (1 + len(expansion.bucket_sizes(batch, model.get("num_buckets", 1))),), jnp.int32
    )
    rows = jax.tree_util.tree_map(
        lambda x: jnp.zeros((x.shape[0],) + x.shape[2:], x.dtype),
        (tree.embeddings, tree.afterstate_embeddings),
    )
    carry = (tree, rng_key, zero, zero, rows)
    tree, _, n_dec, n_ch, _ = loop_fn(0, num_simulations, body, carry)
    return tree, n_dec, n_ch
