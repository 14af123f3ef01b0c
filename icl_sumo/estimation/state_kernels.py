"""Compiled passes over the members' per-particle states (numba): the gathers after
resampling and fusion, and the road conditioning with the pairs' estimates.

Why hand-written: when a filter resamples or fuses, every one of its members' states
``mu[k, P, 2]`` and ``log_z[k, P]`` follows the filter's new ancestors. In numpy that is
a fancy-indexed copy out, a ``take_along_axis`` and a copy back for each array (four
passes over ``[pairs, P]`` with their temporaries); the loop below copies each pair's
row once, in place, one pair per task over the cores. The numpy form
(:func:`gather_particles_numpy`) is the reference the tests compare against (a copy:
the same values to the bit). The conditioning (:func:`condition_pairs`) is, in numpy,
about a dozen ``[pairs, P]`` temporaries per update for what is a few sums per pair; the
loop keeps them in registers, and :func:`condition_pairs_numpy` is its reference.
"""

from __future__ import annotations

import math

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

    ``mu[K, P, 2]``, ``log_z[K, P]`` float64 (or both float32: the stored states);
    ``anc[R, P]`` int. Other arrays take the numpy path (the same result).
    """
    pairs = np.asarray(pairs, np.int64)
    if pairs.size == 0:
        return
    anc_row = np.asarray(anc_row, np.int64)
    anc = np.ascontiguousarray(anc, np.int64)
    # the compiled loop does not check bounds: check them here (cheap, [n] and [R, P])
    k, p = mu.shape[:2]
    if (anc.ndim != 2 or anc.shape[1] != p or log_z.shape != (k, p) or anc_row.shape != pairs.shape
            or pairs.min() < 0 or pairs.max() >= k or anc_row.min() < 0 or anc_row.max() >= anc.shape[0]
            or (anc.size and (anc.min() < 0 or anc.max() >= p))):
        raise ValueError(f"gather_particles: indices out of range for states of shape {mu.shape}")
    ok = (mu.dtype in (np.float64, np.float32) and log_z.dtype == mu.dtype and mu.flags.c_contiguous
          and log_z.flags.c_contiguous and mu.ndim == 3 and mu.shape[2] == 2)
    if ok:
        _gather(mu, log_z, pairs, anc_row, anc)
    else:
        gather_particles_numpy(mu, log_z, pairs, anc_row, anc)


@njit(cache=True, nogil=True, parallel=True)
def _pair_slots(sh, frow, slot, out):
    for k in prange(frow.size):
        f = frow[k]
        m = slot[k]
        for p in range(sh.shape[1]):
            out[k, p, 0] = sh[f, p, m, 0]
            out[k, p, 1] = sh[f, p, m, 1]


def pair_slots(sh: np.ndarray, frow: np.ndarray, slot: np.ndarray) -> np.ndarray:
    """``sh[frow, :, slot]``: ``[K, P, 2]`` from per-filter values ``sh[F', P, M, 2]``, pair
    ``k`` reading filter ``frow[k]``'s slot ``slot[k]`` (the ``G C`` shifts of
    :func:`~icl_sumo.estimation.rbpf.road.pair_shift`). A copy, in one compiled
    pass per pair over the cores (numpy's fancy index reads the strided slots on one);
    the same values to the bit."""
    frow = np.asarray(frow, np.int64)
    slot = np.asarray(slot, np.int64)
    if (sh.ndim != 4 or sh.shape[3] != 2 or frow.shape != slot.shape or sh.dtype != np.float64
            or not sh.flags.c_contiguous):
        return sh[frow, :, slot]
    if frow.size and (frow.min() < 0 or frow.max() >= sh.shape[0] or slot.min() < 0 or slot.max() >= sh.shape[2]):
        raise ValueError(f"pair_slots: indices out of range for values of shape {sh.shape}")
    out = np.empty((frow.size, sh.shape[1], 2))
    _pair_slots(sh, frow, slot, out)
    return out


@njit(cache=True, nogil=True, parallel=True)
def _predicted(mu_src, log_z_src, src, rho, use_z, mu, log_z):
    for k in prange(src.size):
        j = src[k]
        if j < 0:
            continue  # a new pair: the zeros it was made with
        r = rho[k]
        for p in range(mu.shape[1]):
            mu[k, p, 0] = np.float64(mu_src[j, p, 0]) * r
            mu[k, p, 1] = np.float64(mu_src[j, p, 1]) * r
            log_z[k, p] = np.float64(log_z_src[j, p]) if use_z[k] else 0.0


def predicted_states_numpy(mu_src: np.ndarray, log_z_src: np.ndarray, src: np.ndarray, rho: np.ndarray,
                           use_z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The reference of :func:`predicted_states`."""
    k, p = src.size, mu_src.shape[1]
    mu, log_z = np.zeros((k, p, 2)), np.zeros((k, p))
    has = src >= 0
    mu[has] = mu_src[src[has]]
    log_z[has] = np.where(use_z[has][:, None], log_z_src[src[has]], 0.0)
    mu *= np.where(has, rho, 0.0)[:, None, None]
    return mu, log_z


def predicted_states(mu_src: np.ndarray, log_z_src: np.ndarray, src: np.ndarray, rho: np.ndarray,
                     use_z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The predicted per-particle states of ``K`` pairs from the stored ones, in one
    compiled pass per pair: ``mu[k] = rho[k] * mu_src[src[k]]`` and ``log_z[k] =
    log_z_src[src[k]]`` where ``use_z[k]`` (else 0), both zero for ``src[k] < 0`` (a new
    pair). ``mu_src[K', P, 2]``, ``log_z_src[K', P]`` (float64 or float32: the stored
    states); ``src, rho, use_z [K]``. Returns float64 ``(mu [K, P, 2], log_z [K, P])``.

    Why hand-written: in numpy this is a zeroed array, a fancy-indexed gather into it and
    a scaling pass, for each of the two (five passes over ``[K, P]``, the largest arrays
    of an update); the loop writes each value once. The same values to the bit as
    :func:`predicted_states_numpy`, the reference."""
    src = np.asarray(src, np.int64)
    k, p = src.size, mu_src.shape[1]
    if (src.size and src.max() >= mu_src.shape[0]) or log_z_src.shape != mu_src.shape[:2] or mu_src.shape[2:] != (2,) \
            or np.shape(rho) != (k,) or np.shape(use_z) != (k,):
        raise ValueError(f"predicted_states: indices or shapes do not fit stored states of shape {mu_src.shape}")
    ok = (mu_src.dtype in (np.float64, np.float32) and log_z_src.dtype == mu_src.dtype
          and mu_src.flags.c_contiguous and log_z_src.flags.c_contiguous)
    if not ok:
        return predicted_states_numpy(mu_src, log_z_src, src, rho, use_z)
    mu, log_z = np.zeros((k, p, 2)), np.zeros((k, p))
    _predicted(mu_src, log_z_src, src, np.ascontiguousarray(rho, np.float64), np.ascontiguousarray(use_z, np.bool_),
               mu, log_z)
    return mu, log_z


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _condition_pairs(w_f, pf, mu, cov, shift, ratio, sigma, normal, gc, standing, log_lik, split, fbase, use_split,
                     mu_store, cov_store, log_z_store, err, pcov):
    for k in prange(pf.size):
        f = pf[k]
        p_n = mu.shape[1]
        # nbar = sum_p w_p (ratio_p - 1) / sigma_p^2 n_p n_p^T
        n00 = 0.0
        n01 = 0.0
        n11 = 0.0
        for p in range(p_n):
            c = w_f[f, p] * (ratio[k, p] - 1.0) / (sigma[k, p] * sigma[k, p])
            nx = normal[k, p, 0]
            ny = normal[k, p, 1]
            n00 += c * nx * nx
            n01 += c * nx * ny
            n11 += c * ny * ny
        c00 = cov[k, 0, 0]
        c01 = cov[k, 0, 1]
        c10 = cov[k, 1, 0]
        c11 = cov[k, 1, 1]
        # C + C nbar C, symmetrised
        a00 = c00 * n00 + c01 * n01
        a01 = c00 * n01 + c01 * n11
        a10 = c10 * n00 + c11 * n01
        a11 = c10 * n01 + c11 * n11
        q00 = c00 + a00 * c00 + a01 * c10
        q01 = c01 + a00 * c01 + a01 * c11
        q10 = c10 + a10 * c00 + a11 * c10
        q11 = c11 + a10 * c01 + a11 * c11
        q01 = 0.5 * (q01 + q10)
        st = standing[k]
        # the state's fix-error share (the identity when it holds the fix error alone)
        b00 = 1.0
        b01 = 0.0
        b11 = 1.0
        if use_split:
            b00 = split[k, 0, 0]
            b01 = split[k, 0, 1]
            b11 = split[k, 1, 1]
        # the pair's estimates: mean fix error, and the position's spread over the particles
        ex = 0.0
        ey = 0.0
        mx = 0.0
        my = 0.0
        for p in range(p_n):
            wp = w_f[f, p]
            ux = mu[k, p, 0] - shift[k, p, 0]
            uy = mu[k, p, 1] - shift[k, p, 1]
            ex += wp * ux
            ey += wp * uy
            if use_split:
                mx += wp * (gc[k, p, 0] + b00 * ux + b01 * uy)
                my += wp * (gc[k, p, 1] + b01 * ux + b11 * uy)
            else:
                mx += wp * (gc[k, p, 0] + ux)
                my += wp * (gc[k, p, 1] + uy)
            if st:
                mu_store[k, p, 0] = mu[k, p, 0]
                mu_store[k, p, 1] = mu[k, p, 1]
                log_z_store[k, p] = log_lik[k, p]
            else:
                mu_store[k, p, 0] = ux
                mu_store[k, p, 1] = uy
                log_z_store[k, p] = 0.0
        s00 = 0.0
        s01 = 0.0
        s11 = 0.0
        for p in range(p_n):
            wp = w_f[f, p]
            if use_split:
                ux = mu[k, p, 0] - shift[k, p, 0]
                uy = mu[k, p, 1] - shift[k, p, 1]
                dx = gc[k, p, 0] + b00 * ux + b01 * uy - mx
                dy = gc[k, p, 1] + b01 * ux + b11 * uy - my
            else:
                dx = gc[k, p, 0] + mu[k, p, 0] - shift[k, p, 0] - mx
                dy = gc[k, p, 1] + mu[k, p, 1] - shift[k, p, 1] - my
            s00 += wp * dx * dx
            s01 += wp * dx * dy
            s11 += wp * dy * dy
        if use_split:  # the fix error's part: A mu, and R - A S A + A Q A (fbase = R - A S A)
            e0 = b00 * ex + b01 * ey
            ey = b01 * ex + b11 * ey
            ex = e0
            t00 = b00 * q00 + b01 * q01
            t01 = b00 * q01 + b01 * q11
            t10 = b01 * q00 + b11 * q01
            t11 = b01 * q01 + b11 * q11
            f00 = fbase[k, 0, 0] + t00 * b00 + t01 * b01
            f01 = fbase[k, 0, 1] + t00 * b01 + t01 * b11
            f10 = fbase[k, 1, 0] + t10 * b00 + t11 * b01
            f11 = fbase[k, 1, 1] + t10 * b01 + t11 * b11
            f01 = 0.5 * (f01 + f10)
        else:
            f00 = q00
            f01 = q01
            f11 = q11
        err[k, 0] = ex
        err[k, 1] = ey
        pcov[k, 0, 0] = s00 + f00
        pcov[k, 0, 1] = s01 + f01
        pcov[k, 1, 0] = s01 + f01
        pcov[k, 1, 1] = s11 + f11
        if st:
            cov_store[k, 0, 0] = c00
            cov_store[k, 0, 1] = c01
            cov_store[k, 1, 0] = c10
            cov_store[k, 1, 1] = c11
        else:
            cov_store[k, 0, 0] = q00
            cov_store[k, 0, 1] = q01
            cov_store[k, 1, 0] = q01
            cov_store[k, 1, 1] = q11


def condition_pairs(w_f, pf, mu, cov, meas, gc, standing, out=None, split=None):
    """The members' fix-error states conditioned on their road measurement, what is stored
    of them, and each pair's estimates, in one compiled pass per pair (no ``[K, P]``
    temporaries).

    ``w_f[F, P]`` the filters' posterior weights, ``pf[K]`` each pair's filter row;
    ``mu[K, P, 2]``, ``cov[K, 2, 2]`` the predicted states; ``meas`` the pairs'
    :class:`.mapmatch.RoadMeasurement`; ``gc[K, P, 2]`` ``G_i C_p``; ``standing[K]``.
    The conditioned state is ``mu - shift`` and ``C + C nbar C`` (symmetrised) with
    ``nbar = sum_p w_p (var_ratio_p - 1) / sigma_p^2 n_p n_p^T``; a standing member
    stores its predicted state and this update's log-likelihood (the next ratio's
    denominator), a moving one its conditioned state and 0. Returns ``(mu_store [K, P, 2],
    cov_store [K, 2, 2], log_z_store [K, P], err [K, 2], pcov [K, 2, 2])`` with ``err`` the
    weighted mean conditioned fix error and ``pcov`` the covariance of the pair's position
    (the particles' weighted spread of ``G_i C_p + mu_p`` plus the conditioned ``C``).
    ``out``: the five arrays to write them to (C-contiguous float64 of those shapes, e.g.
    views of larger ones; ``mu_store`` and ``log_z_store`` may be float32: rounded as
    written), else new ones. ``split``: ``(A [K, 2, 2], fbase [K, 2, 2])`` when the states
    hold the fix error and the map's offset as their sum (:func:`.rbpf.pairs.fix_share`):
    the estimates are then the fix error's part, ``err = A mean(mu)``, the spread of ``G_i
    C_p + A mu_p`` and ``fbase + A C' A`` with ``fbase = R - A S A``. :func:`condition_pairs_numpy` is the reference (equal to rounding: sums in another
    order).
    """
    k, p = mu.shape[:2]
    shapes = {"mu": (mu.shape, (k, p, 2)), "cov": (np.shape(cov), (k, 2, 2)), "shift_m": (np.shape(meas.shift_m), (k, p, 2)),
              "normal": (np.shape(meas.normal), (k, p, 2)), "var_ratio": (np.shape(meas.var_ratio), (k, p)),
              "sigma_m": (np.shape(meas.sigma_m), (k, p)), "log_lik": (np.shape(meas.log_lik), (k, p)),
              "gc": (np.shape(gc), (k, p, 2)), "standing": (np.shape(standing), (k,)), "pf": (np.shape(pf), (k,))}
    bad = [f"{n} {got}" for n, (got, want) in shapes.items() if tuple(got) != want]
    if bad or np.shape(w_f)[1:] != (p,) or (k and (np.min(pf) < 0 or np.max(pf) >= np.shape(w_f)[0])):
        raise ValueError(f"condition_pairs: shapes do not fit {k} pairs x {p} particles: {', '.join(bad) or 'w_f / pf'}")
    want = ((k, p, 2), (k, 2, 2), (k, p), (k, 2), (k, 2, 2))
    if out is None:
        outs = tuple(np.empty(w) for w in want)
    else:
        outs = tuple(out)
        kinds = ((np.float64, np.float32), (np.float64,), (np.float64, np.float32), (np.float64,), (np.float64,))
        if len(outs) != 5 or any(o.shape != w or o.dtype not in k or not o.flags.c_contiguous
                                 for o, w, k in zip(outs, want, kinds)):
            raise ValueError("condition_pairs: out must be five C-contiguous arrays of shapes " + str(want) +
                             ", float64 (the stored mu and log_z may be float32)")
    c = np.ascontiguousarray
    if split is None:
        a_s = f_s = np.zeros((0, 2, 2))
    else:
        a_s, f_s = (c(x, np.float64) for x in split)
        if a_s.shape != (k, 2, 2) or f_s.shape != (k, 2, 2):
            raise ValueError(f"condition_pairs: split must be two [{k}, 2, 2] arrays")
    _condition_pairs(c(w_f, np.float64), c(pf, np.int64), c(mu, np.float64), c(cov, np.float64),
                     c(meas.shift_m, np.float64), c(meas.var_ratio, np.float64), c(meas.sigma_m, np.float64),
                     c(meas.normal, np.float64), c(gc, np.float64), c(standing, np.bool_), c(meas.log_lik, np.float64),
                     a_s, f_s, split is not None, *outs)
    return outs


def condition_pairs_numpy(w_f, pf, mu, cov, meas, gc, standing, out=None, split=None):
    """The numpy form of :func:`condition_pairs` (the reference; ``out`` is not used: it
    returns its own arrays)."""
    w = w_f[pf]  # [K, P] posterior weights of each pair's filter
    mu_post = mu - meas.shift_m
    coef = w * (meas.var_ratio - 1.0) / meas.sigma_m**2
    nbar = np.swapaxes(meas.normal * coef[..., None], 1, 2) @ meas.normal  # [K, 2, 2]
    cov_post = cov + cov @ nbar @ cov
    cov_post = 0.5 * (cov_post + np.swapaxes(cov_post, 1, 2))
    st = np.asarray(standing, bool)
    mu_store = np.where(st[:, None, None], mu, mu_post)
    cov_store = np.where(st[:, None, None], cov, cov_post)
    log_z = np.where(st[:, None], meas.log_lik, 0.0)
    if split is None:
        err, pcov = pair_moments(w, gc, mu_post, cov_post)
    else:  # the fix error's part of the held sum
        a, fbase = split
        err, pcov = pair_moments(w, gc, mu_post @ a, fbase + a @ cov_post @ a)  # (a symmetric)
    return mu_store, cov_store, log_z, err, pcov


def pair_moments(w: np.ndarray, gc: np.ndarray, mu: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pairs' estimates (numpy): ``err[K, 2]`` the weighted mean fix error ``sum_p w_p
    mu_p`` and ``pcov[K, 2, 2]`` the covariance of the position, the particles' weighted
    spread of ``gc_p + mu_p`` plus ``cov``. ``w[K, P]``, ``gc, mu [K, P, 2]``, ``cov[K, 2,
    2]``."""
    dev = gc + mu
    mean = np.einsum("kp,kpi->ki", w, dev)
    d = dev - mean[:, None, :]
    pcov = np.swapaxes(d * w[..., None], 1, 2) @ d + cov  # batched matmul, not a 3-operand einsum
    return np.einsum("kp,kpi->ki", w, mu), pcov


@njit(cache=True, nogil=True)
def _compact(a2d, src):
    for i in range(src.size):
        j = src[i]
        if j != i:
            for c in range(a2d.shape[1]):
                a2d[i, c] = a2d[j, c]


def compact_rows(a: np.ndarray, src: np.ndarray) -> np.ndarray:
    """``a[src]`` for strictly increasing ``src``, made in place: row ``src[i]`` moves to row
    ``i`` (``src[i] >= i``, so no row is overwritten before it is read) and the first
    ``len(src)`` rows are returned as a view, with no copy of the array's size (the
    stored member states are hundreds of MB at penetration 1.0). ``a`` is changed; arrays
    that are not C-contiguous, or ``src`` that is not increasing, get ``a[src]``."""
    src = np.asarray(src, np.int64)
    n = src.size
    if (not a.flags.c_contiguous or a.ndim == 0 or (n and (src[0] < 0 or src[-1] >= a.shape[0]))
            or (n > 1 and not np.all(src[1:] > src[:-1]))):
        return a[src]
    if n and a.size:
        _compact(a.reshape(a.shape[0], -1), src)
    return a[:n]


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def neighbour_counts(starts, order, x, y, cos_h, sin_h, gaussian, inv_len, out):
    """The count of :func:`icl_sumo.estimation.rbpf.pairs.map_neighbour_counts` in one pass
    per filter: filter ``f``'s pairs are ``order[starts[f]:starts[f + 1]]``; for each pair
    ``k`` of it ``out[k] = sum_j w(|x_k - x_j| inv_len) cos^2(h_k - h_j)`` over its pairs
    ``j`` (itself included), ``w(r) = exp(-r^2 / 2)`` (``gaussian``) or ``exp(-r)``;
    ``cos(h_k - h_j) = cos_h_k cos_h_j + sin_h_k sin_h_j`` (no trigonometry per pair of
    pairs); a NaN direction counts whole, a NaN position is not counted (as the padded
    numpy form's ``nansum``). Filters in parallel; no ``[F, M, M]`` block."""
    for f in prange(starts.size - 1):
        a = starts[f]
        m = starts[f + 1] - a
        fx = np.empty(m)  # the filter's pairs, contiguous
        fy = np.empty(m)
        fc = np.empty(m)
        fs = np.empty(m)
        for i in range(m):
            k = order[a + i]
            fx[i] = x[k]
            fy[i] = y[k]
            fc[i] = cos_h[k]
            fs[i] = sin_h[k]
        for i in range(m):
            tot = 0.0
            for j in range(m):
                ex = fx[i] - fx[j]
                ey = fy[i] - fy[j]
                r2 = (ex * ex + ey * ey) * (inv_len * inv_len)
                w = math.exp(-0.5 * r2) if gaussian else math.exp(-math.sqrt(r2))
                al = fc[i] * fc[j] + fs[i] * fs[j]
                w = w * (al * al if al == al else 1.0)  # a NaN direction: whole
                tot += w if w == w else 0.0  # a NaN position: not counted
            out[order[a + i]] = tot
