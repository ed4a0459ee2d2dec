"""Warm starts: copy the arrays of one parameter tree into another where they match (generic),
and the training loop's hook that does it on a fresh start."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np


def merge_matching(tree: Any, source: Any, copied: set[str] | None = None) -> Any:
    """``tree`` with every leaf replaced by ``source``'s leaf at the same key path
    and of the same shape (cast to ``tree``'s dtype); other leaves are kept.

    ``copied`` (if given) receives the key strings of the top two path levels of
    each copied leaf, e.g. ``"['params']['repr_in']"`` or ``"['repr_in']['kernel']"``.
    """
    found = {
        jax.tree_util.keystr(path): leaf
        for path, leaf in jax.tree_util.tree_flatten_with_path(source)[0]
    }

    def take(path, leaf):
        other = found.get(jax.tree_util.keystr(path))
        if other is None or np.shape(other) != np.shape(leaf):
            return leaf
        if copied is not None:
            copied.add(jax.tree_util.keystr(path[:2]))
        return jnp.asarray(other, dtype=jnp.asarray(leaf).dtype)

    return jax.tree_util.tree_map_with_path(take, tree)


def fresh_start_hook(
    warm_start: Callable[[Any, str], tuple[Any, list[str]]],
    init_from: str,
    log_fn: Callable[[str], None] | None,
) -> Callable[[Any], Any] | None:
    """The loop's ``on_fresh_start``: ``warm_start(state, init_from) -> (state, names of
    the modules copied)``, logged as ``warm start from RUN: copied A, B``; None when
    ``init_from`` is empty."""
    if not init_from:
        return None

    def hook(state):
        state, copied = warm_start(state, init_from)
        if log_fn:
            log_fn(f"warm start from {init_from}: copied {', '.join(copied)}")
        return state

    return hook
