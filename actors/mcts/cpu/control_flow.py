"""``jax.lax.cond`` / ``jax.lax.switch`` as ``while_loop``\\ s of zero or one trips.

XLA:CPU (jax 0.4.34, thunk runtime) runs the convolutions and dots inside a
``cond`` branch without its intra-op (Eigen) thread pool; a ``while`` body keeps it
(BENCHMARKS.md, "Search", measured with ``python -m bench.search conditionals``).
:func:`update_if` and :func:`switch_update` are the CPU layer's
``cond_update`` / ``switch_update`` (:mod:`actors.mcts.primitives`): same results,
every branch traced once, only the selected one evaluated.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp

# At most this many rows :func:`update_if` stays a ``jax.lax.cond``: a network on so
# few rows gains little from the thread pool and the loop costs more (BENCHMARKS.md).
SMALL_BATCH = 2


def run_if(pred, fn: Callable[..., Any], default, operands: tuple = ()):
    """``fn(*operands)`` if the scalar bool ``pred`` holds, else ``default`` (same pytree
    structure, shapes and dtypes as ``fn``'s result); ``fn`` runs at most once.

    Pass the arrays ``fn`` reads as ``operands`` rather than closing over them: they
    then ride in the loop state instead of being copied into the loop.
    """
    out, _ = _update_if_threaded(pred, lambda _, *ops: fn(*ops), default, tuple(operands))
    return out


def rows_of(carry) -> int:
    """The leading dimension of ``carry``'s first array leaf with one (1 if none)."""
    for x in jax.tree_util.tree_leaves(carry):
        if jnp.ndim(x) >= 1:
            return int(jnp.shape(x)[0])
    return 1


def update_if(pred, fn: Callable[..., Any], carry, operands: tuple = (), rows: int | None = None):
    """``fn(carry, *operands)`` if the scalar bool ``pred`` holds, else ``carry``.

    A 0/1-trip loop whose state holds the carry (updated in place), or ``jax.lax.cond``
    when the call is on at most :data:`SMALL_BATCH` ``rows`` (default
    :func:`rows_of` the carry).
    """
    rows = rows_of(carry) if rows is None else rows
    if rows <= SMALL_BATCH:
        return jax.lax.cond(pred, fn, lambda c, *_: c, carry, *operands)
    carry, _ = _update_if_threaded(pred, fn, carry, tuple(operands))
    return carry


def _update_if_threaded(pred, fn, carry, operands: tuple):
    """:func:`update_if` as a loop that also returns the operands as they leave it."""
    pred = jnp.asarray(pred, bool)

    def body(state):
        _, c, ops = state
        return jnp.zeros((), bool), fn(c, *ops), ops

    _, carry, operands = jax.lax.while_loop(lambda state: state[0], body, (pred, carry, operands))
    return carry, operands


def switch_update(index, branches: Sequence[Callable[..., Any]], carry, operands: tuple = ()):
    """``branches[index](carry, *operands)`` (``index`` clamped, as ``jax.lax.switch``) as
    one 0/1-trip loop per branch; exactly one branch runs."""
    index = jnp.clip(jnp.asarray(index, jnp.int32), 0, len(branches) - 1)
    operands = tuple(operands)
    for i, branch in enumerate(branches):
        carry, operands = _update_if_threaded(index == i, branch, carry, operands)
    return carry
