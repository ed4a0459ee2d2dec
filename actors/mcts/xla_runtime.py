"""Compiling a batched search for XLA:CPU: which of its two runtimes runs it.

jax 0.4.34's XLA:CPU runs a program op by op on its "thunk" runtime by default;
the older runtime (``xla_cpu_use_thunk_runtime=False``) compiles the program into
one function. On the same search and network (BENCHMARKS.md, "MCTS search",
session 9) the older one is 1.13-1.58x faster at B >= 8 roots and 0.6-0.8x at
B <= 2, with the same actions. :class:`BatchJit` picks per batch size, for
that executable only (an XLA compile option, not a process-wide flag). Other
backends, and an XLA without the option, get a plain ``jax.jit`` compile.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

LEGACY_MIN_BATCH = 8  # measured crossover: B = 4 ~1.0x, B = 8 1.3x
LEGACY_OPTIONS = {"xla_cpu_use_thunk_runtime": False}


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


class BatchJit:
    """``jax.jit(fn)`` compiled once per argument signature, on the runtime that
    :func:`runtime_for` picks for its batch size.

    ``batch_of(*args) -> int`` reads the number of roots from the arguments.
    Called inside a trace (another ``jit``, ``jax.eval_shape``) it is the plain
    ``jax.jit(fn)``. ``donate_argnames`` is ``jax.jit``'s (arguments whose buffers
    the caller gives up, e.g. a tree workspace). ``runtimes`` records the choice per
    compiled signature (for benchmarks and tests).
    """

    def __init__(
        self,
        fn: Callable,
        batch_of: Callable[..., int],
        legacy_min_batch: int = LEGACY_MIN_BATCH,
        runtime: str | None = None,
        donate_argnames: tuple[str, ...] = (),
    ):
        if runtime not in (None, "default", "legacy"):
            raise ValueError(f"runtime must be None, 'default' or 'legacy', got {runtime!r}")
        self._jitted = jax.jit(fn, donate_argnames=donate_argnames)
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
            return self._jitted(*args)  # inside a trace (jit, eval_shape): the plain jit
        key = signature(args)
        compiled = self._compiled.get(key)
        if compiled is None:
            compiled, self.runtimes[key] = self._compile(args)
            self._compiled[key] = compiled
        return compiled(*args)
