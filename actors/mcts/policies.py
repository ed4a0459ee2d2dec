"""Public policies mirroring ``mctx.stochastic_muzero_policy`` and ``mctx.muzero_policy``.

Argument names, shapes and output fields follow mctx (plus root statistics in
:class:`actors.mcts.base.PolicyOutput`), so the same root output and recurrent
functions can be passed to either library. Differences to know about:

* ``qtransform`` defaults to MuZero's tree-wide min-max normalisation
  (:func:`actors.mcts.qtransforms.qtransform_by_tree_min_max`); mctx defaults to
  ``qtransform_by_parent_and_siblings``. mctx's own qtransform functions (also
  wrapped in ``functools.partial``) are accepted and mapped to their equivalents
  here.
* Interior decision nodes keep only their ``top_k`` highest-prior actions and the
  root at most ``root_slots`` legal actions (identical to mctx when
  ``top_k >= A`` and ``root_slots >= A``).
* ``chance_mode`` selects the chance-node rule; ``"neutral"`` is mctx's rule.
* ``muzero_policy(two_player=True)`` negates the value at every ply (negamax);
  do not also encode the sign flip as ``discount = -1`` as mctx users do.

Neither policy is jitted here: wrap it with ``jax.jit`` (closing over the
recurrent functions and static settings) at the call site.
"""

from __future__ import annotations

import functools

import chex
import jax
import jax.numpy as jnp

from actors.mcts import base, expansion, qtransforms, search, selection
from actors.mcts import tree as tree_lib

_MCTX_QTRANSFORMS = {
    "qtransform_by_min_max": qtransforms.qtransform_by_min_max,
    "qtransform_by_parent_and_siblings": qtransforms.qtransform_by_parent_and_siblings,
}


def resolve_qtransform(qtransform):
    """Returns a qtransform of this package's signature (maps mctx's by name)."""
    if qtransform is None:
        return qtransforms.qtransform_by_tree_min_max
    fn, kwargs = qtransform, {}
    if isinstance(qtransform, functools.partial):
        fn, kwargs = qtransform.func, dict(qtransform.keywords)
    if getattr(fn, "__module__", "").startswith("mctx"):
        name = getattr(fn, "__name__", "")
        if name not in _MCTX_QTRANSFORMS:
            raise ValueError(f"mctx qtransform {name!r} has no equivalent in actors.mcts")
        return (
            functools.partial(_MCTX_QTRANSFORMS[name], **kwargs)
            if kwargs
            else _MCTX_QTRANSFORMS[name]
        )
    return qtransform


def _root_prior(rng_key, prior_logits, invalid_actions, dirichlet_fraction, dirichlet_alpha):
    """Dirichlet-noised, masked root prior ``[B, A]`` (mctx's recipe)."""
    probs = jax.nn.softmax(prior_logits)
    if dirichlet_fraction:
        batch, num_actions = probs.shape
        noise = jax.random.dirichlet(
            rng_key, jnp.full([num_actions], dirichlet_alpha), shape=(batch,)
        )
        probs = (1 - dirichlet_fraction) * probs + dirichlet_fraction * noise
    logits = jnp.log(jnp.maximum(probs, jnp.finfo(probs.dtype).tiny))
    logits = logits - jnp.max(logits, axis=-1, keepdims=True)
    logits = jnp.where(invalid_actions, jnp.finfo(logits.dtype).min, logits)
    return jnp.where(invalid_actions, 0.0, jax.nn.softmax(logits))


def _sample_action(rng_key, visit_probs, temperature):
    logits = jnp.log(jnp.maximum(visit_probs, jnp.finfo(visit_probs.dtype).tiny))
    logits = logits - jnp.max(logits, axis=-1, keepdims=True)
    logits = logits / jnp.maximum(jnp.finfo(logits.dtype).tiny, temperature)
    # jax.random.categorical(rng_key, logits) draw for draw, with
    # selection.masked_argmax for its jnp.argmax.
    noise = jax.random.gumbel(rng_key, logits.shape, logits.dtype)
    return selection.masked_argmax(logits + noise)


def default_num_buckets(batch: int, num_expansion_buckets: int | None) -> int:
    """Sub-batch buckets for network calls: 4 for ``B >= 16`` unless given."""
    if num_expansion_buckets is not None:
        return num_expansion_buckets
    return 4 if batch >= 16 else 1


def _finish(rng_key, tree, n_dec, n_ch, temperature, value_sign, num_buckets):
    summary = tree.summary(value_sign)
    sizes = (0,) + expansion.bucket_sizes(tree.node_visits.shape[0], num_buckets)
    return base.PolicyOutput(
        action=_sample_action(rng_key, summary.visit_probs, temperature),
        action_weights=summary.visit_probs,
        search_tree=tree,
        value=summary.value,
        visit_counts=summary.visit_counts,
        qvalues=summary.qvalues,
        num_decision_calls=jnp.sum(n_dec[1:]),
        num_chance_calls=jnp.sum(n_ch[1:]),
        call_histogram={"sizes": jnp.asarray(sizes, jnp.int32), "decision": n_dec, "chance": n_ch},
    )


def stochastic_muzero_policy(
    params: base.Params,
    rng_key: chex.PRNGKey,
    root: base.RootFnOutput,
    decision_recurrent_fn,
    chance_recurrent_fn,
    num_simulations: int,
    invalid_actions: chex.Array | None = None,
    max_depth: int | None = None,
    loop_fn=jax.lax.fori_loop,
    *,
    qtransform=qtransforms.qtransform_by_tree_min_max,
    dirichlet_fraction: float = 0.25,
    dirichlet_alpha: float = 0.3,
    pb_c_init: float = 1.25,
    pb_c_base: float = 19652.0,
    temperature: float = 1.0,
    chance_mode: str = "neutral",
    top_k: int = 16,
    root_slots: int = 256,
    pure_code_repeat_terminal: int | None = None,
    num_expansion_buckets: int | None = None,
) -> base.PolicyOutput:
    """Stochastic MuZero / VQM search over actions (decision nodes) and codes (chance nodes).

    Args:
      params: forwarded to the recurrent functions.
      rng_key: consumed.
      root: ``RootFnOutput`` with ``prior_logits [B, A]``, ``value [B]``,
        ``embedding [B, ...]`` (mctx's or this package's class).
      decision_recurrent_fn: ``(params, key, action [B], state_embedding) ->
        (DecisionRecurrentFnOutput(chance_logits [B, C], afterstate_value [B]),
        afterstate_embedding)``.
      chance_recurrent_fn: ``(params, key, code [B], afterstate_embedding) ->
        (ChanceRecurrentFnOutput(action_logits [B, A], value, reward, discount
        [B]), state_embedding)``.
      num_simulations: simulations per root (one new node each, as in mctx).
      invalid_actions: ``[B, A]``, nonzero for illegal root actions.
      max_depth: maximum number of edges of a simulated path.
      loop_fn: ``jax.lax.fori_loop`` or a drop-in replacement.
      qtransform: Q normalisation (see :mod:`actors.mcts.qtransforms`).
      dirichlet_fraction, dirichlet_alpha: root exploration noise (0 disables).
      pb_c_init, pb_c_base: PUCT constants c1, c2.
      temperature: acting temperature on the visit counts.
      chance_mode: ``"neutral"`` (quasi-random, expectimax), ``"adversarial"``
        (``-Q``, worst case) or ``"cooperative"`` (``+Q``, best case).
      top_k: actions kept per interior decision node.
      root_slots: maximum number of legal root actions kept.
      pure_code_repeat_terminal: VQPure; a branch ends when the same code was
        taken this many consecutive chance steps (None disables).
      num_expansion_buckets: evaluate each recurrent function on the smallest
        sub-batch of size ``ceil(i * B / k)`` holding the roots that need it
        (``k`` buckets; 1 = whole batch; None = 4 if ``B >= 16`` else 1). Same
        results, less network work per simulation, ``k`` compiled copies.

    Returns:
      :class:`actors.mcts.base.PolicyOutput`; ``action_weights``,
      ``visit_counts`` and ``qvalues`` are over the full ``[B, A]`` action space.
    """
    config = base.SearchConfig(
        pb_c_init=float(pb_c_init),
        pb_c_base=float(pb_c_base),
        qtransform=resolve_qtransform(qtransform),
        chance_mode=chance_mode,
        stochastic=True,
        value_sign=1.0,
        top_k=top_k,
        root_slots=root_slots,
        pure_code_repeat_terminal=pure_code_repeat_terminal,
        max_depth=max_depth,
    )
    batch, num_actions = root.prior_logits.shape
    invalid = _as_mask(invalid_actions, root.prior_logits)
    rng_key, noise_key, search_key = jax.random.split(rng_key, 3)
    prior = _root_prior(noise_key, root.prior_logits, invalid, dirichlet_fraction, dirichlet_alpha)

    dummy_action = jnp.zeros([batch], jnp.int32)
    dec_spec, after_spec = jax.eval_shape(
        decision_recurrent_fn, params, search_key, dummy_action, root.embedding
    )
    num_chance = dec_spec.chance_logits.shape[-1]
    k = min(top_k, num_actions)
    num_slots = max(k, num_chance)
    shared = tree_lib.same_structure(after_spec, root.embedding)
    tree = tree_lib.init_tree(
        root,
        prior,
        invalid,
        None if shared else after_spec,
        num_simulations,
        num_slots,
        config,
    )
    buckets = default_num_buckets(batch, num_expansion_buckets)
    model = {
        "num_buckets": buckets,
        "decision": functools.partial(
            expansion.decision_edge_to_chance, decision_recurrent_fn, num_slots=num_slots
        ),
        "chance": functools.partial(
            expansion.chance_edge_to_decision, chance_recurrent_fn, num_slots=num_slots, top_k=k
        ),
    }
    tree, n_dec, n_ch = search.run_search(
        params, search_key, tree, model, num_simulations, config, num_slots, loop_fn
    )
    return _finish(rng_key, tree, n_dec, n_ch, temperature, 1.0, buckets)


def muzero_policy(
    params: base.Params,
    rng_key: chex.PRNGKey,
    root: base.RootFnOutput,
    recurrent_fn,
    num_simulations: int,
    invalid_actions: chex.Array | None = None,
    max_depth: int | None = None,
    loop_fn=jax.lax.fori_loop,
    *,
    qtransform=qtransforms.qtransform_by_tree_min_max,
    dirichlet_fraction: float = 0.25,
    dirichlet_alpha: float = 0.3,
    pb_c_init: float = 1.25,
    pb_c_base: float = 19652.0,
    temperature: float = 1.0,
    two_player: bool = False,
    top_k: int = 16,
    root_slots: int = 256,
    num_expansion_buckets: int | None = None,
) -> base.PolicyOutput:
    """MuZero search (every node a decision node), mirroring ``mctx.muzero_policy``.

    Args:
      recurrent_fn: ``(params, key, action [B], embedding) ->
        (RecurrentFnOutput(reward, discount, prior_logits [B, A], value), embedding)``.
      two_player: values are from the point of view of the player to move;
        ``Q(s, a) = r + discount * (-V(s'))`` (negamax backup). ``qvalues`` and
        ``value`` of the output are from the root player's point of view.
      Other arguments as in :func:`stochastic_muzero_policy`.

    Returns:
      :class:`actors.mcts.base.PolicyOutput` (``num_chance_calls`` is 0).
    """
    sign = -1.0 if two_player else 1.0
    config = base.SearchConfig(
        pb_c_init=float(pb_c_init),
        pb_c_base=float(pb_c_base),
        qtransform=resolve_qtransform(qtransform),
        stochastic=False,
        value_sign=sign,
        top_k=top_k,
        root_slots=root_slots,
        max_depth=max_depth,
    )
    batch, num_actions = root.prior_logits.shape
    buckets = default_num_buckets(batch, num_expansion_buckets)
    invalid = _as_mask(invalid_actions, root.prior_logits)
    rng_key, noise_key, search_key = jax.random.split(rng_key, 3)
    prior = _root_prior(noise_key, root.prior_logits, invalid, dirichlet_fraction, dirichlet_alpha)
    k = min(top_k, num_actions)
    tree = tree_lib.init_tree(root, prior, invalid, None, num_simulations, k, config)
    model = {
        "num_buckets": buckets,
        "decision": functools.partial(
            expansion.decision_edge_to_decision, recurrent_fn, num_slots=k, top_k=k
        ),
    }
    tree, n_dec, n_ch = search.run_search(
        params, search_key, tree, model, num_simulations, config, k, loop_fn
    )
    return _finish(rng_key, tree, n_dec, n_ch, temperature, sign, buckets)


def _as_mask(invalid_actions, prior_logits):
    if invalid_actions is None:
        return jnp.zeros(prior_logits.shape, bool)
    chex.assert_equal_shape([invalid_actions, prior_logits])
    return jnp.asarray(invalid_actions).astype(bool)
