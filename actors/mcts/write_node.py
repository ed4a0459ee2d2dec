"""One node's rows into a tree buffer, in place: ``buffer[:, index] = rows``.

:func:`write_node` is ``jax.lax.dynamic_update_index_in_dim(buffer, rows, index,
axis=1)`` for a ``[B, N, ...]`` buffer. On XLA:CPU, when a node's row is at least
:data:`MIN_NATIVE_ROW_BYTES` (the search's 16 KB chess-state embeddings), it is one C++
call (``csrc/write_node.cc``, built on first use by :mod:`actors.mcts.native_build`)
whose output aliases the buffer and whose rows go out with non-temporal stores. Each
simulation writes the new node's embedding of every root into a buffer of up to ~1 GB
that the search reads back only much later; streaming those rows past the cache
keeps the network's weights and activations in it: 1.05x on the whole search at
B = 64 / 800 simulations (BENCHMARKS.md, "MCTS search", session 13). The result is
the same array.

Smaller rows, other backends, a machine without a C++ compiler, and
``VQM_NATIVE_KERNELS=0`` lower to XLA's dynamic-update-slice.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import jax
import jax.extend.ffi
import jax.numpy as jnp
import numpy as np
from jax.extend.core import Primitive
from jax.interpreters import batching, mlir

from actors.mcts import native_build

SOURCE = Path(__file__).parent / "csrc" / "write_node.cc"
TARGET = "vqm_write_node"
MIN_NATIVE_ROW_BYTES = 4096  # below this a node's row is no cache concern: XLA's DUS


def reference(buffer, rows, index):
    """``buffer`` ``[B, N, ...]`` with ``buffer[:, index] = rows`` (``rows`` ``[B, ...]``), in
    XLA ops."""
    return jax.lax.dynamic_update_index_in_dim(buffer, rows, index, axis=1)


def write_node(buffer, rows, index):
    """``buffer[:, index] = rows`` for ``buffer`` ``[B, N, ...]`` and ``rows`` ``[B, ...]``.

    Args:
      buffer: ``[B, N, ...]`` array.
      rows: ``[B, ...]``, cast to ``buffer``'s dtype.
      index: integer scalar; negative counts from the end, then it is clamped into
        ``[0, N - 1]`` (as ``jax.lax.dynamic_update_index_in_dim``).

    Returns:
      The updated buffer (in place inside a jitted loop that carries it).
    """
    buffer = jnp.asarray(buffer)
    if buffer.ndim < 2:
        raise ValueError(f"buffer must be [B, N, ...], got shape {buffer.shape}")
    rows = jnp.asarray(rows, buffer.dtype)
    want = buffer.shape[:1] + buffer.shape[2:]
    if rows.shape != want:
        raise ValueError(
            f"rows must have shape {want} for a buffer of shape {buffer.shape}, got {rows.shape}"
        )
    index = jnp.asarray(index)
    if index.shape != () or not jnp.issubdtype(index.dtype, jnp.integer):
        raise ValueError(f"index must be an integer scalar, got {index.dtype}{list(index.shape)}")
    index = index.astype(jnp.int32)
    index = jnp.where(index < 0, index + buffer.shape[1], index)  # as jax.lax's dynamic updates
    return _p.bind(buffer, rows, index)


def native_status() -> str:
    """``"native: <library>"`` if CPU compiles write rows of at least
    :data:`MIN_NATIVE_ROW_BYTES` with the C++ kernel, else ``"xla: <why not>"``."""
    if not native_build.enabled():
        return "xla: VQM_NATIVE_KERNELS=0"
    library, error = _load()
    return f"native: {library}" if library else f"xla: {error}"


def _load() -> tuple[str | None, str | None]:
    return native_build.register(SOURCE, "WriteNode", TARGET)


def _row_bytes(aval) -> int:
    return math.prod(aval.shape[2:]) * np.dtype(aval.dtype).itemsize


def _abstract_eval(buffer, rows, index):
    return jax.core.ShapedArray(buffer.shape, buffer.dtype)


@functools.cache
def _jit_bind():
    return jax.jit(_p.bind)


def _impl(buffer, rows, index):
    return _jit_bind()(buffer, rows, index)


def _batch(args, dims):
    """Under ``vmap``: the XLA reference, vmapped (the kernel takes one buffer)."""
    out = jax.vmap(reference, in_axes=dims)(*args)
    return out, 0


_reference_lowering = mlir.lower_fun(reference, multiple_results=False)
_native_lowering = jax.extend.ffi.ffi_lowering(TARGET, operand_output_aliases={0: 0})


def _cpu_lowering(ctx, buffer, rows, index):
    aval = ctx.avals_in[0]
    use_native = (
        _row_bytes(aval) >= MIN_NATIVE_ROW_BYTES
        and native_build.enabled()
        and _load()[0] is not None
    )
    if use_native:
        return _native_lowering(ctx, buffer, rows, index)
    return _reference_lowering(ctx, buffer, rows, index)


_p = Primitive("write_node")
_p.def_abstract_eval(_abstract_eval)
_p.def_impl(_impl)
batching.primitive_batchers[_p] = _batch
mlir.register_lowering(_p, _reference_lowering)
mlir.register_lowering(_p, _cpu_lowering, platform="cpu")
