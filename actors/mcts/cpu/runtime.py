"""Compiling a batched search for XLA:CPU: its runtime, kernel and conditionals.

:func:`compile_search` is the one entry point. On the CPU backend it returns a
:class:`BatchJit`: the search traced with this package's versions of the core's
primitives (:data:`PRIMITIVES`: 0/1-trip loops for ``cond`` / ``switch``, the C++
top-k kernel) and compiled once per argument signature for the XLA:CPU runtime
that :func:`runtime_for` picks for its batch size. jax 0.4.34's XLA:CPU runs a
program op by op on its "thunk" runtime by default; the older runtime
(``xla_cpu_use_thunk_runtime=False``, an option of that executable only) compiles it
into one function and is faster from :data:`LEGACY_MIN_BATCH` roots up
(BENCHMARKS.md, "MCTS search"). On any other backend it returns ``jax.jit(fn)``,
which traces the plain core. Both give the same search results.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from actors.mcts import primitives
from actors.mcts.cpu import control_flow, top_k_logsumexp

LEGACY_MIN_BATCH = 8  # measured crossover (BENCHMARKS.md)
LEGACY_OPTIONS = {"xla_cpu_use_thunk_runtime": False}
PRIMITIVES = {
    "cond_update": control_flow.update_if,
    "switch_update": control_flow.switch_update,
    "top_k_logsumexp": top_k_logsumexp.top_k_logsumexp,
}


def runtime_for(batch: int, backend: str, legacy_min_batch: int = LEGACY_MIN_BATCH) -> str:
    """``"legacy"`` or ``"default"``: the XLA runtime for a search over ``batch`` roots."""
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    return "legacy" if backend == "cpu" and batch >= legacy_min_batch else "default"


def signature(args) -> tuple:
    """A hashable key of an argument pytree's structure, shapes, dtypes and weak types."""
    leaves, treedef = jax.tree_util.tree_flatten(args)
    return treedef, tuple(
        (np.shape(x), jnp.result_type(x), bool(getattr(x, "weak_type", False))) for x in leaves
    )


def with_cpu_primitives(fn: Callable) -> Callable:
    """``fn`` traced with :data:`PRIMITIVES` (a new function object, so jax's trace
    cache never hands it a trace of the plain ``fn``)."""

    @functools.wraps(fn)
    def traced(*args, **kwargs):
        with primitives.overriding(PRIMITIVES):
            return fn(*args, **kwargs)

    return traced


class BatchJit:
    """``jax.jit(with_cpu_primitives(fn))`` compiled once per argument signature, on the
    runtime that :func:`runtime_for` picks for its batch size.

    ``batch_of(*args) -> int`` reads the number of roots from the arguments;
    ``runtime`` (``"default"`` / ``"legacy"``) forces one. Called inside a trace
    (another ``jit``, ``jax.eval_shape``) it calls the ``jax.jit`` directly. ``runtimes``
    records the choice per compiled signature (for benchmarks and tests).
    """

    def __init__(
        self,
        fn: Callable,
        batch_of: Callable[..., int],
        legacy_min_batch: int = LEGACY_MIN_BATCH,
        runtime: str | None = None,
    ):
        if runtime not in (None, "default", "legacy"):
            raise ValueError(f"runtime must be None, 'default' or 'legacy', got {runtime!r}")
        self._jitted = jax.jit(with_cpu_primitives(fn))
        self._batch_of = batch_of
        self._legacy_min_batch = legacy_min_batch
        self._runtime = runtime
        self._compiled: dict[tuple, Any] = {}
        self.runtimes: dict[tuple, str] = {}

    def _compile(self, args):
        lowered = self._jitted.lower(*args)
        runtime = self._runtime or runtime_for(
            self._batch_of(*args), jax.default_backend(), self._legacy_min_batch
        )
        if runtime == "legacy" and jax.default_backend() == "cpu":
            try:
                return lowered.compile(compiler_options=LEGACY_OPTIONS), "legacy"
            except Exception as e:  # noqa: BLE001 - an XLA that dropped the option
                if "xla_cpu_use_thunk_runtime" not in str(e):
                    raise
        return lowered.compile(), "default"

    def __call__(self, *args):
        if any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(args)):
            return self._jitted(*args)  # inside a trace (jit, eval_shape)
        key = signature(args)
        compiled = self._compiled.get(key)
        if compiled is None:
            compiled, self.runtimes[key] = self._compile(args)
            self._compiled[key] = compiled
        return compiled(*args)


def compile_search(fn: Callable, batch_of: Callable[..., int], backend: str | None = None):
    """``fn(*args)`` compiled for ``backend`` (default ``jax.default_backend()``): a
    :class:`BatchJit` on ``"cpu"``, ``jax.jit(fn)`` elsewhere.

    ``batch_of(*args) -> int`` reads the number of roots (the CPU runtime's choice).
    """
    backend = backend or jax.default_backend()
    if backend == "cpu":
        return BatchJit(fn, batch_of)
    return jax.jit(fn)
