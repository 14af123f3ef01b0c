"""The road measurement of a bank's (filter, member) pairs, and the order of an update.

Member ``i``'s position under particle ``p`` of filter ``f`` is ``xy_i - G_i C_{f,p} - mu``:
:func:`pair_shift` gives ``G_i C_{f,p}`` of many pairs in one batched product per filter;
:func:`measure_road` is the road measurement of those positions (:mod:`..mapmatch`, the
lane map queried grouped by vehicle), :func:`pair_log_likelihood` the road likelihood
alone (without conditioning). An update takes its pairs grouped by filter and the filters
in blocks of about ``update_block_points`` points (:func:`update_blocks`, neighbours
together), in the order :func:`order_and_spans` gives, so that each block is one run of
pairs (views, no copies).
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from ..mapmatch import RoadMeasurement, road_log_likelihood, road_measurement, road_settings
from ..state_kernels import pair_slots
from .inputs import FixInput
from .pairs import likelihood_map_sigma

#: With road conditioning the cross-lane floor ``min_cross_sigma_m`` bounds the members'
#: fix-error state (:func:`.pairs.floor_covariance`, so the state absorbs it); the
#: likelihood's own floor is then only numerical.
NUMERICAL_MIN_SIGMA_M = 0.05


def inverse_order(order: np.ndarray) -> np.ndarray:
    """The inverse of the permutation ``order[K]``: ``inv[order] = arange(K)``."""
    inv = np.empty_like(order)
    inv[order] = np.arange(order.size)
    return inv


def shift_width(pf: np.ndarray) -> int:
    """The padded width of :func:`pair_shift` for pairs ``pf`` (their largest member
    count), or 0 for the plain gather (when padding would waste more than it saves)."""
    k = len(pf)
    if k == 0:
        return 0
    cnt = np.unique(pf, return_counts=True)[1]
    m = int(cnt.max())
    return 0 if cnt.size * m > 4 * k else m


def pair_shift(bias_m: np.ndarray, pf: np.ndarray, pv: np.ndarray, fix: FixInput,
               width: int | None = None) -> np.ndarray:
    """``G_i @ C_{f,p}`` for pairs ``(f, i)`` of the particles ``bias_m[F, P, S]``:
    ``[K, P, 2]`` (m).

    One batched matmul per filter over its members' stacked ``G`` (padded to the
    largest member count), ``[F', P, S] @ [F', S, 2 M]``, instead of gathering the
    ``[K, P, S]`` particles of every pair; the plain gather when padding would waste
    more than it saves. ``width`` (:func:`shift_width` of a larger set of pairs): that
    form and padding instead of this set's own, so that a block of an update gets
    each pair's shift from the same matrix shapes, hence the same bits, as the whole.
    """
    g = np.asarray(fix.bias_to_xy, float)[pv]  # [K, 2, S]
    k, s = len(pf), g.shape[-1]
    rows, frow = np.unique(pf, return_inverse=True)
    order = np.argsort(frow, kind="stable")
    cnt = np.bincount(frow, minlength=len(rows))
    slot = np.empty(k, dtype=int)
    slot[order] = np.arange(k) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    m = shift_width(pf) if width is None else int(width)
    if m == 0 or k == 0:
        return bias_m[pf] @ np.swapaxes(g, 1, 2)
    if m < int(cnt.max()):
        raise ValueError(f"pair_shift: width {m} is less than a filter's {int(cnt.max())} members")
    gp = np.zeros((len(rows), m, 2, s))
    gp[frow, slot] = g
    sh = bias_m[rows] @ gp.reshape(len(rows), 2 * m, s).transpose(0, 2, 1)  # [F', P, 2M]
    sh = sh.reshape(len(rows), bias_m.shape[1], m, 2)
    return pair_slots(sh, frow, slot)  # [K, P, 2]: sh[frow, :, slot]


def heading_unknown(config, pv: np.ndarray, fix: FixInput) -> np.ndarray:
    """``[K]`` members whose direction of travel is unknown (matched to the lanes of both
    directions): no heading given and not fast enough, or the heading not used."""
    if not config.road.use_heading:
        return np.ones(pv.size, bool)
    if fix.heading_deg is not None:
        return ~np.isfinite(np.asarray(fix.heading_deg, float)[pv])
    if fix.vel_mps is None:
        return np.ones(pv.size, bool)
    vel = np.nan_to_num(np.asarray(fix.vel_mps, float))[pv]
    return np.hypot(vel[:, 0], vel[:, 1]) <= config.road.heading_min_speed_mps


def pair_heading(config, pv: np.ndarray, fix: FixInput) -> np.ndarray | None:
    """``[K, 1]`` the direction of travel of the members (NaN: unknown), or None (then
    the lane query takes it from the velocity, or does not use it)."""
    if not config.road.use_heading or fix.heading_deg is None:
        return None
    return np.asarray(fix.heading_deg, float)[pv][:, None]


def _pair_velocity(config, pv: np.ndarray, fix: FixInput) -> np.ndarray | None:
    """``[K, 1, 2]`` the members' fix velocities for the direction test (NaN as 0), or None."""
    if config.road.use_heading and fix.vel_mps is not None:
        return np.nan_to_num(np.asarray(fix.vel_mps, float)[pv][:, None, :])
    return None


def measure_road(config, lane_map, pv, fix: FixInput, gc: np.ndarray, mu: np.ndarray,
                 cov_m2: np.ndarray) -> RoadMeasurement:
    """The road measurement of every pair's particle positions ``xy_i - (gc + mu)``
    (``gc, mu [K, P, 2]``: ``G_i C_p`` and the member's fix error, plus the map's offset
    when the states hold it, :func:`.pairs.held_map_variance`: the map's error is then in
    ``cov_m2`` and not added again; ``pv[K]`` the pairs'
    vehicles) with the pairs' predictive covariance ``cov_m2[K, 2, 2]``, grouped by
    vehicle for the lane map (the pairs' order, stable-sorted by vehicle, given as the
    lane map's row order: no sorted copies, no index arrays of the points' size)."""
    pv = np.asarray(pv, int)
    o = np.argsort(pv, kind="stable")  # vehicle order: each vehicle's pairs (rows of points) as one block
    fxy = np.asarray(fix.xy_m, float)[pv]
    # [K, P] each, contiguous (the lane map reads them without copies), made in place:
    # no [K, P, 2] sum of the two deviations
    x = np.add(gc[..., 0], mu[..., 0])
    np.subtract(fxy[:, 0:1], x, out=x)
    y = np.add(gc[..., 1], mu[..., 1])
    np.subtract(fxy[:, 1:2], y, out=y)
    vel = _pair_velocity(config, pv, fix)
    cov = np.asarray(cov_m2, float)[:, None, :, :]
    return road_measurement(lane_map, x, y, cov, vel_mps=vel, group=pv[:, None],
                            heading_deg=pair_heading(config, pv, fix), row_order=o,
                            **{**road_settings(config), "min_sigma_m": NUMERICAL_MIN_SIGMA_M,
                               "map_sigma_m": likelihood_map_sigma(config)})


def pair_log_likelihood(config, lane_map, bias_m: np.ndarray, pair_filter, pair_vehicle, fix: FixInput) -> np.ndarray:
    """Road log-likelihood of every (filter, member) pair and particle of ``bias_m[F, P,
    S]``, ``[K, P]`` (without road conditioning: the fix's own covariance).

    One lane-map query for all ``K * P`` corrected positions, grouped by vehicle: all
    particle positions of one vehicle (over every filter it is in) lie within metres of
    its fix, so the lane map finds their candidate lanes once per vehicle
    (``LaneMap.nearest_grouped``, the same answer as ``nearest``).
    """
    pf = np.asarray(pair_filter, dtype=int).ravel()
    pv = np.asarray(pair_vehicle, dtype=int).ravel()
    # pairs in vehicle order: the lane map then sees each vehicle's points as one block
    o = np.argsort(pv, kind="stable")
    pf, pv = pf[o], pv[o]
    xy = np.asarray(fix.xy_m, float)[pv][:, None, :] - pair_shift(bias_m, pf, pv, fix)
    cov = np.asarray(fix.cov_xy_m2, float)[pv][:, None, :, :]
    lp = road_log_likelihood(
        lane_map,
        xy[..., 0],
        xy[..., 1],
        cov,
        vel_mps=_pair_velocity(config, pv, fix),
        group=pv[:, None],
        **road_settings(config),
    )
    out = np.empty_like(lp)
    out[o] = lp
    return out


def road_fit(log_w: np.ndarray, rows: np.ndarray, road_ll: np.ndarray, members: np.ndarray) -> np.ndarray:
    """``[R]`` per member, the log of the update's road likelihood under the particles of
    filters ``rows`` (weights ``log_w[rows]``, before this update), ``log sum_p w_p L_p``
    with ``L_p`` the product of the members' road likelihoods now, ``road_ll[R, P]`` their
    sum in logs, ``members[R]`` their count: how well the particles put the members on
    their lanes, whatever was counted before (the recovery's trigger)."""
    return logsumexp(log_w[rows] + road_ll, axis=1) / members


def update_blocks(pf, pv, fix: FixInput, starts, n_particles: int, budget_points: int, counts=None):
    """The filters of an update in blocks: ``[None]`` (one block) when the ``K * P``
    points fit ``budget_points`` (``update_block_points``), else arrays of filter segments
    (indices into ``starts``, each filter's first pair): filters sorted west to east by
    their members' mean position and cut into runs of about that many points (a block may
    exceed it by one filter's points), so that a block's vehicles are neighbours (a
    vehicle's lane candidates are planned once per block it is in). Each array is
    ascending. ``counts[R]`` (one per segment; ``estimation.adaptive``): the filters'
    particle counts; when they differ, each count's filters make blocks of their own
    (largest count first), so that a block measures its filters' particles and no more."""
    k, p = pf.size, n_particles
    budget = max(int(budget_points), 1)
    cnt = np.diff(np.r_[starts, k])
    if counts is not None and np.any(np.asarray(counts) != p):
        counts = np.asarray(counts, int)
        x = np.add.reduceat(np.asarray(fix.xy_m, float)[pv, 0], starts) / cnt
        out = []
        for level in np.unique(counts)[::-1]:
            seg = np.flatnonzero(counts == level)
            out += [seg[b_] for b_ in _cut_blocks(cnt[seg], x[seg], int(level), budget)]
        return out
    if k * p <= budget:
        return [None]
    x = np.add.reduceat(np.asarray(fix.xy_m, float)[pv, 0], starts) / cnt
    return _cut_blocks(cnt, x, p, budget)


def _cut_blocks(cnt: np.ndarray, x: np.ndarray, p: int, budget: int) -> list[np.ndarray]:
    """Segments of ``cnt[R]`` pairs of ``p`` particles at mean positions ``x[R]`` in
    west-to-east runs of about ``budget`` points (each ascending; one run when all fit)."""
    k = int(cnt.sum())
    if k * p <= budget:
        return [np.arange(cnt.size)]
    o = np.argsort(x, kind="stable")
    cut = np.cumsum(cnt[o]) * p
    n_blocks = int(np.ceil(k * p / budget))
    b = np.minimum((cut - 1) * n_blocks // (k * p), n_blocks - 1)
    return [np.sort(o[b == j]) for j in range(n_blocks) if np.any(b == j)]


def order_and_spans(config, n_particles: int, pair_filter, pair_vehicle, fix: FixInput, counts=None):
    """``(order, spans)``: the order in which an update takes pairs ``(pair_filter[K],
    pair_vehicle[K])`` -- grouped by filter (each filter's pairs in the order given) and
    the filters block by block (:func:`update_blocks`; ascending within a block), so that
    each block of the update is one run of pairs -- as a permutation ``[K]``, or None when
    the pairs are in it already (then nothing is copied); and the update's blocks in that
    order as ``(first, end)`` ranges of its filter segments (the runs of one filter's
    pairs). Without road conditioning (no blocks) it only groups them by filter. The
    numbers are the same as for the pairs in the order given as long as that order lists
    each filter's members in the same relative order (every filter's sums run over its
    own members in that order). ``counts[F]``: the filters' particle counts
    (:func:`update_blocks`)."""
    pf = np.asarray(pair_filter, dtype=int).ravel()
    pv = np.asarray(pair_vehicle, dtype=int).ravel()
    order = None if pf.size < 2 or np.all(pf[1:] >= pf[:-1]) else np.argsort(pf, kind="stable")
    spf = pf if order is None else pf[order]
    starts = np.flatnonzero(np.r_[True, spf[1:] != spf[:-1]]) if spf.size else np.zeros(0, int)
    conditioning = config.road.enabled and config.road.conditioning  # (only it runs in blocks)
    seg_counts = None if counts is None or not spf.size else np.asarray(counts)[spf[starts]]
    blocks = update_blocks(spf, pv if order is None else pv[order], fix, starts, n_particles,
                           config.compute.update_block_points, seg_counts) if conditioning else [None]
    if blocks[0] is None:
        spans = [(0, starts.size)]
    else:
        ends = np.r_[starts[1:], spf.size]
        seg = np.concatenate(blocks)  # the filters (segments) block after block
        lo, n = starts[seg], ends[seg] - starts[seg]
        within = np.repeat(lo - np.cumsum(np.r_[0, n[:-1]]), n) + np.arange(int(n.sum()))
        order = within if order is None else order[within]
        cut = np.cumsum([0] + [len(b_) for b_ in blocks])
        spans = list(zip(cut[:-1].tolist(), cut[1:].tolist()))
    if order is not None and np.array_equal(order, np.arange(pf.size)):
        order = None
    return order, spans
