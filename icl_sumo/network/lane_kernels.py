"""Compiled inner loop of the grouped lane query (numba).

Why hand-written: the grouped query scores every point of a vehicle's particle cloud
against that vehicle's candidate segments. In numpy that is a ``[points, candidates, 5]``
gather and five temporaries of that size per block; the loop below keeps one point's
best segment in registers and touches each candidate row once, with the arithmetic of
:func:`icl_sumo.network.lanes._foot_d2` in the same order (IEEE double, no fast-math, so
the distances are the same to the bit and the lowest-index tie rule is kept). The numpy
path (:meth:`LaneMap._score_blocks`) stays the reference the tests compare against.

A vehicle's candidate list covers its whole cloud (every filter's particles, metres
apart), so most candidates are far from any one point. :func:`nearest_in_group` bins the
cloud into cells first and scores each cell's points only against the candidates that
can be nearest to some point of the cell (an exact bound, below), which is what makes
the loop cost about two segments per point instead of the list's length. Groups are
independent, so the loops over groups run on every core (``prange``; each point's
answer does not depend on the thread that computes it). numba hands each thread one
contiguous run of a loop's iterations, and the groups differ in size (a vehicle's
points are its particles in every filter it is in), so the loops take the groups
interleaved (:func:`interleaved`: thread ``t`` gets groups ``t, t + T, ...``): one
block at penetration 1.0 took 121 ms in order and 92 ms interleaved on two threads, the
same answers.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# cells of the pruning (m): small against the 3 m between lane centre lines, large against
# the 5-20 cm between the particles of one filter
CELL_M = 1.0


@njit(cache=True, nogil=True)
def interleaved_span(n, threads):
    """``(per, threads)`` of the interleaved loop over ``n`` groups on ``threads`` threads
    (``numba.get_num_threads()``, passed in by the caller: read inside a compiled function
    it would keep the function from being cached): ``prange(per * threads)`` with
    :func:`interleaved`."""
    t = max(threads, 1)
    return (n + t - 1) // t, t


@njit(cache=True, nogil=True, inline="always")
def interleaved(jj, per, threads):
    """The group of iteration ``jj`` of ``prange(per * threads)``: the thread that runs
    iterations ``t * per .. (t + 1) * per - 1`` takes groups ``t, t + threads, ...`` (may
    be ``>= n``: skip it), so that neighbouring groups, of similar sizes, go to different
    threads. Each group is still taken once."""
    return (jj % per) * threads + jj // per


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _foot_d2(qx, qy, s, ax, ay, dx, dy, inv_len2):
    """Squared distance of ``(qx, qy)`` to segment ``s`` and the foot parameter ``t`` in
    [0, 1] (the arithmetic of :func:`icl_sumo.network.lanes._foot_d2`, in its order)."""
    ex = qx - ax[s]
    ey = qy - ay[s]
    sdx = dx[s]
    sdy = dy[s]
    t = min(max((ex * sdx + ey * sdy) * inv_len2[s], 0.0), 1.0)
    ex = ex - t * sdx
    ey = ey - t * sdy
    return ex * ex + ey * ey, t


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def nearest_candidate(qx, qy, a, b, cand, ax, ay, dx, dy, inv_len2):
    """The nearest of the candidate segments ``cand[a:b]`` (ascending: the lowest index
    wins exact ties) to the point ``(qx, qy)``: ``(squared distance, segment, foot t)``,
    segment -1 when there is no candidate. Segment arrays ``ax .. inv_len2`` are the lane
    map's packed columns, indexed by segment."""
    bd = np.inf
    bs = -1
    bt = 0.0
    for c in range(a, b):
        s = cand[c]
        d2, t = _foot_d2(qx, qy, s, ax, ay, dx, dy, inv_len2)
        if d2 < bd:
            bd = d2
            bs = s
            bt = t
    return bd, bs, bt


@njit(cache=True, nogil=True, error_model="numpy")
def nearest_in_group(px, py, i0, i1, a, b, cand, ax, ay, dx, dy, inv_len2, cell_m, best_d2, best_seg, best_t):
    """:func:`nearest_candidate` for each point ``i0 <= i < i1`` of ``px, py`` against the
    candidates ``cand[a:b]`` (ascending), written to ``best_*[i - i0]``; the same answer to
    the bit, with fewer segments scored.

    The points are binned into square cells of side ``cell_m`` (larger when the cloud is
    wide, so that there are at most a quarter as many cells as points). For a cell of
    centre ``c`` and half-diagonal ``h`` with ``d_min`` the distance of ``c`` to its
    nearest candidate, every point ``q`` of the cell has a candidate within ``d_min + h``,
    and a segment farther than ``d_min + 2 h`` from ``c`` is farther than that from ``q``:
    it cannot be the nearest, nor tie with it. The others are scored in ascending order
    as before (so exact ties still go to the lowest index), with the same arithmetic.
    The bound has a margin of 1 um for the rounding of the centre distances.
    """
    n = i1 - i0
    nc = b - a
    if nc <= 2 or n < 16 or not (cell_m > 0.0 and math.isfinite(cell_m)):  # nothing to prune, too few points
        # for cells to pay, or no usable cell size: every candidate scored
        for i in range(i0, i1):
            bd, bs, bt = nearest_candidate(px[i], py[i], a, b, cand, ax, ay, dx, dy, inv_len2)
            best_d2[i - i0] = bd
            best_seg[i - i0] = bs
            best_t[i - i0] = bt
        return
    xmin = np.inf
    xmax = -np.inf
    ymin = np.inf
    ymax = -np.inf
    for i in range(i0, i1):
        xmin = min(xmin, px[i])
        xmax = max(xmax, px[i])
        ymin = min(ymin, py[i])
        ymax = max(ymax, py[i])
    cs = cell_m
    nxc = int((xmax - xmin) / cs) + 1
    nyc = int((ymax - ymin) / cs) + 1
    cap = max(n // 4, 4)
    while nxc * nyc > cap:
        cs *= 2.0
        nxc = int((xmax - xmin) / cs) + 1
        nyc = int((ymax - ymin) / cs) + 1
    ncell = nxc * nyc
    cell = np.empty(n, np.int64)
    start = np.zeros(ncell + 1, np.int64)
    for k in range(n):
        ix = min(int((px[i0 + k] - xmin) / cs), nxc - 1)
        iy = min(int((py[i0 + k] - ymin) / cs), nyc - 1)
        cell[k] = iy * nxc + ix
        start[cell[k] + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, np.int64)
    for k in range(n):
        order[fill[cell[k]]] = k
        fill[cell[k]] += 1
    dist = np.empty(nc)
    loc = np.empty(nc, np.int64)
    two_h = 2.0 * cs * 0.7071067811865476 + 1e-6
    for c in range(ncell):
        s0 = start[c]
        s1 = start[c + 1]
        if s1 == s0:
            continue
        ccx = xmin + ((c % nxc) + 0.5) * cs
        ccy = ymin + ((c // nxc) + 0.5) * cs
        dmin = np.inf
        for k in range(nc):
            d = math.sqrt(_foot_d2(ccx, ccy, cand[a + k], ax, ay, dx, dy, inv_len2)[0])
            dist[k] = d
            dmin = min(dmin, d)
        m = 0
        for k in range(nc):
            if dist[k] <= dmin + two_h:
                loc[m] = cand[a + k]
                m += 1
        for q in range(s0, s1):
            k = order[q]
            bd, bs, bt = nearest_candidate(px[i0 + k], py[i0 + k], 0, m, loc, ax, ay, dx, dy, inv_len2)
            best_d2[k] = bd
            best_seg[k] = bs
            best_t[k] = bt


@njit(cache=True, nogil=True, error_model="numpy", parallel=True)
def score_groups(px, py, g0, g1, c0, c1, cand, ax, ay, dx, dy, inv_len2, best_d2, best_seg, best_t, threads):
    """For each group ``j``: points ``g0[j]:g1[j]`` of ``px, py`` against the candidate
    segments ``cand[c0[j]:c1[j]]`` (ascending). Writes, per point, the squared distance to
    the nearest candidate (``best_d2``), its segment (``best_seg``; the lowest index among
    exact ties) and the foot parameter ``t`` in [0, 1] (``best_t``). Points of groups
    without candidates are left as they are. Groups run in parallel on ``threads`` threads
    (:func:`interleaved`)."""
    per, nt = interleaved_span(g0.size, threads)
    for jj in prange(per * nt):
        j = interleaved(jj, per, nt)
        if j >= g0.size:
            continue
        a, b = c0[j], c1[j]
        if b <= a:
            continue
        i0, i1 = g0[j], g1[j]
        d2 = np.empty(i1 - i0)
        sg = np.empty(i1 - i0, np.int64)
        tt = np.empty(i1 - i0)
        nearest_in_group(px, py, i0, i1, a, b, cand, ax, ay, dx, dy, inv_len2, CELL_M, d2, sg, tt)
        for i in range(i0, i1):
            if sg[i - i0] >= 0:
                best_d2[i] = d2[i - i0]
                best_seg[i] = sg[i - i0]
                best_t[i] = tt[i - i0]


@njit(cache=True, nogil=True, error_model="numpy", parallel=True)
def group_centres(qx, qy, rows, inner, starts, cx, cy, r2, n_finite, threads):
    """Per group ``j``: its points are the finite ones of the rows ``rows[starts[j]:starts[j
    + 1]]``, row ``i`` being the flat points ``i * inner .. i * inner + inner - 1`` of ``qx,
    qy`` (``inner = 1``: ``rows`` are points). Writes the centre, the mean of those points
    (``cx, cy``), ``r2``, the largest squared distance of a point from it, and ``n_finite``,
    their number (0: centre NaN). One pass over the points, no gathered copies; groups in
    parallel on ``threads`` threads (:func:`interleaved`)."""
    per, nt = interleaved_span(starts.size - 1, threads)
    for jj in prange(per * nt):
        j = interleaved(jj, per, nt)
        if j >= starts.size - 1:
            continue
        s0 = starts[j]
        s1 = starts[j + 1]
        sx = 0.0
        sy = 0.0
        m = 0
        for i in range(s0, s1):
            base = rows[i] * inner
            for p in range(inner):
                x = qx[base + p]
                y = qy[base + p]
                if math.isfinite(x) and math.isfinite(y):
                    sx += x
                    sy += y
                    m += 1
        mx = sx / m if m else np.nan
        my = sy / m if m else np.nan
        e2 = 0.0
        for i in range(s0, s1):
            base = rows[i] * inner
            for p in range(inner):
                x = qx[base + p]
                y = qy[base + p]
                if math.isfinite(x) and math.isfinite(y):
                    ex = x - mx
                    ey = y - my
                    e2 = max(e2, ex * ex + ey * ey)
        cx[j] = mx
        cy[j] = my
        r2[j] = e2
        n_finite[j] = m


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def gather_rows(qx, qy, rows, inner, i0, i1, px, py, dest):
    """The finite points of rows ``rows[i0:i1]`` (row ``i``: flat points ``i * inner ..
    i * inner + inner - 1`` of ``qx, qy``) into ``px, py`` and their flat indices into
    ``dest``, in row order; returns their number."""
    m = 0
    for i in range(i0, i1):
        base = rows[i] * inner
        for p in range(inner):
            x = qx[base + p]
            y = qy[base + p]
            if math.isfinite(x) and math.isfinite(y):
                px[m] = x
                py[m] = y
                dest[m] = base + p
                m += 1
    return m
