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

import math

import numpy as np
from numba import njit

_SQRT1_2 = 0.7071067811865476
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
_DEG = math.pi / 180.0


@njit(cache=True, nogil=True)
def _ndtr(a):
    """Standard normal CDF, in the form of cephes' ``ndtr`` (scipy): erf near 0, erfc in
    the tails (no cancellation)."""
    x = a * _SQRT1_2
    z = abs(x)
    if z < _SQRT1_2:
        return 0.5 + 0.5 * math.erf(x)
    y = 0.5 * math.erfc(z)
    return 1.0 - y if x > 0.0 else y


@njit(cache=True, nogil=True)
def road_terms(lane, lateral, heading, width, cov, inner, floor, min_sigma,
               log_lik, shift, normal, ratio, sigma, gain):
    """Per position ``i`` (flat arrays ``[n]``): lane index (-1: none), signed lateral
    offset (NaN: none), lane heading [deg] (NaN: none), lane width (NaN: none); ``cov[R, 2,
    2]`` the predictive covariances, position ``i`` using ``cov[i // inner]``. Writes
    ``log_lik[n]``, ``shift[n, 2]``, ``normal[n, 2]``, ``ratio[n]``, ``sigma[n]``,
    ``gain[n]`` as :class:`.mapmatch.RoadMeasurement` defines them."""
    min2 = min_sigma * min_sigma
    for i in range(lane.size):
        hd = heading[i]
        h = (0.0 if math.isnan(hd) else hd) * _DEG
        c = math.cos(h)
        s_ = math.sin(h)
        nx = -c
        ny = s_
        r = i // inner
        cxx = cov[r, 0, 0]
        cxy = cov[r, 0, 1]
        cyx = cov[r, 1, 0]
        cyy = cov[r, 1, 1]
        var = cxx * c * c - 2.0 * cxy * s_ * c + cyy * s_ * s_
        s = math.sqrt(var if var > min2 else min2)
        s2 = s * s
        dd = lateral[i]
        d = 0.0 if math.isnan(dd) else dd
        w = width[i]
        half = 0.5 * (1.0 if math.isnan(w) else w)
        ad = abs(d)
        z = _ndtr((half - ad) / s) - _ndtr((-half - ad) / s)
        m = d
        rt = 1.0
        if z > 1e-12:
            a = (-half - d) / s
            b = (half - d) / s
            pa = math.exp(-0.5 * a * a) * _INV_SQRT_2PI
            pb = math.exp(-0.5 * b * b) * _INV_SQRT_2PI
            q = (pa - pb) / z
            m = d + s * q
            rt = 1.0 + (a * pa - b * pb) / z - q * q
            rt = min(max(rt, 1e-6), 1.0)
        lik = z if lane[i] >= 0 else 0.0
        normal[i, 0] = nx
        normal[i, 1] = ny
        sigma[i] = s
        log_lik[i] = math.log(lik if lik > floor else floor)
        if lik > floor:
            g = (m - d) / s2
            gain[i] = g
            ratio[i] = rt
            shift[i, 0] = (cxx * nx + cxy * ny) * g
            shift[i, 1] = (cyx * nx + cyy * ny) * g
        else:
            gain[i] = 0.0
            ratio[i] = 1.0
            shift[i, 0] = 0.0
            shift[i, 1] = 0.0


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
