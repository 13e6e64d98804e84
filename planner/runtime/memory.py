"""The C allocator's settings of a planning process: freed memory is kept for the next plan.

The global stage allocates and frees tens of MB of numpy arrays per call (roll-outs,
quadrature samples, terms).  glibc's ``malloc`` serves each block above its mmap threshold
(128 kB at first, raised as such blocks are freed, up to 32 MB) with a fresh ``mmap``, and gives
freed memory at the top of its heap back to the system above its trim threshold: every plan then
touches new pages, one page fault per 4 kB on first write (see docs/performance.md, 'Freed
memory kept').

:func:`keep_freed_memory` fixes the mmap threshold at its largest value and trims only beyond
``trim_mb`` of free memory: a long-running service keeps up to that much freed memory per malloc
arena for its next plan instead of returning it.  The entry points call it (``csplan``, the
service's start-up, the helper processes, ``bench/``); a library user may.  A no-op where the C
library is not glibc.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
from typing import Any

_M_TRIM_THRESHOLD = -1
_M_TOP_PAD = -2
_M_MMAP_THRESHOLD = -3
MMAP_MB = 32  # glibc's largest mmap threshold on 64-bit systems (HEAP_MAX_SIZE / 2)


@functools.cache
def keep_freed_memory(trim_mb: int = 512, top_pad_mb: int = 64) -> bool:
    """Make this process's ``malloc`` keep freed memory for reuse (see the module docstring): blocks
    up to :data:`MMAP_MB` from the heap, free memory trimmed only beyond ``trim_mb``, the heap grown
    ``top_pad_mb`` at a time.  Returns whether the settings took (False: not glibc).  Once per
    process; later calls return the first call's answer."""
    mallopt = _libc_function("mallopt")
    if mallopt is None:
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    mb = 1 << 20
    return all(mallopt(param, value * mb) == 1 for param, value in (
        (_M_MMAP_THRESHOLD, MMAP_MB), (_M_TRIM_THRESHOLD, trim_mb), (_M_TOP_PAD, top_pad_mb)))


@functools.cache
def _libc_function(name: str) -> Any:
    """The C library's function ``name``, or None when it has none (not glibc)."""
    library = ctypes.util.find_library("c")
    try:
        return getattr(ctypes.CDLL(library), name) if library is not None else None
    except (OSError, AttributeError):
        return None


def release_freed_memory() -> bool:
    """Give the free pages of every malloc arena back to the system now (glibc's ``malloc_trim``),
    whatever :func:`keep_freed_memory` keeps: for a long-running process after a burst of work
    has ended (the designer, once the sessions of tabs that left are freed). Whether it ran."""
    trim = _libc_function("malloc_trim")
    if trim is None:
        return False
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    trim(0)
    return True
