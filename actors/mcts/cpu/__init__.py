"""The XLA:CPU speed layer of the search, kept apart from the core.

Everything here is about speed on XLA:CPU, not about what the search computes:
:func:`compile_search` (:mod:`.runtime`) picks the XLA:CPU runtime per batch size and
traces the core with :mod:`.control_flow`'s loop-based conditionals and
:mod:`.top_k_logsumexp`'s C++ kernel (built by :mod:`.native_build`) in place of
:mod:`actors.mcts.primitives`' plain ``jax.lax`` ops. On other backends it is
``jax.jit``.
"""

from actors.mcts.cpu.runtime import BatchJit, compile_search, runtime_for

__all__ = ["BatchJit", "compile_search", "runtime_for"]
