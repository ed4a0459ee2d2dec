"""The search core's run-time conditionals and its top-k, in plain jax.

``cond_update`` is ``jax.lax.cond``, ``switch_update`` is ``jax.lax.switch`` (both
updating a carry) and ``top_k_logsumexp`` is ``jax.lax.top_k`` with
``jax.nn.logsumexp``. A backend layer (:mod:`actors.mcts.cpu`) may trace a search
``with overriding(impls):`` to swap in its own versions of them, which must give the
same results.
"""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp

NAMES = ("cond_update", "switch_update", "top_k_logsumexp")
_overrides: contextvars.ContextVar[Mapping[str, Callable] | None] = contextvars.ContextVar(
    "actors_mcts_primitives", default=None
)


@contextlib.contextmanager
def overriding(impls: Mapping[str, Callable]):
    """Uses ``impls`` (a subset of :data:`NAMES` -> function of the same signature) for
    everything traced inside the block."""
    unknown = set(impls) - set(NAMES)
    if unknown:
        raise ValueError(f"unknown primitives {sorted(unknown)}; expected a subset of {NAMES}")
    token = _overrides.set(dict(impls))
    try:
        yield
    finally:
        _overrides.reset(token)


def _override(name: str) -> Callable | None:
    impls = _overrides.get()
    return None if impls is None else impls.get(name)


def cond_update(pred, fn: Callable[..., Any], carry, operands: tuple = ()):
    """``fn(carry, *operands)`` if the scalar bool ``pred`` holds, else ``carry``; ``fn``
    returns a pytree of ``carry``'s structure, shapes and dtypes."""
    impl = _override("cond_update")
    if impl is not None:
        return impl(pred, fn, carry, tuple(operands))
    return jax.lax.cond(pred, fn, lambda c, *_: c, carry, *operands)


def switch_update(index, branches: Sequence[Callable[..., Any]], carry, operands: tuple = ()):
    """``branches[index](carry, *operands)``, ``index`` clamped to the valid range (as
    ``jax.lax.switch``); every branch returns a carry of the same structure."""
    impl = _override("switch_update")
    if impl is not None:
        return impl(index, branches, carry, tuple(operands))
    return jax.lax.switch(index, branches, carry, *operands)


def top_k_logsumexp(logits, k: int):
    """``(values [..., k], indices [..., k] int32, lse [...])`` of ``logits`` ``[..., M]``:
    ``jax.lax.top_k`` and the log-sum-exp over all ``M`` entries."""
    impl = _override("top_k_logsumexp")
    if impl is not None:
        return impl(logits, k)
    values, indices = jax.lax.top_k(logits, k)
    return values, indices.astype(jnp.int32), jax.nn.logsumexp(logits, axis=-1)
