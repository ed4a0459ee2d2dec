"""Backing a long-lived CPU buffer with transparent huge pages (Linux).

A reused search tree (:mod:`actors.mcts.tree_reuse`) is read and written at
random 16 KB rows all search long; on 4 KB pages every row access walks the page
tables of a 210-840 MB buffer. ``madvise(MADV_COLLAPSE)`` (Linux >= 6.1) moves it
onto 2 MB pages once, in place; the host's THP mode may be ``madvise`` (as here),
so nothing else would. Contents are unchanged. ``VQM_HUGE_PAGES=0`` turns it off.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

import jax

HUGE_PAGE = 2 << 20
MADV_HUGEPAGE = 14
MADV_COLLAPSE = 25
ENV_SWITCH = "VQM_HUGE_PAGES"
COLLAPSE_CHUNK = 32 * HUGE_PAGE  # collapsed (and retried once) 64 MB at a time


def _madvise():
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    except OSError:
        return None
    fn = libc.madvise
    fn.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    fn.restype = ctypes.c_int
    return fn


def enabled() -> bool:
    """False when ``VQM_HUGE_PAGES=0`` or off Linux."""
    return os.environ.get(ENV_SWITCH, "1") != "0" and sys.platform.startswith("linux")


def back_with_huge_pages(x: jax.Array) -> int:
    """Moves the 2 MB-aligned interior of CPU array ``x``'s buffer onto transparent
    huge pages: ``MADV_HUGEPAGE`` (later faults and khugepaged) then
    ``MADV_COLLAPSE`` (now, 64 MB at a time; chunks the kernel refuses twice stay
    on 4 KB pages until khugepaged gets to them).

    Returns:
      Bytes collapsed onto huge pages; 0 when disabled, ``x`` is not one CPU
      buffer or smaller than a huge page, or the kernel refused (an older kernel,
      THP ``never``, no free huge pages). ``x`` is unchanged in every case.
    """
    madvise = _madvise() if enabled() else None
    if madvise is None or x.nbytes < 2 * HUGE_PAGE:
        return 0
    try:
        if {d.platform for d in x.devices()} != {"cpu"}:
            return 0
        start = x.block_until_ready().unsafe_buffer_pointer()
    except Exception:  # noqa: BLE001 - sharded, deleted or non-buffer arrays
        return 0
    lo = -(-start // HUGE_PAGE) * HUGE_PAGE
    hi = (start + x.nbytes) // HUGE_PAGE * HUGE_PAGE
    if hi <= lo:
        return 0
    madvise(lo, hi - lo, MADV_HUGEPAGE)
    moved = 0
    for start in range(lo, hi, COLLAPSE_CHUNK):  # a refused chunk does not void the rest
        size = min(COLLAPSE_CHUNK, hi - start)
        if any(madvise(start, size, MADV_COLLAPSE) == 0 for _ in range(2)):
            moved += size
    return moved
