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
import threading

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


def _libc():
    """glibc through ctypes, or None (not glibc, or not loadable)."""
    try:
        if not os.confstr("CS_GNU_LIBC_VERSION"):
            return None
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except (AttributeError, ValueError, OSError):
        return None


#: The runs under way in this process. Process-wide on purpose: the resident memory and
#: its high-water mark are the process's, shared by every run in it (dask workers with
#: several threads run several at once), so one run may only reset the mark alone.
_ACTIVE: set = set()
_LOCK = threading.Lock()


class RunPeak:
    """The peak memory of one run, as a context around it.

    On entry, alone in the process: the memory that earlier work freed but
    :func:`keep_freed_memory` kept is returned to the kernel (``malloc_trim``) and the
    kernel's high-water mark of the resident set is reset (Linux: ``5`` into
    ``/proc/self/clear_refs``), so :func:`peak_rss_mb` is from then on this run's peak
    (plus what the process holds anyway: modules, compiled kernels, caches). Two runs in
    one process one after the other (a sweep with ``--workers 1``, a dask worker's second
    run) then report their own peaks. :attr:`scope` is ``"process"`` instead when the mark
    could not be reset, or when another run was under way in the process at any time of
    this one (its peak then includes the other's)."""

    def __init__(self) -> None:
        self.reset = False
        self.shared = False

    def __enter__(self) -> "RunPeak":
        with _LOCK:
            if _ACTIVE:
                self.shared = True
                for other in _ACTIVE:
                    other.shared = True
            else:
                self.reset = _reset_peak()
            _ACTIVE.add(self)
        return self

    def __exit__(self, *exc) -> None:
        with _LOCK:
            _ACTIVE.discard(self)

    @property
    def scope(self) -> str:
        """``"run"``: :func:`peak_rss_mb` is this run's; ``"process"``: the process's."""
        return "run" if self.reset and not self.shared else "process"


def _reset_peak() -> bool:
    """Return kept freed memory to the kernel, then reset the high-water mark; whether the
    reset took."""
    libc = _libc()
    if libc is not None:
        trim = getattr(libc, "malloc_trim", None)  # glibc has it; the kept memory stays otherwise
        if trim is not None:
            trim.argtypes = (ctypes.c_size_t,)
            trim(0)
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return _status_kb("VmHWM") is not None
    except OSError:
        return False


def _status_kb(field: str) -> float | None:
    """``field`` of ``/proc/self/status`` [kB], or None where there is none."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return float(line.split()[1])
    except (OSError, ValueError, IndexError):  # no /proc (not Linux), or a line not in kB
        return None
    return None


def peak_rss_mb() -> float:
    """The peak resident memory [MB] since the last reset (:class:`RunPeak`; the kernel's
    high-water mark), or since the process started where that mark is not available
    (``ru_maxrss``)."""
    kb = _status_kb("VmHWM")
    if kb is None:
        import resource

        kb = float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    return round(kb / 1024.0, 1)
