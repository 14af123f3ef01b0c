"""Particles where they are needed: each filter's particle count adapted to its posterior
by KLD-sampling (Fox 2003), in a few levels.

A filter of the bank holds ``P`` particle slots (``[F, P, S]``); with
``estimation.adaptive`` on, only the first ``n_f`` are its particles (``BankState.n_active``),
the others hold copies of them with weight zero (``log_w = -inf``), so every array keeps
its shape and every stage stays correct. The update measures only the active slots (its
blocks are cut by count: :func:`.road.order_and_spans`), which is where the time goes.

KLD-sampling chooses the number of draws from a posterior so that, with probability ``1 -
delta``, the Kullback-Leibler distance between the sample's histogram and the true
posterior over the same bins stays below ``epsilon``: with ``k`` bins occupied,

    n = (k - 1) / (2 epsilon) * (1 - 2 / (9 (k - 1)) + sqrt(2 / (9 (k - 1))) z_{1-delta})^3

(the Wilson-Hilferty approximation of the chi-square quantile; Fox 2003, eq. 12). The bins
here are squares of ``bin_m`` in the position shift ``G_i C_p`` the particles give the
filter's first member (its own vehicle for decentralized and icl): the particles sample
the common errors ``C`` (the members' fix errors ``mu_p`` are the Rao-Blackwellized,
analytic part), and they matter to a filter through where they put its vehicles, while a
posterior over ``S`` satellite columns that the road pins in two dimensions would fill a
new bin per particle in ``S`` dimensions. ``k`` is counted among ``P`` systematic draws from the posterior
(what sampling would visit), and ``n`` is rounded up to the next of ``levels`` counts
``P / levels, 2 P / levels, ..., P``, so that an update has a few counts to cut its blocks
by. Written here because no library we use implements KLD-sampling over arrays of filters.
"""

from __future__ import annotations

import numpy as np


def kld_bound(k: np.ndarray, epsilon: float, z: float) -> np.ndarray:
    """``[...]`` the KLD-sampling count for ``k[...]`` occupied bins (``k <= 1``: 1)."""
    k = np.asarray(k, float)
    km1 = np.maximum(k - 1.0, 1.0)
    a = 2.0 / (9.0 * km1)
    n = km1 / (2.0 * float(epsilon)) * (1.0 - a + np.sqrt(a) * float(z)) ** 3
    return np.where(k > 1, np.ceil(n), 1.0)


def occupied_bins(shift_m: np.ndarray, bin_m: float) -> np.ndarray:
    """``[R]`` distinct squares of side ``bin_m`` among the points ``shift_m[R, n, 2]`` of
    each row (non-finite points: one bin of their own)."""
    q = np.floor(np.nan_to_num(np.asarray(shift_m, float), nan=1e12) / float(bin_m))
    q = np.clip(q, -(2.0 ** 30), 2.0 ** 30).astype(np.int64)
    key = np.sort((q[..., 0] << 32) + q[..., 1], axis=1)  # [R, n]
    if key.shape[1] == 0:
        return np.zeros(key.shape[0], int)
    return 1 + np.count_nonzero(key[:, 1:] != key[:, :-1], axis=1)


def level_counts(n_particles: int, levels: int) -> np.ndarray:
    """``[levels]`` the counts a filter may hold: ``P / levels, ..., P`` (rounded up, at
    least 2)."""
    p, m = int(n_particles), max(int(levels), 1)
    return np.maximum(-(-np.arange(1, m + 1) * p // m), min(2, p))


def adapted_counts(shift_m: np.ndarray, draws: np.ndarray, n_particles: int, config) -> np.ndarray:
    """``[R]`` each filter's new count: the KLD bound (``config``:
    :class:`~icl_sumo.estimation.config.AdaptiveConfig`) of the bins occupied by
    ``shift_m[R, P, 2]`` at the posterior draws ``draws[R, P]`` (particle indices), rounded
    up to a level (:func:`level_counts`)."""
    r = np.arange(len(draws))[:, None]
    k = occupied_bins(np.asarray(shift_m)[r, draws], config.bin_m)
    n = kld_bound(k, config.epsilon, config.z_quantile)
    lv = level_counts(n_particles, config.levels)
    return lv[np.minimum(np.searchsorted(lv, n, side="left"), lv.size - 1)]


def scale_counts(dest: np.ndarray, count: np.ndarray, total: np.ndarray) -> np.ndarray:
    """``[T]`` the counts of triples ``(dest[T], count[T])`` (each destination's summing to
    one ``P``) scaled so that destination ``d``'s sum to ``total[d]``, by largest
    remainders (ties to the earlier triple); unchanged where ``total`` is that sum."""
    dest = np.asarray(dest, int)
    cnt = np.asarray(count, int)
    whole = np.bincount(dest, weights=cnt, minlength=len(total)).astype(np.int64)
    tot = np.asarray(total, np.int64)
    if np.array_equal(whole[dest], tot[dest]):
        return cnt
    exact = cnt * tot[dest] / np.maximum(whole[dest], 1)
    base = np.floor(exact).astype(np.int64)
    left = tot - np.bincount(dest, weights=base, minlength=len(tot)).astype(np.int64)
    # within each destination, the largest remainders first (stable: earlier triples first)
    order = np.lexsort((np.arange(dest.size), -(exact - base), dest))
    d_o = dest[order]
    first = np.r_[0, np.flatnonzero(d_o[1:] != d_o[:-1]) + 1]
    rank = np.arange(dest.size) - np.repeat(first, np.diff(np.r_[first, dest.size]))
    add = np.zeros(dest.size, np.int64)
    add[order] = rank < left[d_o]
    return base + add


def padded_slots(n: np.ndarray, n_particles: int) -> np.ndarray:
    """``[R, P]`` for rows of ``n[R]`` particles, slot ``j``'s source among them: ``j mod
    n`` (the slots past ``n`` hold copies)."""
    return np.arange(int(n_particles))[None, :] % np.maximum(np.asarray(n, int), 1)[:, None]


def stacked_slots(n: np.ndarray, n_particles: int) -> np.ndarray:
    """``[R, P]`` for rows of ``n[R]`` draws stacked flat (row after row), each slot's
    index among them: row ``r``'s offset plus :func:`padded_slots`."""
    n = np.asarray(n, int)
    return (np.cumsum(n) - n)[:, None] + padded_slots(n, n_particles)


def padded_log_weights(n: np.ndarray, n_particles: int) -> np.ndarray:
    """``[R, P]`` equal weights ``-log n`` on the first ``n[R]`` slots, ``-inf`` past them."""
    n = np.asarray(n, int)
    j = np.arange(int(n_particles))[None, :]
    return np.where(j < n[:, None], -np.log(np.maximum(n, 1))[:, None], -np.inf)
