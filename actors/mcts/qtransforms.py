"""Monotone transforms of child Q-values into the [0, 1] range used by PUCT.

Every transform has the signature
``qtransform(q, visited, parent_value, tree_min, tree_max) -> [B, W]`` where
``q`` is ``[B, W]`` (``r + discount * V(child)`` from the parent's point of view),
``visited`` is a ``[B, W]`` bool mask, ``parent_value`` is ``[B]`` and
``tree_min`` / ``tree_max`` are ``[B]`` running extrema of all Q-values backed up
in the tree so far (``+inf`` / ``-inf`` before the first backup).

Mapping to mctx (for like-for-like comparisons):

* :func:`qtransform_by_tree_min_max` (default) is MuZero's ``MinMaxStats``:
  normalise by the extrema seen in the whole tree; unvisited children score 0.
  mctx has no equivalent (its ``qtransform_by_min_max`` takes fixed bounds).
* :func:`qtransform_by_min_max` with fixed bounds == ``mctx.qtransform_by_min_max``.
* :func:`qtransform_by_parent_and_siblings` == ``mctx.qtransform_by_parent_and_siblings``
  (mctx's default for ``muzero_policy`` and ``stochastic_muzero_policy``).
"""

from __future__ import annotations

import jax.numpy as jnp


def qtransform_by_tree_min_max(q, visited, parent_value, tree_min, tree_max):
    """MuZero normalisation by the min / max Q seen in the tree; unvisited -> 0."""
    del parent_value
    lo = tree_min[:, None]
    hi = tree_max[:, None]
    spread = hi > lo
    normalised = jnp.where(spread, (q - lo) / jnp.where(spread, hi - lo, 1.0), q)
    return jnp.where(visited, normalised, 0.0)


def qtransform_by_min_max(q, visited, parent_value, tree_min, tree_max, *, min_value, max_value):
    """Fixed-bound normalisation; unvisited children get ``min_value`` (-> 0)."""
    del parent_value, tree_min, tree_max
    completed = jnp.where(visited, q, min_value)
    return (completed - min_value) / (max_value - min_value)


def qtransform_by_parent_and_siblings(
    q, visited, parent_value, tree_min, tree_max, *, epsilon: float = 1e-8
):
    """Normalise by min / max over the parent value and the visited siblings."""
    del tree_min, tree_max
    pv = parent_value[:, None]
    safe = jnp.where(visited, q, pv)
    lo = jnp.minimum(pv, jnp.min(safe, axis=-1, keepdims=True))
    hi = jnp.maximum(pv, jnp.max(safe, axis=-1, keepdims=True))
    completed = jnp.where(visited, q, lo)
    return (completed - lo) / jnp.maximum(hi - lo, epsilon)
