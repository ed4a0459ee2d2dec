"""Run-time conditionals that keep XLA:CPU's intra-op thread pool.

``run_if(pred, fn, default)`` is ``jax.lax.cond(pred, fn, lambda: default)``
written as a ``while_loop`` of zero or one trips; ``update_if`` and
``switch_update`` are the same for a ``cond`` / ``jax.lax.switch`` whose
branches update a carry (the search's embedding rows, in place). The reason is
speed, not semantics: XLA:CPU (jax 0.4.34, thunk runtime) runs the convolutions
and dots inside a ``cond`` branch without its intra-op (Eigen) thread pool,
while a ``while`` body keeps it.
Measured on 2 cores (``bench/bench_conditionals.py``, 100 chained calls of the
cpu_small VQHybrid decision network): under ``lax.cond`` 1.11x (B = 16) and
1.26x (B = 64) the inline time, under ``run_if`` 1.02x and 1.03x; with
``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false`` all three take the same time.
Both forms trace every branch once and evaluate only the selected one.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp


def run_if(pred, fn: Callable[..., Any], default, operands: tuple = ()):
    """``fn(*operands)`` if the scalar bool ``pred`` holds, else ``default`` (same pytree
    structure, shapes and dtypes as ``fn``'s result); ``fn`` runs at most once.

    Pass the arrays ``fn`` reads as ``operands`` rather than closing over them:
    they then ride in the loop state, and XLA need not copy a closed-over buffer
    into every loop that reads it.
    """
    out, _ = _update_if_threaded(pred, lambda _, *ops: fn(*ops), default, tuple(operands))
    return out


# At most this many rows, :func:`cond_by_rows` uses ``jax.lax.cond``: a network on
# so few rows gains little from the thread pool, and the 0/1-trip loop costs more
# (``bench/bench_mcts_ab.py``, B = 1: run_if 11-13% slower per search).
SMALL_BATCH = 2


def cond_by_rows(rows: int, pred, fn: Callable[..., Any], default, operands: tuple = ()):
    """:func:`run_if` for calls on more than ``SMALL_BATCH`` rows, ``jax.lax.cond``
    otherwise; same result."""
    if rows <= SMALL_BATCH:
        return jax.lax.cond(pred, fn, lambda *_: default, *operands)
    return run_if(pred, fn, default, operands)


def update_if(rows: int, pred, fn: Callable[..., Any], carry, operands: tuple = ()):
    """``fn(carry, *operands)`` if the scalar bool ``pred`` holds, else ``carry``.

    The carry is the loop state (``jax.lax.cond`` at most ``SMALL_BATCH`` rows,
    as :func:`cond_by_rows`), so a large buffer in it is updated in place rather
    than copied.
    """
    if rows <= SMALL_BATCH:
        return jax.lax.cond(pred, fn, lambda c, *_: c, carry, *operands)
    carry, _ = _update_if_threaded(pred, fn, carry, tuple(operands))
    return carry


def _update_if_threaded(pred, fn, carry, operands: tuple):
    """:func:`update_if` as a 0/1-trip loop that also returns the operands as they leave it."""
    pred = jnp.asarray(pred, bool)

    def body(state):
        _, c, ops = state
        return jnp.zeros((), bool), fn(c, *ops), ops

    _, carry, operands = jax.lax.while_loop(lambda state: state[0], body, (pred, carry, operands))
    return carry, operands


def switch_update(index, branches: Sequence[Callable[..., Any]], carry, operands: tuple = ()):
    """``branches[index](carry, *operands)`` (``index`` clamped to the valid range,
    as ``jax.lax.switch``); every branch returns a carry of the same structure.
    Exactly one branch runs; the carry rides in each branch's loop state (see
    :func:`update_if`)."""
    index = jnp.clip(jnp.asarray(index, jnp.int32), 0, len(branches) - 1)
    operands = tuple(operands)
    for i, branch in enumerate(branches):
        carry, operands = _update_if_threaded(index == i, branch, carry, operands)
    return carry
