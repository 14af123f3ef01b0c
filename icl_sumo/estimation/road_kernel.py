"""Compiled road measurement (numba): the arithmetic of :func:`.mapmatch.road_measurement`
after the lane query, fused into one pass over the positions.

Why hand-written: per position the measurement needs the lane normal (a cosine and a
sine), the standard deviation across the lane, two normal CDFs, two Gaussian densities,
the truncated moments and a logarithm. In numpy each of these is a pass over ``[K, P]``
arrays with its own temporaries (about 40 of them per update); here one loop keeps them
in registers. The numpy form in :mod:`.mapmatch` stays the reference: the tests compare
the two (equal to rounding: ``exp``, ``log`` and ``erf`` come from the C library here and
from numpy's / scipy's own implementations there).
"""

from __future__ import annotations

# error_model="numpy": a division by zero gives inf / NaN as numpy's does (no exception)
import math

import numpy as np
from numba import njit, prange

from ..network.lane_kernels import CELL_M, gather_rows, interleaved, interleaved_span, nearest_in_group
from .float32_math import F, exp32, log32

_SQRT1_2 = 0.7071067811865476
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
_DEG = math.pi / 180.0


@njit(cache=True, nogil=True, error_model="numpy")
def _ndtr(a):
    """Standard normal CDF, in the form of cephes' ``ndtr`` (scipy): erf near 0, erfc in
    the tails (no cancellation)."""
    # far tails: the value the formula gives (1, or below the smallest normal double),
    # without the C library's slow underflow path (it costs more than the whole rest)
    if a > 9.0:
        return 1.0
    if a < -38.0:
        return 0.0
    x = a * _SQRT1_2
    z = abs(x)
    if z < _SQRT1_2:
        return 0.5 + 0.5 * math.erf(x)
    y = 0.5 * math.erfc(z)
    return 1.0 - y if x > 0.0 else y


@njit(cache=True, nogil=True, error_model="numpy")
def _gauss(a):
    """The standard normal density; 0 where it underflows (the slow path of ``exp``)."""
    e = 0.5 * a * a
    return 0.0 if e > 700.0 else math.exp(-e) * _INV_SQRT_2PI


@njit(cache=True, nogil=True, error_model="numpy")
def _normal_pdf(d, var):
    """The density of ``N(0, var)`` at ``d``; 0 where it underflows."""
    e = 0.5 * d * d / var
    return 0.0 if e > 700.0 else math.exp(-e) / math.sqrt(2.0 * math.pi * var)


@njit(cache=True, nogil=True, error_model="numpy")
def _mixture_terms(d, var, w, map2, keep2, eps, off2):
    """The lane-keeping mixture for one position (:func:`.mapmatch.lane_keeping_moments`,
    the reference): its lateral offset ``y ~ N(d, var)`` and the car ``u`` from the mapped
    centre line, ``u ~ N(0, keep2 + map2)`` with weight ``1 - eps`` (in its lane) or ``N(0,
    off2 + map2)`` with weight ``eps`` (off it). Returns ``(lik, m, ratio)``: the density of
    ``y - u = 0`` times the lane width ``w`` (1 for a car spread evenly over its lane), the
    mean of ``y`` given it, its variance over ``var`` (each component a Kalman step, the
    mixture moment-matched; at most 1)."""
    s_in = var + map2 + keep2
    s_off = var + map2 + off2
    a_in = (1.0 - eps) * _normal_pdf(d, s_in)
    a_off = eps * _normal_pdf(d, s_off) if eps > 0.0 else 0.0
    tot = a_in + a_off
    if not (tot > 0.0) or not (var > 0.0):
        return w * tot, d, 1.0
    r = a_in / tot
    k_in = var / s_in
    k_off = var / s_off
    m_in = d * (1.0 - k_in)
    m_off = d * (1.0 - k_off)
    m = r * m_in + (1.0 - r) * m_off
    v = r * (var * (1.0 - k_in) + m_in * m_in) + (1.0 - r) * (var * (1.0 - k_off) + m_off * m_off) - m * m
    return w * tot, m, min(max(v / var, 1e-6), 1.0)


@njit(cache=True, nogil=True, error_model="numpy")
def _terms(ln, d, nx, ny, w, cxx, cxy, cyx, cyy, floor, min2, map2, gauss=0, keep2=0.0, eps=0.0, off2=0.0):
    """The measurement of one position: lane ``ln`` (-1: none), lateral offset ``d`` (0 if
    none), lane normal ``(nx, ny)``, lane width ``w``, covariance ``[[cxx, cxy], [cyx,
    cyy]]``, the map's lateral error variance ``map2``; ``gauss``: 1 the lane-keeping
    mixture (:func:`_mixture_terms`, with ``keep2, eps, off2``), 0 the paper's in-lane
    probability (uniform over the lane). Returns ``(log_lik, shift_x, shift_y, var_ratio,
    sigma, gain)``. Scalars in and out: a call with arrays would count references per
    position."""
    c = -nx
    s_ = ny
    var = cxx * c * c - 2.0 * cxy * s_ * c + cyy * s_ * s_
    var = min2 if var <= min2 else var  # a NaN variance stays NaN, as np.maximum keeps it
    if gauss:
        lik, m, rt = _mixture_terms(d, var, w, map2, keep2, eps, off2)
        s = math.sqrt(var)
        lik = lik if ln >= 0 else 0.0
        if lik > floor:
            g = (m - d) / var
            return math.log(lik), (cxx * nx + cxy * ny) * g, (cyx * nx + cyy * ny) * g, rt, s, g
        return math.log(floor if lik <= floor else lik), 0.0, 0.0, 1.0, s, 0.0
    if map2 > 0.0:
        var = var + map2
    s = math.sqrt(var)
    half = 0.5 * w
    ad = abs(d)
    z = _ndtr((half - ad) / s) - _ndtr((-half - ad) / s)
    m = d
    rt = 1.0
    if z > 1e-12:
        a = (-half - d) / s
        b = (half - d) / s
        pa = _gauss(a)
        pb = _gauss(b)
        q = (pa - pb) / z
        m = d + s * q
        rt = 1.0 + (a * pa - b * pb) / z - q * q
        rt = min(max(rt, 1e-6), 1.0)
    lik = z if ln >= 0 else 0.0
    if lik > floor:
        g = (m - d) / (s * s)
        return math.log(lik), (cxx * nx + cxy * ny) * g, (cyx * nx + cyy * ny) * g, rt, s, g
    # not above the floor: the floor's log (a NaN likelihood stays NaN, as np.maximum keeps it)
    return math.log(floor if lik <= floor else lik), 0.0, 0.0, 1.0, s, 0.0


@njit(cache=True, nogil=True, error_model="numpy")
def mixture_pass32(d, var, width, n, lc_in, lc_off, map2, keep2, off2, log_floor, log_lik, gain, ratio, sigma):
    """:func:`_mixture_terms` (with the floor of :func:`_terms`) for points ``0 <= i < n``
    of float32 arrays, in float32 and without branches or C-library calls, so that the
    loop runs 8 points at a time: the two components in the log domain (``la, lb``, their
    log-sum with one :func:`.float32_math.exp32` and one ``log32``; no underflow to a
    zero likelihood), the variance as the components' spread plus the square of their
    means' difference (``r (1 - r) (m_in - m_off)^2``: no cancellation). ``d``: lateral
    offset; ``var``: the variance across the lane (at least the floor's); ``width``: the
    lane width, 0 where there is no lane (the floor); ``lc_in = log((1 - eps) /
    sqrt(2 pi))``, ``lc_off = log(eps / sqrt(2 pi))`` (below -1e30 when ``eps = 0``).
    Writes ``log_lik`` (``max(log(w tot), log_floor)``), ``gain`` ((m - d) / var, 0 at the
    floor), ``ratio`` (in [1e-6, 1], 1 at the floor) and ``sigma`` (sqrt(var)). Agrees with
    the float64 form to about 1e-6 of each value (tests)."""
    lc_in = F(lc_in)
    lc_off = F(lc_off)
    map2 = F(map2)
    keep2 = F(keep2)
    off2 = F(off2)
    log_floor = F(log_floor)
    one = F(1.0)
    half = F(0.5)
    for i in range(n):
        dd = d[i]
        v = var[i]
        w = width[i]
        si = v + map2 + keep2
        so = v + map2 + off2
        d2 = dd * dd
        la = lc_in - half * log32(si) - half * d2 / si
        lb = lc_off - half * log32(so) - half * d2 / so
        hi = max(la, lb)
        e = exp32(-abs(la - lb))  # the smaller component over the larger, in (0, 1]
        lt = hi + log32(one + e)
        inv = one / (one + e)
        r = inv if la >= lb else e * inv  # the in-lane component's share
        ki = v / si
        ko = v / so
        mi = dd * (one - ki)
        mo = dd * (one - ko)
        md = -dd * (r * ki + (one - r) * ko)  # m - d, without the cancellation of m - d
        dm = mi - mo
        vv = r * (v * (one - ki)) + (one - r) * (v * (one - ko)) + r * (one - r) * dm * dm
        ll = lt + log32(max(w, F(1e-30)))
        use = (ll > log_floor) and (w > F(0.0))
        log_lik[i] = ll if use else log_floor
        gain[i] = md / v if use else F(0.0)
        ratio[i] = min(max(vv / v, F(1e-6)), one) if use else one
        sigma[i] = np.sqrt(v)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _put(o, t, nx, ny, ln, log_lik, shift, normal, ratio, sigma, gain, lane_out):
    """Write one position's terms ``t`` (:func:`_terms`), normal and lane to output row ``o``."""
    log_lik[o] = t[0]
    shift[o, 0] = t[1]
    shift[o, 1] = t[2]
    ratio[o] = t[3]
    sigma[o] = t[4]
    gain[o] = t[5]
    normal[o, 0] = nx
    normal[o, 1] = ny
    lane_out[o] = ln


@njit(cache=True, nogil=True, error_model="numpy")
def road_terms(lane, lateral, heading, width, dest, cov, inner, floor, min_sigma, map_sigma, gauss, keep_sigma,
               eps, off_sigma, log_lik, shift, normal, ratio, sigma, gain, lane_out):
    """The measurement from a lane query's fields, per position ``i`` (arrays ``[n]``):
    lane index (-1: none), signed lateral offset (NaN: none), lane heading [deg] (NaN:
    none), lane width (NaN: none). Output row ``dest[i]``, covariance ``cov[dest[i] //
    inner]`` (``cov[R, 2, 2]``). Outputs as :class:`.mapmatch.RoadMeasurement` defines
    them (``lane_out``: the lane). ``gauss, keep_sigma, eps, off_sigma``: the lateral
    model (:func:`_terms`)."""
    min2 = min_sigma * min_sigma
    map2 = map_sigma * map_sigma
    keep2 = keep_sigma * keep_sigma
    off2 = off_sigma * off_sigma
    for i in range(lane.size):
        hd = heading[i]
        h = (0.0 if math.isnan(hd) else hd) * _DEG
        dd = lateral[i]
        w = width[i]
        o = dest[i]
        r = o // inner
        nx = -math.cos(h)
        ny = math.sin(h)
        t = _terms(lane[i], 0.0 if math.isnan(dd) else dd, nx, ny, 1.0 if math.isnan(w) else w,
                   cov[r, 0, 0], cov[r, 0, 1], cov[r, 1, 0], cov[r, 1, 1], floor, min2, map2, gauss, keep2, eps, off2)
        _put(o, t, nx, ny, lane[i], log_lik, shift, normal, ratio, sigma, gain, lane_out)


@njit(cache=True, nogil=True, inline="always")
def _row_of(o, inner, r, lo, hi):
    """``(row, lo, hi)`` of output ``o``, rows of ``inner`` outputs: the last row ``r`` with
    its span ``[lo, hi)`` when ``o`` is in it, else ``o // inner`` (points come in runs of
    one row, so the integer division, tens of cycles, is once a run)."""
    if o < lo or o >= hi:
        r = o // inner
        lo = r * inner
        hi = lo + inner
    return r, lo, hi


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _lane_fields(x, y, bs, d2, lim, ax, ay, dx, dy, seg_lane, seg_nx, seg_ny, seg_width):
    """The lane fields of point ``(x, y)`` whose nearest segment is ``bs`` at squared
    distance ``d2`` (:func:`icl_sumo.network.lanes.LaneMap._fields`' arithmetic): ``(lane,
    signed lateral offset, normal x, normal y, width)``; no lane (-1, 0, -1, 0, 1) when
    there is no segment within ``lim``."""
    dist = math.sqrt(d2)
    if bs >= 0 and dist <= lim:
        cross = dx[bs] * (y - ay[bs]) - dy[bs] * (x - ax[bs])
        return seg_lane[bs], (-dist if cross < 0 else dist), seg_nx[bs], seg_ny[bs], seg_width[bs]
    return -1, 0.0, -1.0, 0.0, 1.0


@njit(cache=True, nogil=True, error_model="numpy")
def _measure32(px, py, n, sg, d2, dest, lim, ax, ay, dx, dy, seg_lane, seg_nx, seg_ny, seg_width, cov, cov_inner,
               floor, min2, map2, keep2, eps, off2, log_lik, shift, normal, ratio, sigma, gain, lane_out):
    """One group's measurement in float32 (:func:`measure_groups`' ``float32`` path): the
    lane fields and the variance across the lane per point in float64 (as
    :func:`_terms`), the mixture's terms by :func:`mixture_pass32` over the group, then the
    shift ``P n g`` in float64 into output rows ``dest``. A point whose variance is not
    finite and positive goes through :func:`_terms` (a NaN stays NaN, as in the
    reference)."""
    fd = np.empty(n, np.float32)
    fv = np.empty(n, np.float32)
    fw = np.empty(n, np.float32)
    ll = np.empty(n, np.float32)
    gg = np.empty(n, np.float32)
    rr = np.empty(n, np.float32)
    ss = np.empty(n, np.float32)
    odd = np.zeros(n, np.bool_)
    row = np.empty(n, np.int64)
    lo = 0  # the covariance row of the last point and its span of outputs [lo, hi) (_row_of)
    hi = 0
    r = 0
    for i in range(n):
        o = dest[i]
        r, lo, hi = _row_of(o, cov_inner, r, lo, hi)
        row[i] = r
        ln, d, nx, ny, w = _lane_fields(px[i], py[i], sg[i], d2[i], lim, ax, ay, dx, dy, seg_lane, seg_nx, seg_ny,
                                        seg_width)
        c = -nx
        var = cov[r, 0, 0] * c * c - 2.0 * cov[r, 0, 1] * ny * c + cov[r, 1, 1] * ny * ny
        var = min2 if var <= min2 else var
        normal[o, 0] = nx
        normal[o, 1] = ny
        lane_out[o] = ln
        fd[i] = d
        fv[i] = var
        fw[i] = w if ln >= 0 else 0.0
        if not (math.isfinite(var) and var > 0.0):  # (no floor: min_sigma 0) the float64 form's inf / NaN
            odd[i] = True
            fv[i] = 1.0
            t = _terms(ln, d, nx, ny, w, cov[r, 0, 0], cov[r, 0, 1], cov[r, 1, 0], cov[r, 1, 1], floor, min2, map2,
                       1, keep2, eps, off2)
            _put(o, t, nx, ny, ln, log_lik, shift, normal, ratio, sigma, gain, lane_out)
    c0 = 1.0 / math.sqrt(2.0 * math.pi)
    lc_in = math.log((1.0 - eps) * c0)
    lc_off = math.log(eps * c0) if eps > 0.0 else -1e37
    mixture_pass32(fd, fv, fw, n, lc_in, lc_off, map2, keep2, off2, math.log(floor), ll, gg, rr, ss)
    for i in range(n):
        if odd[i]:
            continue
        o = dest[i]
        r = row[i]
        nx = normal[o, 0]
        ny = normal[o, 1]
        g = np.float64(gg[i])
        log_lik[o] = ll[i]
        shift[o, 0] = (cov[r, 0, 0] * nx + cov[r, 0, 1] * ny) * g
        shift[o, 1] = (cov[r, 1, 0] * nx + cov[r, 1, 1] * ny) * g
        ratio[o] = rr[i]
        sigma[o] = ss[i]
        gain[o] = g


@njit(cache=True, nogil=True, error_model="numpy", parallel=True)
def measure_groups(qx, qy, rows, inner, g0, g1, c0, c1, cand, ax, ay, dx, dy, inv_len2, seg_lane, seg_nx, seg_ny,
                   seg_width, lim, cov, cov_inner, floor, min_sigma, map_sigma, gauss, keep_sigma, eps, off_sigma,
                   log_lik, shift, normal, ratio, sigma, gain, lane_out, threads, float32=0):
    """The lane query and the measurement in one pass: for each group ``j`` its points, the
    finite ones of the rows ``rows[g0[j]:g1[j]]`` (row ``i``: the flat points ``i * inner ..
    i * inner + inner - 1`` of ``qx, qy`` and of the outputs; ``inner = 1``: ``rows`` are
    points), against its candidate segments ``cand[c0[j]:c1[j]]`` (ascending: the lowest
    index wins exact ties), the nearest within ``lim``
    (:func:`icl_sumo.network.lane_kernels.nearest_in_group`, the arithmetic of
    :func:`icl_sumo.network.lanes._foot_d2` and ``_fields``), then :func:`road_terms`'
    measurement with covariance ``cov[o // cov_inner]`` for output row ``o``. Segment
    columns as :attr:`icl_sumo.network.lanes.LaneMap.kernel_columns`. Non-finite points
    are left as they are. Groups run in parallel on ``threads`` threads, interleaved
    (:func:`icl_sumo.network.lane_kernels.interleaved`; each output row is written by one
    group). ``float32 = 1`` with the lane-keeping mixture (``gauss = 1``): the terms in
    float32 by :func:`mixture_pass32`, 8 points at a time (the lane query, the variance
    across the lane and the shift stay float64)."""
    min2 = min_sigma * min_sigma
    map2 = map_sigma * map_sigma
    keep2 = keep_sigma * keep_sigma
    off2 = off_sigma * off_sigma
    per, nt = interleaved_span(g0.size, threads)
    for jj in prange(per * nt):  # the groups interleaved over the threads (their sizes differ)
        j = interleaved(jj, per, nt)
        if j >= g0.size:
            continue
        i0, i1 = g0[j], g1[j]
        cap = (i1 - i0) * inner
        px = np.empty(cap)  # the group's points, gathered here (no copy of all points outside)
        py = np.empty(cap)
        dest = np.empty(cap, np.int64)
        n = gather_rows(qx, qy, rows, inner, i0, i1, px, py, dest)
        d2 = np.empty(n)
        sg = np.empty(n, np.int64)
        tt = np.empty(n)
        nearest_in_group(px, py, 0, n, c0[j], c1[j], cand, ax, ay, dx, dy, inv_len2, CELL_M, d2, sg, tt)
        if float32 and gauss:
            _measure32(px, py, n, sg, d2, dest, lim, ax, ay, dx, dy, seg_lane, seg_nx, seg_ny, seg_width, cov,
                       cov_inner, floor, min2, map2, keep2, eps, off2, log_lik, shift, normal, ratio, sigma, gain,
                       lane_out)
            continue
        lo = 0  # as in _measure32: one integer division per run of a covariance row
        hi = 0
        r = 0
        for i in range(n):
            o = dest[i]
            r, lo, hi = _row_of(o, cov_inner, r, lo, hi)
            ln, d, nx, ny, w = _lane_fields(px[i], py[i], sg[i], d2[i], lim, ax, ay, dx, dy, seg_lane, seg_nx, seg_ny,
                                            seg_width)
            t = _terms(ln, d, nx, ny, w, cov[r, 0, 0], cov[r, 0, 1], cov[r, 1, 0], cov[r, 1, 1], floor, min2, map2,
                       gauss, keep2, eps, off2)
            _put(o, t, nx, ny, ln, log_lik, shift, normal, ratio, sigma, gain, lane_out)


def shared_rows(cov_m2: np.ndarray, shape: tuple) -> tuple[np.ndarray, int]:
    """``(rows[R, 2, 2], inner)`` for covariances ``cov_m2[..., 2, 2]`` broadcast against
    positions of ``shape``: the trailing position axes along which the covariance does not
    change (broadcast, stride 0) become ``inner`` (position ``i`` of the flat positions
    uses ``rows[i // inner]``), so one covariance per vehicle shared by its particles is
    not copied per particle."""
    cb = np.broadcast_to(np.asarray(cov_m2, float), tuple(shape) + (2, 2))
    nd = len(shape)
    m = 0
    while m < nd and cb.strides[nd - 1 - m] == 0:
        m += 1
    rows = cb[(slice(None),) * (nd - m) + (0,) * m]
    inner = int(np.prod(shape[nd - m:], dtype=np.int64)) if m else 1
    return np.ascontiguousarray(rows).reshape(-1, 2, 2), max(inner, 1)
