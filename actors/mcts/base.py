"""Data structures shared by the search: model outputs, policy outputs, search config.

The model-output dataclasses have exactly the field names of their ``mctx``
counterparts, and the search only reads fields by name, so the same
``decision_recurrent_fn`` / ``chance_recurrent_fn`` / ``recurrent_fn`` can be
passed to ``mctx`` or to ``actors.mcts`` unchanged (returning either library's
structures).

Shapes: ``B`` is the batch of roots, ``A`` the number of actions and ``C`` the
number of chance outcomes (VQ codes).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import chex

Params = Any
RecurrentState = Any

CHANCE_MODES = ("neutral", "adversarial", "cooperative")


@chex.dataclass(frozen=True)
class RootFnOutput:
    """Output of the representation network at the root.

    prior_logits: ``[B, A]`` policy logits.
    value: ``[B]`` value estimate of the root state.
    embedding: ``[B, ...]`` pytree, the input of the first recurrent call.
    """

    prior_logits: chex.Array
    value: chex.Array
    embedding: RecurrentState


@chex.dataclass(frozen=True)
class RecurrentFnOutput:
    """Output of a deterministic (MuZero) recurrent function.

    reward: ``[B]``; discount: ``[B]``; prior_logits: ``[B, A]``; value: ``[B]``.
    """

    reward: chex.Array
    discount: chex.Array
    prior_logits: chex.Array
    value: chex.Array


@chex.dataclass(frozen=True)
class DecisionRecurrentFnOutput:
    """Output of expanding a decision node (state, action) -> afterstate.

    chance_logits: ``[B, C]`` logits of the chance outcomes (codes) at the afterstate.
    afterstate_value: ``[B]`` value of the afterstate.
    """

    chance_logits: chex.Array
    afterstate_value: chex.Array


@chex.dataclass(frozen=True)
class ChanceRecurrentFnOutput:
    """Output of expanding a chance node (afterstate, code) -> state.

    action_logits: ``[B, A]``; value: ``[B]``; reward: ``[B]``; discount: ``[B]``.
    """

    action_logits: chex.Array
    value: chex.Array
    reward: chex.Array
    discount: chex.Array


RecurrentFn = Callable[[Params, chex.PRNGKey, chex.Array, RecurrentState], tuple[Any, Any]]


@chex.dataclass(frozen=True)
class SearchSummary:
    """Root statistics over the full action space.

    visit_counts: ``[B, A]`` float visit counts of the root actions.
    visit_probs: ``[B, A]`` visit distribution (uniform when nothing was visited).
    value: ``[B]`` root value (mean of all backed-up values, as mctx).
    qvalues: ``[B, A]`` ``r + discount * V(child)`` (0 for unvisited actions),
      from the root player's point of view.
    """

    visit_counts: chex.Array
    visit_probs: chex.Array
    value: chex.Array
    qvalues: chex.Array


@chex.dataclass(frozen=True)
class PolicyOutput:
    """Output of a policy (fields of ``mctx.PolicyOutput`` plus root statistics).

    action: ``[B]`` int32 proposed action.
    action_weights: ``[B, A]`` visit distribution, sums to one.
    search_tree: the compact :class:`actors.mcts.tree.Tree` of the finished search.
    value: ``[B]`` root value. visit_counts / qvalues: ``[B, A]``.
    num_decision_calls / num_chance_calls: ``[]`` int32, how many batched calls of
      each recurrent function the search made (a call is skipped when no root
      in the batch needs it that simulation).
    call_histogram: ``{"sizes": [1 + S], "decision": [1 + S], "chance": [1 + S]}``
      int32: how many calls ran on each sub-batch size (size 0 = skipped).
    """

    action: chex.Array
    action_weights: chex.Array
    search_tree: Any
    value: chex.Array
    visit_counts: chex.Array
    qvalues: chex.Array
    num_decision_calls: chex.Array
    num_chance_calls: chex.Array
    call_histogram: dict


@dataclasses.dataclass(frozen=True)
class SearchConfig:
    """Static settings of one search (hashable, closed over by the jitted loop).

    pb_c_init, pb_c_base: PUCT constants c1, c2.
    qtransform: ``(q, visited, parent_value, tree_min, tree_max) -> [B, W]``
      normalised Q-values, see :mod:`actors.mcts.qtransforms`.
    chance_mode: selection rule at chance nodes, one of ``CHANCE_MODES``.
    stochastic: alternate decision / chance nodes (Stochastic MuZero, VQM);
      False gives plain MuZero (every node is a decision node).
    value_sign: +1, or -1 for two-player zero-sum games (negamax backup).
    top_k: child slots kept per interior decision node (highest prior actions).
    root_slots: child slots of the root (legal moves with the highest prior).
    pure_code_repeat_terminal: if set, a decision node reached by taking the same
      code this many consecutive chance steps is terminal (VQPure).
    max_depth: maximum number of edges of a simulated path.
    """

    pb_c_init: float = 1.25
    pb_c_base: float = 19652.0
    qtransform: Callable[..., chex.Array] | None = None
    chance_mode: str = "neutral"
    stochastic: bool = True
    value_sign: float = 1.0
    top_k: int = 16
    root_slots: int = 256
    pure_code_repeat_terminal: int | None = None
    max_depth: int | None = None

    def __post_init__(self):
        if self.chance_mode not in CHANCE_MODES:
            raise ValueError(f"chance_mode must be one of {CHANCE_MODES}, got {self.chance_mode!r}")
        if self.top_k < 1 or self.root_slots < 1:
            raise ValueError("top_k and root_slots must be positive")
        if self.value_sign not in (1.0, -1.0):
            raise ValueError("value_sign must be +1 or -1")
