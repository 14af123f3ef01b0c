"""Road likelihood for cooperative map matching.

A vehicle whose (bias-corrected) position is ``(x, y)`` with covariance ``cov_xy`` lies
inside its lane with probability

    L = Phi((w/2 - d) / sigma) - Phi((-w/2 - d) / sigma)

where ``d`` is the signed lateral offset of the position from the nearest lane centre
line, ``w`` the lane width and ``sigma`` the position standard deviation across the lane
(``sigma^2 = n^T cov_xy n`` with ``n`` the lane normal). ``L`` is floored so that one
vehicle off the map (a parking lot, a missing road) cannot zero every particle.

The lane map is anything with ``nearest(x_m, y_m, max_dist_m=None)`` returning an object
with array fields ``lane`` (int, -1 = none within ``max_dist_m``), ``lateral_m``,
``heading_deg`` (0 = north, clockwise) and ``width_m`` of the input shape
(:class:`icl_sumo.network.lanes.LaneMap`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from scipy.special import ndtr

from ..errors import IclError
from .road_kernel import measure_groups, road_terms, shared_rows


def lane_likelihood(lateral_m, width_m, sigma_m) -> np.ndarray:
    """P(inside the lane) = Phi((w/2-d)/s) - Phi((-w/2-d)/s), elementwise (broadcast).

    Computed with ``|d|`` (the expression is even in ``d``) so that the difference of the
    two normal CDFs never cancels catastrophically. Returns values in [0, 1].
    """
    d = np.abs(np.asarray(lateral_m, float))
    half = 0.5 * np.asarray(width_m, float)
    s = np.asarray(sigma_m, float)
    return ndtr((half - d) / s) - ndtr((-half - d) / s)


def cross_lane_sigma(cov_xy_m2, heading_deg, min_sigma_m: float = 0.0) -> np.ndarray:
    """Std of a position across a lane of the given heading.

    ``cov_xy_m2[..., 2, 2]`` (network x/y, m^2) broadcast against ``heading_deg[...]``
    (0 = north, clockwise). The lane normal is ``n = (-cos h, sin h)`` in (x, y), so
    ``sigma^2 = cxx cos^2 h - 2 cxy sin h cos h + cyy sin^2 h``. Floored at
    ``min_sigma_m``.
    """
    cov = np.asarray(cov_xy_m2, float)
    h = np.radians(np.asarray(heading_deg, float))
    c, s = np.cos(h), np.sin(h)
    var = cov[..., 0, 0] * c * c - 2.0 * cov[..., 0, 1] * s * c + cov[..., 1, 1] * s * s
    return np.sqrt(np.maximum(var, min_sigma_m * min_sigma_m))


def road_settings(cfg) -> dict:
    """Keyword arguments of :func:`road_log_likelihood` from an ``EstimationConfig``."""
    return dict(
        floor=cfg.road.likelihood_floor,
        max_dist_m=cfg.road.match_max_dist_m,
        min_sigma_m=cfg.road.min_cross_sigma_m,
        map_sigma_m=cfg.road.map_sigma_m,
        lateral_model=cfg.road.lateral_model,
        lane_keeping_sigma_m=cfg.road.lane_keeping_sigma_m,
        off_lane_weight=cfg.road.off_lane_weight,
        off_lane_sigma_m=cfg.road.off_lane_sigma_m,
        heading_min_speed_mps=cfg.road.heading_min_speed_mps,
        heading_tol_deg=cfg.road.heading_tol_deg,
        compiled=cfg.compute.compiled_kernels,
        float32=cfg.compute.road_float32,
    )


def _direction(shape: tuple, vel_mps, heading_min_speed_mps: float, heading_deg=None) -> np.ndarray | None:
    """The direction of travel of positions of ``shape`` [deg, NaN = unknown] (a
    broadcast view), or None when no position has one: ``heading_deg`` when given, else
    that of ``vel_mps`` where the vehicle is faster than ``heading_min_speed_mps``. Computed
    on the inputs' own shapes (one value per vehicle), then broadcast."""
    if heading_deg is not None:
        h = np.asarray(heading_deg, float)
    elif vel_mps is not None:
        vel = np.asarray(vel_mps, float)
        speed = np.hypot(vel[..., 0], vel[..., 1])
        h = np.where(speed > heading_min_speed_mps, np.degrees(np.arctan2(vel[..., 0], vel[..., 1])) % 360.0, np.nan)
    else:
        return None
    if not np.isfinite(h).any():
        return None
    return np.broadcast_to(h, shape)


def _query(lane_map, x, y, group, heading, heading_tol_deg: float, max_dist_m, compiled: bool = True, order=None):
    """The nearest lane of each position; with ``heading`` (:func:`_direction`) a vehicle
    of known direction only looks at the lanes of its direction of travel (within
    ``heading_tol_deg``), one of unknown direction at the lanes of both directions."""
    if group is not None and hasattr(lane_map, "nearest_grouped"):
        return lane_map.nearest_grouped(x, y, group, max_dist_m=max_dist_m, heading_deg=heading,
                                        heading_tol_deg=heading_tol_deg, compiled=compiled, order=order)
    if heading is not None:
        raise ValueError("the direction of travel needs the grouped lane query (pass group=)")
    return lane_map.nearest(x, y, max_dist_m=max_dist_m)


def road_log_likelihood(lane_map, x_m: np.ndarray, y_m: np.ndarray, cov_xy_m2: np.ndarray, **settings) -> np.ndarray:
    """log(max(L, floor)) of positions ``x_m, y_m`` (any shape ``[...]``): the likelihood
    part of :func:`road_measurement` (same settings), for the filter without conditioning.

    ``cov_xy_m2`` is ``[..., 2, 2]`` broadcastable against the positions (e.g. ``[K, 1, 2,
    2]`` for positions ``[K, P]``: one covariance per vehicle shared by its particles).
    Positions with no lane within ``max_dist_m`` get ``log(floor)``.
    """
    return road_measurement(lane_map, x_m, y_m, cov_xy_m2, **settings).log_lik


@dataclass(frozen=True)
class RoadMeasurement:
    """The road as a measurement of positions ``[...]`` (one lane-map query).

    log_lik: ``[...]`` log max(P(inside the nearest lane), floor) of the *predictive*
    position distribution; shift_m: ``[..., 2]`` the change of the position's mean when
    conditioned on being inside that lane (truncated-Gaussian moment matching across the
    lane, Simon & Simon 2010); normal: ``[..., 2]`` the lane's unit normal (to the left);
    var_ratio: ``[...]`` the conditioned variance across the lane over the predictive one
    (1: no information, e.g. no lane within reach or a floored likelihood); sigma_m:
    ``[...]`` the predictive standard deviation across the lane (with a map error: of the
    offset from the true centre line, ``sqrt(s^2 + map_sigma^2)``, and ``var_ratio`` is
    that offset's; the update formulas stay the same); gain_per_m: ``[...]`` ``(m -
    d) / s^2``, so that a state ``X`` with covariance ``P`` and lateral row ``h`` moves by
    ``P h gain_per_m`` (``shift_m`` is that for the position alone); lane: ``[...]`` int the
    matched lane (-1: none within reach).
    """

    log_lik: np.ndarray
    shift_m: np.ndarray
    normal: np.ndarray
    var_ratio: np.ndarray
    sigma_m: np.ndarray
    gain_per_m: np.ndarray
    lane: np.ndarray | None = None

    def take(self, idx) -> "RoadMeasurement":
        """The measurements of rows ``idx`` (first axis)."""
        return RoadMeasurement(*(None if a is None else a[idx] for a in (
            self.log_lik, self.shift_m, self.normal, self.var_ratio, self.sigma_m, self.gain_per_m, self.lane)))


def truncated_moments(d_m, half_width_m, sigma_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """P(|y| <= w/2), E[y | |y| <= w/2] and Var[y | ...] / sigma^2 for y ~ N(d, sigma^2).

    Elementwise (broadcast). Where the probability underflows (the lane is many sigma
    away) the mean is d and the ratio 1 (nothing to condition on: the floored likelihood
    rules that position out instead).
    """
    d = np.asarray(d_m, float)
    s = np.asarray(sigma_m, float)
    half = np.asarray(half_width_m, float)
    a = (-half - d) / s
    b = (half - d) / s
    z = lane_likelihood(d, 2.0 * half, s)
    ok = z > 1e-12
    zs = np.where(ok, z, 1.0)
    pa = np.exp(-0.5 * a * a) / np.sqrt(2.0 * np.pi)
    pb = np.exp(-0.5 * b * b) / np.sqrt(2.0 * np.pi)
    r = (pa - pb) / zs
    mean = np.where(ok, d + s * r, d)
    ratio = np.where(ok, 1.0 + (a * pa - b * pb) / zs - r * r, 1.0)
    return z, mean, np.clip(ratio, 1e-6, 1.0)


def lane_keeping_moments(d_m, var_m2, width_m, map_sigma_m: float, keep_sigma_m: float, eps: float,
                         off_sigma_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The lane-keeping mixture (``lateral_model = "gaussian"``), elementwise: a position's
    lateral offset ``y ~ N(d, var)`` from the mapped centre line, and the car's own offset
    from it ``u``, ``N(0, keep^2 + map^2)`` with probability ``1 - eps`` (in its lane:
    lane keeping plus the map's error) or ``N(0, off^2 + map^2)`` with probability ``eps``
    (off the mapped lane: a wrong map, a chord for a curve, a lane change, a parking car).
    Returns ``(lik, mean, ratio)``: ``w`` times the density of ``y - u`` at 0 (``w`` the lane
    width: a car spread evenly over its lane has 1, as the paper's in-lane probability),
    the mean of ``y`` given it and its variance over ``var`` (each component a Kalman step,
    the mixture moment-matched, at most 1; 1 where nothing is left)."""
    d = np.asarray(d_m, float)
    var = np.asarray(var_m2, float)
    s_in = var + map_sigma_m**2 + keep_sigma_m**2
    s_off = var + map_sigma_m**2 + off_sigma_m**2

    def pdf(s2):
        e = 0.5 * d * d / s2
        return np.where(e > 700.0, 0.0, np.exp(-np.minimum(e, 700.0)) / np.sqrt(2.0 * np.pi * s2))

    a_in = (1.0 - eps) * pdf(s_in)
    a_off = eps * pdf(s_off) if eps > 0.0 else np.zeros_like(a_in)
    tot = a_in + a_off
    ok = (tot > 0.0) & (var > 0.0)
    r = np.where(ok, a_in / np.where(ok, tot, 1.0), 1.0)
    k_in, k_off = var / s_in, var / s_off
    m_in, m_off = d * (1.0 - k_in), d * (1.0 - k_off)
    m = r * m_in + (1.0 - r) * m_off
    v = r * (var * (1.0 - k_in) + m_in * m_in) + (1.0 - r) * (var * (1.0 - k_off) + m_off * m_off) - m * m
    ratio = np.where(ok, np.clip(v / np.where(var > 0.0, var, 1.0), 1e-6, 1.0), 1.0)
    return np.asarray(width_m, float) * tot, np.where(ok, m, d), ratio


def road_measurement(
    lane_map,
    x_m: np.ndarray,
    y_m: np.ndarray,
    cov_xy_m2: np.ndarray,
    *,
    floor: float,
    max_dist_m: float | None = None,
    min_sigma_m: float = 0.1,
    map_sigma_m: float = 0.0,
    lateral_model: str = "uniform",
    lane_keeping_sigma_m: float = 0.3,
    off_lane_weight: float = 0.0,
    off_lane_sigma_m: float = 5.0,
    vel_mps: np.ndarray | None = None,
    heading_min_speed_mps: float = 2.0,
    heading_tol_deg: float = 90.0,
    group: np.ndarray | None = None,
    heading_deg: np.ndarray | None = None,
    compiled: bool = True,
    order: np.ndarray | None = None,
    row_order: np.ndarray | None = None,
    float32: bool = False,
) -> RoadMeasurement:
    """The road likelihood and the conditioning of the position on it, for positions
    ``x_m, y_m`` ``[...]`` with predictive covariance ``cov_xy_m2[..., 2, 2]``
    (broadcastable; one lane-map query).

    The likelihood: a position whose (signed) lateral offset from its lane's centre line is
    ``d`` lies inside the lane of width ``w`` with probability ``L = Phi((w/2 - d)/s) -
    Phi((-w/2 - d)/s)`` (``s`` its standard deviation across the lane), floored at
    ``floor``; positions with no lane within ``max_dist_m`` get the floor.

    Direction of travel: with ``vel_mps[..., 2]`` (broadcastable, network x/y m/s), a
    vehicle faster than ``heading_min_speed_mps`` is matched to the nearest lane of its
    direction (a lane pointing within ``heading_tol_deg`` of its velocity: on a two-way
    road the lanes of its side, on a divided road its carriageway, on a one-way street its
    street); a slower vehicle, whose direction is not known, to the nearest lane of either
    direction. This removes the "every car in the opposite lane" mode of two-way roads for
    moving cars. ``heading_deg`` (broadcastable, 0 = north, clockwise; NaN = unknown), when
    given, is the direction of travel instead (e.g. the last one a vehicle knew before it
    stopped). ``group`` (int, broadcastable to the positions, e.g. the vehicle of each row)
    labels tight clusters of positions (one vehicle's particles) for the lane map's
    ``nearest_grouped``, which the direction of travel needs.

    The position ``x`` (mean ``x_m, y_m``, covariance ``P``) conditioned on its lateral
    offset ``y = n^T (x - foot)`` lying within the lane (``|y| <= w/2``): with ``y ~ N(d,
    s^2)``, ``s^2 = n^T P n`` (floored at ``min_sigma_m``), truncated mean ``m`` and
    variance ``v``, the mean moves by ``P n (m - d) / s^2`` and the covariance becomes
    ``P + P n n^T P (v - s^2) / s^4``. A position whose likelihood is at the floor is not
    conditioned (it is not in any lane; its weight says so). Lanes are those of the
    vehicle's direction of travel when it is known (see above).

    The map's own error: the lane's true centre line lies ``e ~ N(0, map_sigma_m^2)``
    across from the map's, independent of the position. The lane then holds the position
    when ``u = y - e`` lies within it, ``u ~ N(d, s^2 + map_sigma_m^2)``: the likelihood and
    the truncated moments are those of ``u``, and since ``cov(y, u) = s^2`` the position
    moves by ``P n (m_u - d) / s_u^2`` and its covariance by ``P n n^T P (v_u - s_u^2) /
    s_u^4`` (the formulas above with ``s_u`` for ``s``: ``sigma_m`` and ``var_ratio`` are
    those of ``u``). 0: the map is exact.

    ``lateral_model``: ``"uniform"`` (above: the paper's, a car anywhere in its lane) or
    ``"gaussian"``, the lane-keeping mixture of :func:`lane_keeping_moments` (a car within
    ``lane_keeping_sigma_m`` of its lane's centre line, or with ``off_lane_weight`` off the
    mapped lane by ``off_lane_sigma_m``): its likelihood, mean and variance ratio replace
    the truncated ones, ``sigma_m`` is the position's own ``s`` and ``gain_per_m = (m -
    d) / s^2`` (the map's error is in the components, not in ``s``).

    ``order`` (with ``group``): the flat indices of the positions with each group's
    together, when the caller knows it (:meth:`LaneMap.grouped_candidates`): the positions
    then stay in the caller's order, with no sorted copy in or out.

    ``row_order`` (with ``group``): positions ``[R, n]`` (or ``[..., n]``, rows in C order)
    whose ``group`` and direction are one per row (``group`` ``[R]`` or ``[R, 1]``,
    ``heading_deg`` / ``vel_mps`` ``[R, 1]``; e.g. the particles of one
    (filter, member) pair), the rows in an order that keeps each group's together. The
    lane map then plans per row (no index array of the positions' size; the same answer
    to the bit).

    ``compiled``: the lane scoring and the arithmetic after it in compiled loops
    (:mod:`.road_kernel`, :func:`icl_sumo.network.lane_kernels.score_groups`); False: the
    numpy form below, the reference (equal to rounding). ``float32`` (with ``compiled``
    and the gaussian lateral model): the terms of the grouped points in float32
    (:func:`.road_kernel.mixture_pass32`, about 1e-6 of each value from the float64 form).
    """
    x = np.asarray(x_m, float)
    y = np.asarray(y_m, float)
    heading = _direction(x.shape, vel_mps, heading_min_speed_mps, heading_deg)
    if row_order is not None:
        if order is not None or group is None:
            raise IclError("road_measurement: row_order goes with group= and without order=; fix: pass one of "
                           "order (flat positions) or row_order (rows), with the rows' groups")
        if x.ndim < 1:
            raise IclError("road_measurement: row_order needs positions in rows [R, n]")
    if lateral_model not in ("uniform", "gaussian"):
        raise IclError(f"road_measurement: lateral_model {lateral_model!r}; fix: 'uniform' or 'gaussian'")
    gauss = lateral_model == "gaussian"
    lateral = (int(gauss), float(lane_keeping_sigma_m), float(off_lane_weight), float(off_lane_sigma_m))
    if compiled and x.size:  # (no positions: the numpy form gives the empty arrays)
        return _measure_compiled(lane_map, x, y, cov_xy_m2, group, heading, heading_tol_deg, max_dist_m, floor,
                                 min_sigma_m, map_sigma_m, order, row_order, lateral, float32)
    if row_order is not None:  # the numpy form plans per position: the rows' values for each position
        lead = x.shape[:-1] + (1,)
        group = np.broadcast_to(_per_row(group, x.shape).reshape(lead), x.shape)
        if heading is not None:
            heading = np.broadcast_to(_per_row(heading, x.shape).reshape(lead), x.shape)
        row_order = np.asarray(row_order, np.int64).ravel()
        inner = x.shape[-1]
        order = (row_order[:, None] * inner + np.arange(inner)).ravel()
    q = _query(lane_map, x, y, group, heading, heading_tol_deg, max_dist_m, compiled=False, order=order)
    lane = np.asarray(q.lane)
    h = np.radians(np.nan_to_num(q.heading_deg))
    normal = np.stack([-np.cos(h), np.sin(h)], axis=-1)  # left of the lane direction
    cov = np.asarray(cov_xy_m2, float)
    pn = np.einsum("...ij,...j->...i", cov, normal)  # P n
    s = cross_lane_sigma(cov, np.degrees(h), min_sigma_m)
    d = np.nan_to_num(q.lateral_m)
    width = np.nan_to_num(q.width_m, nan=1.0)
    if gauss:
        z, m, ratio = lane_keeping_moments(d, s * s, width, map_sigma_m, *lateral[1:])
    else:
        if map_sigma_m > 0.0:
            s = np.sqrt(s * s + map_sigma_m * map_sigma_m)
        z, m, ratio = truncated_moments(d, 0.5 * width, s)
    s2 = s * s
    lik = np.where(lane >= 0, z, 0.0)
    use = lik > floor
    gain = np.where(use, (m - d) / s2, 0.0)
    shift = pn * gain[..., None]
    return RoadMeasurement(np.log(np.maximum(lik, floor)), shift, normal, np.where(use, ratio, 1.0), s, gain, lane)


def _per_row(values, shape: tuple) -> np.ndarray:
    """``[R]`` the one value per row of ``values`` (broadcastable to positions of ``shape
    = (..., n)``, constant along the last axis: e.g. ``[R]``, ``[R, 1]``, a scalar)."""
    v = np.asarray(values)
    n_rows = int(np.prod(shape[:-1], dtype=np.int64))
    if v.ndim == len(shape) and v.shape[-1] == 1:
        v = v[..., 0]
    elif v.ndim == len(shape) and v.shape[-1] == shape[-1] and shape[-1] > 1:
        b = np.broadcast_to(v, shape)
        same = b == b[..., :1]
        if np.issubdtype(b.dtype, np.floating):
            same |= np.isnan(b) & np.isnan(b[..., :1])  # an unknown direction is the same unknown
        if b.strides[-1] != 0 and not same.all():
            raise IclError(f"road_measurement: row_order needs one group and direction per row; got values that "
                           f"change along the rows of {shape}; fix: pass them per row ([R] or [R, 1])")
        v = b[..., 0]
    return np.broadcast_to(v, shape[:-1]).reshape(n_rows) if v.ndim else np.full(n_rows, v)


def _measure_compiled(lane_map, x, y, cov_xy_m2, group, heading, heading_tol_deg, max_dist_m, floor: float,
                      min_sigma_m: float, map_sigma_m: float = 0.0, order=None, row_order=None,
                      lateral=(0, 0.3, 0.0, 5.0), float32: bool = False) -> RoadMeasurement:
    """:func:`road_measurement` in compiled loops: the points of tight groups scored
    against their group's candidate lanes and measured in one pass
    (:func:`.road_kernel.measure_groups`, with :meth:`LaneMap.grouped_candidates`); the
    others (spread-out groups, non-finite points, no groups, or a lane map without the
    grouped plan) through the lane map's query, then :func:`.road_kernel.road_terms`."""
    shape = x.shape
    rows, inner = shared_rows(cov_xy_m2, shape)
    n = int(np.prod(shape, dtype=np.int64))
    log_lik, ratio, sigma, gain = (np.empty(n) for _ in range(4))
    shift, normal = np.empty((n, 2)), np.empty((n, 2))
    lane = np.empty(n, dtype=np.int64)
    outs = (log_lik, shift, normal, ratio, sigma, gain, lane)
    settings = (float(floor), float(min_sigma_m), float(map_sigma_m)) + tuple(lateral)  # (:func:`.road_kernel.road_terms`)
    if group is None or not hasattr(lane_map, "grouped_candidates"):
        q = _query(lane_map, x, y, group, heading, heading_tol_deg, max_dist_m)
        flat = [np.ascontiguousarray(np.asarray(a, float).reshape(n)) for a in (q.lateral_m, q.heading_deg, q.width_m)]
        road_terms(np.asarray(q.lane, np.int64).reshape(n), *flat, np.arange(n), rows, inner, *settings, *outs)
    else:
        per_row = 1
        if row_order is not None:  # one group and direction per row: the plan lists rows
            per_row = shape[-1]
            group = _per_row(group, shape)
            heading = None if heading is None else _per_row(heading, shape)
            if per_row == 1:  # rows of one point: the points' plan, in the rows' order
                group = group.reshape(shape)
                heading = None if heading is None else heading.reshape(shape)
        plan = lane_map.grouped_candidates(x, y, group, max_dist_m=max_dist_m, heading_deg=heading,
                                           heading_tol_deg=heading_tol_deg, order=row_order if per_row > 1 else order,
                                           inner=per_row)
        pts = plan.order[plan.fast_points]  # points, or rows of per_row points
        if pts.size:
            measure_groups(plan.qx, plan.qy, pts, per_row, plan.g0, plan.g1, plan.c0, plan.c1, plan.cand,
                           *lane_map.kernel_columns, float(plan.lim), rows, inner, *settings, *outs,
                           numba.get_num_threads(), int(float32))
        if plan.n_scored < n:  # spread-out groups (no direction: headed groups are always scored) and NaN points
            if per_row == 1:
                left = np.ones(n, dtype=bool)
                left[pts] = False
                rest = np.flatnonzero(left)
            else:  # the general groups' rows, and the non-finite points of the scored rows
                rest = (plan.general[:, None] * per_row + np.arange(per_row)).ravel()
                if plan.n_scored < pts.size * per_row:
                    flat = (pts[:, None] * per_row + np.arange(per_row)).ravel()
                    bad = flat[~(np.isfinite(plan.qx[flat]) & np.isfinite(plan.qy[flat]))]
                    rest = np.sort(np.concatenate([rest, bad]))
            q = lane_map.nearest(plan.qx[rest], plan.qy[rest], max_dist_m=max_dist_m)
            road_terms(np.asarray(q.lane, np.int64), *(np.asarray(a, float) for a in (q.lateral_m, q.heading_deg, q.width_m)),
                       rest, rows, inner, *settings, *outs)
    return RoadMeasurement(log_lik.reshape(shape), shift.reshape(shape + (2,)), normal.reshape(shape + (2,)),
                           ratio.reshape(shape), sigma.reshape(shape), gain.reshape(shape), lane.reshape(shape))
