"""The process's BLAS thread pool, set for the filters: one thread.

Every matrix product of a run is small and batched (a filter's particles times its
members' bias-to-position maps, ``[P, S] @ [S, 2 M]`` per filter; the particles' weighted
covariances; the receivers' 4 x 4 solves), so BLAS's own threads never have enough work to
pay for waking, and they compete for the cores with numba's threads, which run the
compiled kernels just before and after those products. Measured on this 2-core VM (rush
hour, penetration 0.1, filters at 10 Hz, 12 s, two runs each, the same ``vehicles.csv`` to
the bit): 29.3 / 30.6 s with OpenBLAS's two threads, 24.5 / 25.7 s with one; at
penetration 1.0 (4 s) 35.1 / 35.0 -> 34.1 / 34.6 s.

A process setting (as the allocator's, :mod:`.memory`), made through threadpoolctl; left
alone when the user set a BLAS thread count in the environment.
"""

from __future__ import annotations

import os

from threadpoolctl import threadpool_limits

#: environment variables by which a user chooses the BLAS threads (then left as they are)
THREAD_ENV = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS", "OMP_NUM_THREADS")


def one_blas_thread() -> bool:
    """Limit the BLAS libraries loaded in this process to one thread (idempotent).
    Returns whether the limit was set (False: the environment chooses)."""
    if any(os.environ.get(v) for v in THREAD_ENV):
        return False
    threadpool_limits(limits=1, user_api="blas")  # applied at once, kept (no context)
    return True
