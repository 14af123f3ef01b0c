"""The process's memory allocator, set for the filters' large short-lived arrays.

The filters allocate and free arrays of tens of megabytes at every update (``[K, P]``
positions of every (filter, member) pair and particle). glibc gives allocations above its
mmap threshold (128 kB, raised dynamically to at most 32 MB) fresh pages from the kernel
and returns freed memory at the top of the heap beyond its trim threshold, so every update
faults its working set in again; on this 2-core VM that cost a third of a run (rush hour,
penetration 0.1, 20 s: 42.1 s measured, 28.4 s with the settings below, the same
``vehicles.csv`` to the bit, peak memory 558 -> 595 MB). Raising both thresholds keeps
freed memory in the process for the next update. Not a Python setting: ``mallopt`` through
ctypes; a no-op where the C library is not glibc.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
#: allocations below this come from the heap, not fresh mmap'ed pages
MMAP_THRESHOLD_BYTES = 1 << 30
#: freed memory at the top of the heap is kept up to this much
TRIM_THRESHOLD_BYTES = (1 << 31) - 1  # mallopt takes a C int


def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds for this process (idempotent). Returns
    whether the allocator took the settings (False: not glibc, or refused)."""
    try:
        if not os.confstr("CS_GNU_LIBC_VERSION"):
            return False
    except (AttributeError, ValueError, OSError):  # no confstr, or not glibc
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
