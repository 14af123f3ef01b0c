"""The road measurement: the compiled form against the numpy reference, and its maths."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from icl_sumo.estimation.mapmatch import road_measurement, truncated_moments
from icl_sumo.network.lanes import LaneMap


def _clouds(lm, seed, n_veh=80, n_pts=60):
    rng = np.random.default_rng(seed)
    seg = rng.integers(0, len(lm.seg_lane), n_veh)
    c = lm.seg_a_m[seg] + rng.uniform(0, 1, (n_veh, 1)) * (lm.seg_b_m[seg] - lm.seg_a_m[seg])
    spread = rng.choice([0.2, 1.0, 3.0, 10.0], n_veh)
    xy = c[:, None, :] + spread[:, None, None] * rng.standard_normal((n_veh, n_pts, 2))
    xy[:2] += 1e4  # off the map: the floor, nothing to condition on
    xy[4, :5] = np.nan  # positions without a value
    a = rng.normal(0, 1.5, (n_veh, 2, 2))
    cov = a @ np.swapaxes(a, 1, 2) + 0.01 * np.eye(2)  # one covariance per vehicle
    cov[3] = np.diag([1e-6, 1e-6])  # below the sigma floor
    return xy, cov, rng


@pytest.mark.parametrize("per_particle, map_sigma_m, lateral", [
    (False, 0.0, {}), (True, 0.0, {}), (False, 1.2, {}),
    (False, 0.0, dict(lateral_model="gaussian", off_lane_weight=0.3, off_lane_sigma_m=4.0)),
    (True, 0.5, dict(lateral_model="gaussian", lane_keeping_sigma_m=0.25, off_lane_weight=0.1, off_lane_sigma_m=6.0)),
])
def test_compiled_road_measurement_equals_the_numpy_reference(annarbor_net, per_particle, map_sigma_m, lateral):
    lm = LaneMap.from_net(annarbor_net)
    xy, cov, rng = _clouds(lm, seed=2)
    v, p = xy.shape[:2]
    if per_particle:  # a covariance per position (the exact filter's case)
        cov_b = cov[:, None] * rng.uniform(0.5, 2.0, (v, p))[..., None, None]
    else:  # one per vehicle, shared by its particles (the fast filter's)
        cov_b = cov[:, None]
    vel = rng.normal(0, 6, (v, 1, 2))
    kw = dict(floor=1e-3, max_dist_m=30.0, min_sigma_m=0.3, vel_mps=vel, group=np.arange(v)[:, None],
              map_sigma_m=map_sigma_m, **lateral)
    a = road_measurement(lm, xy[..., 0], xy[..., 1], cov_b, compiled=False, **kw)
    b = road_measurement(lm, xy[..., 0], xy[..., 1], cov_b, compiled=True, **kw)
    np.testing.assert_array_equal(b.lane, a.lane)
    for field in ("log_lik", "shift_m", "normal", "var_ratio", "sigma_m", "gain_per_m"):
        x, y = getattr(b, field), getattr(a, field)
        assert x.shape == y.shape, field
        np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-12, err_msg=field)
    # without groups (the plain query) the same
    flat = dict(floor=1e-3, max_dist_m=30.0, min_sigma_m=0.3, map_sigma_m=map_sigma_m, **lateral)
    c = road_measurement(lm, xy[..., 0], xy[..., 1], cov_b, compiled=False, **flat)
    d = road_measurement(lm, xy[..., 0], xy[..., 1], cov_b, compiled=True, **flat)
    np.testing.assert_array_equal(d.lane, c.lane)
    for field in ("log_lik", "shift_m", "normal", "var_ratio", "sigma_m", "gain_per_m"):
        np.testing.assert_allclose(getattr(d, field), getattr(c, field), rtol=1e-9, atol=1e-12, err_msg=field)
    floor = a.log_lik <= np.log(1e-3) + 1e-12
    assert floor.any() and (~floor).sum() > 0.3 * floor.size  # both kinds of positions are tested
    assert np.all(b.var_ratio[floor] == 1.0) and np.all(b.shift_m[floor] == 0.0)


@pytest.mark.parametrize("lateral", [
    dict(lateral_model="gaussian", off_lane_weight=0.3, off_lane_sigma_m=4.0),
    dict(lateral_model="gaussian", lane_keeping_sigma_m=0.25, off_lane_weight=0.0, map_sigma_m=0.5),
    dict(lateral_model="gaussian", off_lane_weight=0.2, off_lane_sigma_m=7.75),
])
def test_the_float32_terms_are_the_float64_reference_to_about_1e_6(annarbor_net, lateral):
    """The lane-keeping terms in float32 (estimation.compute.road_float32, the default):
    the same lanes and normals, every other field within ~1e-6 of the float64 reference
    (the log-likelihood absolute, the others relative, or absolute near 0), at the floor no shift and no gain."""
    lm = LaneMap.from_net(annarbor_net)
    xy, cov, rng = _clouds(lm, seed=5, n_veh=120)
    v = xy.shape[0]
    kw = dict(floor=1e-3, max_dist_m=30.0, min_sigma_m=0.05, vel_mps=rng.normal(0, 6, (v, 1, 2)),
              group=np.arange(v)[:, None], **lateral)
    a = road_measurement(lm, xy[..., 0], xy[..., 1], cov[:, None], compiled=False, **kw)
    b = road_measurement(lm, xy[..., 0], xy[..., 1], cov[:, None], compiled=True, float32=True, **kw)
    np.testing.assert_array_equal(b.lane, a.lane)
    np.testing.assert_array_equal(b.normal, a.normal)
    for field, tol in (("log_lik", 3e-6), ("shift_m", 1e-5), ("var_ratio", 1e-5), ("sigma_m", 1e-6),
                       ("gain_per_m", 1e-5)):
        x, y = getattr(b, field), getattr(a, field)
        ok = np.isfinite(y)
        np.testing.assert_array_equal(np.isfinite(x), ok, err_msg=field)
        # log_lik: absolute (a weight's relative error); the others relative, absolute near 0
        err = np.abs(x[ok] - y[ok]) / np.maximum(np.abs(y[ok]), 1.0 if field == "log_lik" else 1e-2)
        assert err.max() < tol, (field, err.max())
    floor = a.log_lik <= np.log(1e-3) + 1e-12
    assert floor.any() and (~floor).sum() > 0.1 * floor.size
    np.testing.assert_allclose(b.log_lik[floor], np.log(1e-3), rtol=1e-6)
    assert np.all(b.var_ratio[floor] == 1.0) and np.all(b.shift_m[floor] == 0.0) and np.all(b.gain_per_m[floor] == 0.0)


def test_a_map_error_widens_the_lane_and_conditions_the_position_as_monte_carlo_does(annarbor_net):
    """The lane's true centre line ``e ~ N(0, map_sigma^2)`` across from the map's: the
    likelihood, the conditioned mean and the conditioned variance across the lane of a
    position ``y ~ N(d, s^2)`` given ``|y - e| <= w/2`` match a Monte Carlo of (y, e)."""
    lm = LaneMap.from_net(annarbor_net)
    seg = 100
    a, b = lm.seg_a_m[seg], lm.seg_b_m[seg]
    u = (b - a) / np.linalg.norm(b - a)
    nrm = np.array([-u[1], u[0]])  # left of the lane direction
    w = float(lm.width_m[lm.seg_lane[seg]])
    p0 = 0.5 * (a + b) + 1.3 * nrm  # 1.3 m left of the centre line
    cov = np.diag([0.8, 0.8])
    s_map = 1.0
    m0 = road_measurement(lm, [p0[0]], [p0[1]], cov, floor=1e-9, min_sigma_m=0.0, compiled=False)
    m1 = road_measurement(lm, [p0[0]], [p0[1]], cov, floor=1e-9, min_sigma_m=0.0, map_sigma_m=s_map, compiled=False)
    assert m1.lane[0] == m0.lane[0] == lm.seg_lane[seg]
    assert m1.sigma_m[0] == pytest.approx(np.sqrt(0.8 + s_map**2))
    rng = np.random.default_rng(0)
    n = 2_000_000
    y = 1.3 + np.sqrt(0.8) * rng.standard_normal(n)  # the lateral offset, left positive
    e = s_map * rng.standard_normal(n)
    keep = np.abs(y - e) <= 0.5 * w
    assert np.exp(m1.log_lik[0]) == pytest.approx(keep.mean(), rel=0.01)
    shift = -float(m1.shift_m[0] @ nrm)  # the position's mean moves by -shift (mu -= shift)
    assert 1.3 - shift == pytest.approx(y[keep].mean(), abs=0.01)
    var_y = 0.8 + 0.8**2 * (m1.var_ratio[0] - 1.0) / m1.sigma_m[0] ** 2  # the rbpf's covariance update
    assert var_y == pytest.approx(y[keep].var(), rel=0.02)
    # a map error makes the lane a weaker constraint: less of a shift, less of a shrink
    assert abs(shift) < abs(float(m0.shift_m[0] @ nrm))
    assert var_y > 0.8 + 0.8**2 * (m0.var_ratio[0] - 1.0) / m0.sigma_m[0] ** 2


def test_truncated_moments_against_scipy():
    d = np.array([-3.0, -0.4, 0.0, 0.7, 2.5])
    s = np.array([0.5, 1.0, 2.0, 0.3, 1.5])
    half = 1.6
    z, mean, ratio = truncated_moments(d, half, s)
    for i in range(d.size):
        tn = stats.truncnorm((-half - d[i]) / s[i], (half - d[i]) / s[i], loc=d[i], scale=s[i])
        assert z[i] == pytest.approx(stats.norm.cdf(half, d[i], s[i]) - stats.norm.cdf(-half, d[i], s[i]), rel=1e-12)
        assert mean[i] == pytest.approx(tn.mean(), rel=1e-9, abs=1e-12)
        assert ratio[i] == pytest.approx(tn.var() / s[i] ** 2, rel=1e-9)


def test_compiled_edge_cases_match_the_numpy_form(annarbor_net):
    """No positions, a zero cross-lane sigma (no floor) and a NaN covariance give what the
    numpy form gives (empty arrays; inf / NaN arithmetic, no exception)."""
    lm = LaneMap.from_net(annarbor_net)
    x0 = float(lm.seg_a_m[0, 0]) + 0.3
    y0 = float(lm.seg_a_m[0, 1])
    empty = road_measurement(lm, np.zeros((0, 5)), np.zeros((0, 5)), np.eye(2), floor=1e-3, compiled=True)
    assert empty.log_lik.shape == (0, 5) and empty.shift_m.shape == (0, 5, 2)
    for cov in (np.zeros((1, 1, 2, 2)), np.full((1, 1, 2, 2), np.nan)):
        kw = dict(floor=1e-3, min_sigma_m=0.0, group=np.zeros((1, 1), int))
        with np.errstate(all="ignore"):
            a = road_measurement(lm, [[x0]], [[y0]], cov, compiled=False, **kw)
            b = road_measurement(lm, [[x0]], [[y0]], cov, compiled=True, **kw)
            c = road_measurement(lm, [[x0]], [[y0]], cov, compiled=True, float32=True, lateral_model="gaussian", **kw)
            d = road_measurement(lm, [[x0]], [[y0]], cov, compiled=False, lateral_model="gaussian", **kw)
        np.testing.assert_array_equal(b.lane, a.lane)
        for field in ("log_lik", "sigma_m"):
            np.testing.assert_allclose(getattr(b, field), getattr(a, field), rtol=1e-9, equal_nan=True, err_msg=field)
            # the float32 path hands such points to the float64 form
            np.testing.assert_allclose(getattr(c, field), getattr(d, field), rtol=1e-9, equal_nan=True, err_msg=field)


def test_rows_plan_gives_the_points_plan_answer_to_the_bit(annarbor_net):
    """Pairs as rows (one group and direction per row, rows of a group scattered and
    given in a grouping order): the same measurement as the per-point plan, to the bit,
    with NaN points, a row and a whole group without a finite point, and a group off the
    map; the numpy form of the rows agrees too."""
    from icl_sumo.errors import IclError

    lm = LaneMap.from_net(annarbor_net)
    xy, cov, rng = _clouds(lm, seed=5, n_veh=40, n_pts=30)
    n_veh, p = xy.shape[:2]
    veh = rng.permutation(np.repeat(np.arange(n_veh), 3))  # three pairs per vehicle, scattered
    r = veh.size
    shift = 0.3 * rng.standard_normal((r, p, 2))  # each pair's own particles around its vehicle's cloud
    x = np.ascontiguousarray(xy[veh, :, 0] + shift[..., 0])
    y = np.ascontiguousarray(xy[veh, :, 1] + shift[..., 1])
    x[7, :] = np.nan  # a row without a finite point
    x[np.flatnonzero(veh == 9)] = np.nan  # a vehicle without a finite point
    heading = rng.uniform(0, 360, n_veh)[veh]
    heading[veh == 5] = np.nan  # a group of unknown direction
    cov_r = cov[veh][:, None]
    kw = dict(floor=1e-3, max_dist_m=30.0, min_sigma_m=0.3, group=veh[:, None], heading_deg=heading[:, None])
    o = np.argsort(veh, kind="stable")
    flat = (o[:, None] * p + np.arange(p)).ravel()
    a = road_measurement(lm, x, y, cov_r, compiled=True, order=flat, **kw)
    b = road_measurement(lm, x, y, cov_r, compiled=True, row_order=o, **kw)
    c = road_measurement(lm, x, y, cov_r, compiled=False, row_order=o, **kw)
    np.testing.assert_array_equal(b.lane, a.lane)
    np.testing.assert_array_equal(c.lane, a.lane)
    for field in ("log_lik", "shift_m", "normal", "var_ratio", "sigma_m", "gain_per_m"):
        np.testing.assert_array_equal(getattr(b, field), getattr(a, field), err_msg=field)
        np.testing.assert_allclose(getattr(c, field), getattr(a, field), rtol=1e-9, atol=1e-12, err_msg=field)
    assert (a.lane[7] == -1).all() and (a.lane[veh == 9] == -1).all()  # no lane for points without a value
    assert (a.lane >= 0).sum() > 0.5 * a.lane.size
    with pytest.raises(IclError, match="row_order"):
        road_measurement(lm, x, y, cov_r, compiled=True, row_order=o, order=flat, **kw)
    with pytest.raises(IclError, match="one group and direction per row"):
        road_measurement(lm, x, y, cov_r, compiled=True, row_order=o,
                         **{**kw, "group": np.arange(r * p).reshape(r, p)})
    with pytest.raises(IclError, match="permutation"):
        road_measurement(lm, x, y, cov_r, compiled=True, row_order=o[:-1], **kw)


def test_rows_of_one_point_and_rows_in_more_dimensions(annarbor_net):
    """row_order with rows of one point, positions [A, B, n] (numpy form too), and a
    per-point direction that is NaN along a whole row: the answer of the points' plan."""
    lm = LaneMap.from_net(annarbor_net)
    xy, cov, rng = _clouds(lm, seed=8, n_veh=12, n_pts=8)
    kw = dict(floor=1e-3, max_dist_m=30.0, min_sigma_m=0.3)
    g = np.arange(12)
    one = road_measurement(lm, xy[:, :1, 0], xy[:, :1, 1], cov[:, None], compiled=True, group=g[:, None],
                           row_order=np.arange(12), **kw)
    ref = road_measurement(lm, xy[:, :1, 0], xy[:, :1, 1], cov[:, None], compiled=True, group=g[:, None], **kw)
    np.testing.assert_array_equal(one.log_lik, ref.log_lik)
    x3, y3 = xy[..., 0].reshape(3, 4, 8), xy[..., 1].reshape(3, 4, 8)
    head = np.repeat(rng.uniform(0, 360, 12)[:, None], 8, axis=1)  # per point, constant along each row
    head[2] = np.nan
    head3 = head.reshape(3, 4, 8)
    cov3 = cov.reshape(3, 4, 2, 2)[:, :, None]
    base = road_measurement(lm, x3, y3, cov3, compiled=True, group=g.reshape(3, 4, 1), heading_deg=head3, **kw)
    for compiled in (True, False):
        got = road_measurement(lm, x3, y3, cov3, compiled=compiled, group=g.reshape(3, 4, 1), heading_deg=head3,
                               row_order=np.arange(12), **kw)
        np.testing.assert_array_equal(got.lane, base.lane)
        np.testing.assert_allclose(got.log_lik, base.log_lik, rtol=1e-9, atol=1e-12)
