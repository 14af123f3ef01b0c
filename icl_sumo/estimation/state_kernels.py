"""Compiled in-place gathers of the members' per-particle states (numba).

Why hand-written: when a filter resamples or fuses, every one of its members' states
``mu[k, P, 2]`` and ``log_z[k, P]`` follows the filter's new ancestors. In numpy that is
a fancy-indexed copy out, a ``take_along_axis`` and a copy back for each array (four
passes over ``[pairs, P]`` with their temporaries); the loop below copies each pair's
row once, in place, one pair per task over the cores. The numpy form
(:func:`gather_particles_numpy`) is the reference the tests compare against (a copy:
the same values to the bit).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, nogil=True, parallel=True)
def _gather(mu, log_z, pairs, anc_row, anc):
    for i in prange(pairs.size):
        k = pairs[i]
        a = anc[anc_row[i]]
        tmu = mu[k].copy()
        tz = log_z[k].copy()
        for p in range(a.size):
            j = a[p]
            mu[k, p, 0] = tmu[j, 0]
            mu[k, p, 1] = tmu[j, 1]
            log_z[k, p] = tz[j]


def gather_particles_numpy(mu: np.ndarray, log_z: np.ndarray, pairs: np.ndarray, anc_row: np.ndarray,
                           anc: np.ndarray) -> None:
    """The reference of :func:`gather_particles`."""
    a = anc[anc_row]
    mu[pairs] = np.take_along_axis(mu[pairs], a[:, :, None], axis=1)
    log_z[pairs] = np.take_along_axis(log_z[pairs], a, axis=1)


def gather_particles(mu: np.ndarray, log_z: np.ndarray, pairs: np.ndarray, anc_row: np.ndarray,
                     anc: np.ndarray) -> None:
    """In place: pair ``pairs[i]`` (distinct) takes its particles' states from the ancestors
    ``anc[anc_row[i], :]``: ``mu[k, p] <- mu[k, a[p]]``, ``log_z[k, p] <- log_z[k, a[p]]``.

    ``mu[K, P, 2]``, ``log_z[K, P]`` float64; ``anc[R, P]`` int. Arrays that are not
    C-contiguous float64 take the numpy path (the same result).
    """
    pairs = np.asarray(pairs, np.int64)
    if pairs.size == 0:
        return
    anc_row = np.asarray(anc_row, np.int64)
    anc = np.ascontiguousarray(anc, np.int64)
    ok = (mu.dtype == np.float64 and log_z.dtype == np.float64 and mu.flags.c_contiguous
          and log_z.flags.c_contiguous and mu.ndim == 3 and mu.shape[2] == 2)
    if ok:
        _gather(mu, log_z, pairs, anc_row, anc)
    else:
        gather_particles_numpy(mu, log_z, pairs, anc_row, anc)
