"""The ``k`` largest logits of each row and the row's log-sum-exp, as one C++ kernel.

:func:`top_k_logsumexp` returns what ``jax.lax.top_k`` and ``jax.nn.logsumexp`` return
together (the CPU layer's ``top_k_logsumexp``, :mod:`actors.mcts.primitives`). On
XLA:CPU it runs ``csrc/top_k_logsumexp.cc`` (built on first use by
:mod:`actors.mcts.cpu.native_build`), which reads each row twice instead of XLA's TopK
plus a reduction (timings: BENCHMARKS.md, "MCTS search"). Values and indices are
exactly ``jax.lax.top_k``'s (same order, same tie-breaking); the log-sum-exp agrees to
rounding (~1e-6 relative).

Other backends, dtypes other than float32, ``k > MAX_NATIVE_K``, a machine without a
C++ compiler, and ``VQM_NATIVE_KERNELS=0`` (read when a function is compiled) lower to
the XLA ops of :func:`reference`. :func:`native_status` says which path a CPU compile
takes.
"""

from __future__ import annotations

import ctypes
import functools
import logging
import os
from pathlib import Path

import jax
import jax.extend.ffi
import jax.numpy as jnp
from jax.extend.core import Primitive
from jax.interpreters import batching, mlir

from actors.mcts.cpu import native_build

SOURCE = Path(__file__).parent / "csrc" / "top_k_logsumexp.cc"
TARGET = "vqm_top_k_logsumexp"
MAX_NATIVE_K = 64  # sorted insertion: O(k) per accepted entry; XLA's TopK above this

_log = logging.getLogger(__name__)


def reference(logits, k: int):
    """``(values [..., k], indices [..., k] int32, lse [...])`` in plain XLA ops:
    ``jax.lax.top_k`` and the log-sum-exp with the row maximum taken from the top values.

    The maximum is a reduction over the ``k`` values, not the slice ``values[..., :1]``
    (XLA:CPU keeps ``top_k`` as its TopK kernel only when both outputs are used whole;
    a slice of the values leaves a full sort of every row), and not another pass over
    the logits.
    """
    values, indices = jax.lax.top_k(logits, k)
    amax = jnp.max(values, axis=-1, keepdims=True)
    amax = jax.lax.stop_gradient(jnp.where(jnp.isfinite(amax), amax, 0.0))
    lse = jnp.log(jnp.sum(jnp.exp(logits - amax), axis=-1, keepdims=True)) + amax
    return values, indices.astype(jnp.int32), lse[..., 0]


def top_k_logsumexp(logits, k: int):
    """The ``k`` largest entries of each row of ``logits`` ``[..., M]`` and its log-sum-exp.

    Returns ``(values [..., k], indices [..., k] int32, lse [...])``, as
    :func:`reference`. Not differentiable (the search never differentiates it).
    """
    logits = jnp.asarray(logits)
    if logits.ndim < 1:
        raise ValueError(f"logits must have at least one axis, got shape {logits.shape}")
    m = logits.shape[-1]
    if not 1 <= k <= m:
        raise ValueError(f"k must be in [1, {m}] for logits of shape {logits.shape}, got {k}")
    lead = logits.shape[:-1]
    values, indices, lse = _p.bind(logits.reshape((-1, m)), k=int(k))
    return values.reshape(lead + (k,)), indices.reshape(lead + (k,)), lse.reshape(lead)


def native_status() -> str:
    """``"native: <library>"`` if CPU compiles use the C++ kernel (for float32, ``k <=
    MAX_NATIVE_K``), else ``"xla: <why not>"``. Builds the library if needed."""
    if os.environ.get("VQM_NATIVE_KERNELS", "1") == "0":
        return "xla: VQM_NATIVE_KERNELS=0"
    library, error = _load()
    return f"native: {library}" if library else f"xla: {error}"


@functools.cache
def _load() -> tuple[str | None, str | None]:
    """Builds, loads and registers the kernel once per process: ``(library, None)`` or
    ``(None, reason)``; a failure is logged once and the XLA path is used."""
    try:
        path = native_build.library_path(SOURCE)
        handler = ctypes.cdll.LoadLibrary(str(path)).TopKLogSumExp
        jax.extend.ffi.register_ffi_target(
            TARGET, jax.extend.ffi.pycapsule(handler), platform="cpu"
        )
    except (native_build.NativeBuildError, OSError, AttributeError) as e:
        _log.warning("top_k_logsumexp: using XLA's TopK, the C++ kernel is unavailable: %s", e)
        return None, str(e)
    return str(path), None


def _abstract_eval(logits, *, k):
    rows, _ = logits.shape
    return (
        jax.core.ShapedArray((rows, k), logits.dtype),
        jax.core.ShapedArray((rows, k), jnp.int32),
        jax.core.ShapedArray((rows,), logits.dtype),
    )


def _impl(logits, *, k):
    return _jit_bind(k)(logits)


@functools.cache
def _jit_bind(k):
    return jax.jit(lambda x: tuple(_p.bind(x, k=k)))


def _batch(args, dims, *, k):
    (logits,), (dim,) = args, dims
    x = jnp.moveaxis(logits, dim, 0)
    n, rows, m = x.shape
    values, indices, lse = _p.bind(x.reshape((n * rows, m)), k=k)
    out = (values.reshape((n, rows, k)), indices.reshape((n, rows, k)), lse.reshape((n, rows)))
    return out, (0, 0, 0)


_reference_lowering = mlir.lower_fun(lambda x, k: reference(x, k), multiple_results=True)
_native_lowering = jax.extend.ffi.ffi_lowering(TARGET)


def _cpu_lowering(ctx, logits, *, k):
    (aval,) = ctx.avals_in
    use_native = (
        aval.dtype == jnp.float32
        and k <= MAX_NATIVE_K
        and os.environ.get("VQM_NATIVE_KERNELS", "1") != "0"
        and _load()[0] is not None
    )
    if use_native:
        return _native_lowering(ctx, logits)
    return _reference_lowering(ctx, logits, k=k)


_p = Primitive("top_k_logsumexp")
_p.multiple_results = True
_p.def_abstract_eval(_abstract_eval)
_p.def_impl(_impl)
batching.primitive_batchers[_p] = _batch
mlir.register_lowering(_p, _reference_lowering)
mlir.register_lowering(_p, _cpu_lowering, platform="cpu")
