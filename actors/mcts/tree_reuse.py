"""A compiled search that writes each tree into the buffers of the one before.

A search's tree is mostly its embedding buffer (``[B, N, ...]``: 840 MB at
B = 64, 800 simulations, 8x8x64 f32 states). Allocated anew, it is mapped,
zero-filled and faulted in page by page every search. :class:`ReusedTreeSearch`
donates the last search's ``search_tree`` as the next one's ``tree_workspace``
(:func:`actors.mcts.stochastic_muzero_policy`), so XLA writes into it in place:
same results. On Linux CPUs a new workspace's embedding buffers are moved onto 2 MB
pages once (:mod:`actors.mcts.huge_pages`); the searches then keep them. At B = 64 /
800 on the 2-core CPU host: 1.03x a fresh tree per search on 4 KB pages, 1.09x on
huge pages (``bench/bench_tree_reuse.py``; BENCHMARKS.md, "MCTS search", session 14).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from actors.mcts import huge_pages as huge_pages_lib
from actors.mcts import tree as tree_lib
from actors.mcts import xla_runtime

WORKSPACE_ARG = "tree_workspace"


def _zeros(spec):
    return jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), spec)


class ReusedTreeSearch:
    """``fn(*args, tree_workspace) -> PolicyOutput``, compiled by
    :class:`actors.mcts.xla_runtime.BatchJit` with the workspace donated.

    ``fn`` passes ``tree_workspace`` on to the policy; its last parameter must have
    that name. Called as ``search(*args)``: the previous call's ``search_tree`` is
    the workspace when its shapes fit (same batch size, simulations, embeddings),
    else a zero-filled tree of the new shapes, so each signature compiles once.
    The ``search_tree`` of a returned output is valid until the next call (its
    buffers are then reused); copy it first to keep it. Only the last tree is
    held: a caller alternating batch sizes allocates each time, as without reuse.

    ``batch_of(*args) -> int`` reads the number of roots (``args`` without the
    workspace); ``runtime`` / ``legacy_min_batch`` as in ``BatchJit``. With
    ``huge_pages`` a new workspace's embedding buffers go onto transparent huge
    pages (``huge_page_bytes`` counts the bytes moved). Inside a trace it is
    ``fn(*args, None)`` (no reuse).
    """

    def __init__(
        self,
        fn: Callable,
        batch_of: Callable[..., int],
        legacy_min_batch: int = xla_runtime.LEGACY_MIN_BATCH,
        runtime: str | None = None,
        huge_pages: bool = True,
    ):
        self._fn = fn
        self._huge_pages = huge_pages
        self.huge_page_bytes = 0
        self._search = xla_runtime.BatchJit(
            fn,
            batch_of=lambda *args: batch_of(*args[:-1]),
            legacy_min_batch=legacy_min_batch,
            runtime=runtime,
            donate_argnames=(WORKSPACE_ARG,),
        )
        self._specs: dict[tuple, Any] = {}
        self._tree = None

    @property
    def runtimes(self) -> dict[tuple, str]:
        """The XLA runtime of each compiled signature (see ``BatchJit.runtimes``)."""
        return self._search.runtimes

    def _workspace(self, args):
        signature = xla_runtime.signature(args)
        spec = self._specs.get(signature)
        if spec is None:
            spec = jax.eval_shape(self._fn, *args, None).search_tree
            self._specs[signature] = spec
        last, self._tree = self._tree, None
        if last is not None and tree_lib.same_structure(last, spec):
            if not any(x.is_deleted() for x in jax.tree_util.tree_leaves(last)):
                return last
        workspace = _zeros(spec)
        if self._huge_pages:
            buffers = (workspace.embeddings, workspace.afterstate_embeddings)
            for x in jax.tree_util.tree_leaves(buffers):
                self.huge_page_bytes += huge_pages_lib.back_with_huge_pages(x)
        return workspace

    def __call__(self, *args):
        if any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(args)):
            return self._fn(*args, None)
        out = self._search(*args, self._workspace(args))
        self._tree = out.search_tree
        return out
