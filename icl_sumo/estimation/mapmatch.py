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

import numpy as np
from scipy.special import ndtr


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
        floor=cfg.likelihood_floor,
        max_dist_m=cfg.match_max_dist_m,
        min_sigma_m=cfg.min_cross_sigma_m,
        heading_min_speed_mps=cfg.heading_min_speed_mps,
        heading_tol_deg=cfg.heading_tol_deg,
    )


def road_log_likelihood(
    lane_map,
    x_m: np.ndarray,
    y_m: np.ndarray,
    cov_xy_m2: np.ndarray,
    *,
    floor: float,
    max_dist_m: float | None = None,
    min_sigma_m: float = 0.1,
    vel_mps: np.ndarray | None = None,
    heading_min_speed_mps: float = 2.0,
    heading_tol_deg: float = 90.0,
    group: np.ndarray | None = None,
) -> np.ndarray:
    """log(max(L, floor)) of positions ``x_m, y_m`` (any shape ``[...]``).

    ``cov_xy_m2`` is ``[..., 2, 2]`` broadcastable against the positions (e.g. ``[K, 1, 2,
    2]`` for positions ``[K, P]``: one covariance per vehicle shared by its particles).
    Positions with no lane within ``max_dist_m`` get ``log(floor)``. One lane-map query.

    Direction of travel: with ``vel_mps[..., 2]`` (broadcastable, network x/y m/s), a
    vehicle faster than ``heading_min_speed_mps`` whose nearest lane points more than
    ``heading_tol_deg`` away from its velocity is not in that lane. It is then taken to
    be in the lane adjacent to the LEFT of that opposite-direction lane (SUMO's two-way
    roads, right-hand traffic: opposing lanes meet at the centre line), i.e. at lateral
    offset ``d - w``. This removes the "every car in the opposite lane" mode of two-way
    roads, which the lane geometry alone cannot tell from the truth, and (unlike a flat
    floor) still pulls a hypothesis toward the right lane.

    ``group`` (int, broadcastable to the positions, e.g. the vehicle of each row): labels
    tight clusters of positions (one vehicle's particles) for the lane map's
    ``nearest_grouped`` (same answer as ``nearest``, much faster); ignored by a lane map
    without that method.
    """
    x = np.asarray(x_m, float)
    y = np.asarray(y_m, float)
    if group is not None and hasattr(lane_map, "nearest_grouped"):
        q = lane_map.nearest_grouped(x, y, group, max_dist_m=max_dist_m)
    else:
        q = lane_map.nearest(x, y, max_dist_m=max_dist_m)
    lane = np.asarray(q.lane)
    sigma = cross_lane_sigma(cov_xy_m2, q.heading_deg, min_sigma_m)
    lateral = q.lateral_m
    if vel_mps is not None:
        vel = np.asarray(vel_mps, float)
        speed = np.hypot(vel[..., 0], vel[..., 1])
        head = np.degrees(np.arctan2(vel[..., 0], vel[..., 1]))
        diff = np.abs((q.heading_deg - head + 180.0) % 360.0 - 180.0)
        wrong = (speed > heading_min_speed_mps) & (diff > heading_tol_deg)
        lateral = np.where(wrong, lateral - q.width_m, lateral)
    lik = lane_likelihood(lateral, q.width_m, sigma)
    lik = np.where(lane >= 0, lik, 0.0)
    return np.log(np.maximum(lik, floor))
