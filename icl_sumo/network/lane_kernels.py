"""Compiled inner loop of the grouped lane query (numba).

Why hand-written: the grouped query scores every point of a vehicle's particle cloud
against that vehicle's candidate segments. In numpy that is a ``[points, candidates, 5]``
gather and five temporaries of that size per block; the loop below keeps one point's
best segment in registers and touches each candidate row once, with the arithmetic of
:func:`icl_sumo.network.lanes._foot_d2` in the same order (IEEE double, no fast-math, so
the distances are the same to the bit and the lowest-index tie rule is kept). The numpy
path (:meth:`LaneMap._score_blocks`) stays the reference the tests compare against.
"""

from __future__ import annotations

import numpy as np
from numba import njit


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
        ex = qx - ax[s]
        ey = qy - ay[s]
        sdx = dx[s]
        sdy = dy[s]
        t = min(max((ex * sdx + ey * sdy) * inv_len2[s], 0.0), 1.0)
        ex = ex - t * sdx
        ey = ey - t * sdy
        d2 = ex * ex + ey * ey
        if d2 < bd:
            bd = d2
            bs = s
            bt = t
    return bd, bs, bt


@njit(cache=True, nogil=True, error_model="numpy")
def score_groups(px, py, g0, g1, c0, c1, cand, ax, ay, dx, dy, inv_len2, best_d2, best_seg, best_t):
    """For each group ``j``: points ``g0[j]:g1[j]`` of ``px, py`` against the candidate
    segments ``cand[c0[j]:c1[j]]`` (ascending). Writes, per point, the squared distance to
    the nearest candidate (``best_d2``), its segment (``best_seg``; the lowest index among
    exact ties) and the foot parameter ``t`` in [0, 1] (``best_t``). Points of groups
    without candidates are left as they are."""
    for j in range(g0.size):
        a, b = c0[j], c1[j]
        if b <= a:
            continue
        for i in range(g0[j], g1[j]):
            bd, bs, bt = nearest_candidate(px[i], py[i], a, b, cand, ax, ay, dx, dy, inv_len2)
            if bs >= 0:
                best_d2[i] = bd
                best_seg[i] = bs
                best_t[i] = bt
