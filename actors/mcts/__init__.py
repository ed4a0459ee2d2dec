"""Batched stochastic MCTS over actions and VQ codes (VQM, Ozair et al. 2021) in JAX.

Public API mirrors mctx: :func:`stochastic_muzero_policy`, :func:`muzero_policy`
and the model-output dataclasses, plus compact-tree utilities. The core is plain
jax; :func:`actors.mcts.cpu.compile_search` compiles a search with the XLA:CPU
speed layer (``jax.jit`` on other backends).
"""

from actors.mcts.base import (
    CHANCE_MODES,
    ChanceRecurrentFnOutput,
    DecisionRecurrentFnOutput,
    PolicyOutput,
    RecurrentFnOutput,
    RootFnOutput,
    SearchConfig,
    SearchSummary,
)
from actors.mcts.policies import muzero_policy, resolve_qtransform, stochastic_muzero_policy
from actors.mcts.qtransforms import (
    qtransform_by_min_max,
    qtransform_by_parent_and_siblings,
    qtransform_by_tree_min_max,
)
from actors.mcts.tree import Tree, nbytes

__all__ = [
    "CHANCE_MODES",
    "ChanceRecurrentFnOutput",
    "DecisionRecurrentFnOutput",
    "PolicyOutput",
    "RecurrentFnOutput",
    "RootFnOutput",
    "SearchConfig",
    "SearchSummary",
    "Tree",
    "muzero_policy",
    "nbytes",
    "qtransform_by_min_max",
    "qtransform_by_parent_and_siblings",
    "qtransform_by_tree_min_max",
    "resolve_qtransform",
    "stochastic_muzero_policy",
]
