"""The compiled road measurement's arithmetic (icl_sumo/estimation/road_kernel.py) against
scipy: the normal CDF and density, the in-lane probability and the truncated-normal
moments of one position, the floor, the lane normal from a heading, and the covariance
rows shared by a vehicle's particles. No network: the kernels take a lane query's fields."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import special, stats

from icl_sumo.estimation.road_kernel import _gauss, _ndtr, _terms, road_terms, shared_rows


def test_ndtr_is_scipy_s_normal_cdf_into_the_tails():
    for a in np.concatenate([np.linspace(-40.0, 10.0, 2001), [-0.7071, 0.0, 0.7071, 8.99, 9.01, -37.99]]):
        want = special.ndtr(a)
        got = _ndtr(float(a))
        assert got == pytest.approx(want, rel=1e-13, abs=0.0 if a < -38 else 1e-300), a
    assert _ndtr(9.5) == 1.0 and _ndtr(-39.0) == 0.0  # the far tails, as the formula rounds them
    assert math.isnan(_ndtr(float("nan")))


def test_gauss_is_the_standard_normal_density():
    a = np.linspace(-37.0, 37.0, 741)
    np.testing.assert_allclose([_gauss(float(v)) for v in a], stats.norm.pdf(a), rtol=1e-13, atol=0.0)
    assert _gauss(40.0) == 0.0 and _gauss(-40.0) == 0.0


def _projected(cov, nx, ny):
    n = np.array([nx, ny])
    return float(n @ cov @ n)


@pytest.mark.parametrize("d, w, cov", [
    (0.0, 3.5, [[1.0, 0.0], [0.0, 1.0]]),
    (1.2, 3.5, [[2.0, 0.3], [0.3, 0.5]]),
    (-2.5, 3.0, [[0.2, -0.05], [-0.05, 0.1]]),
    (4.0, 3.2, [[9.0, 1.0], [1.0, 4.0]]),
])
def test_one_position_s_terms_are_the_truncated_normal_s(d, w, cov):
    """Lateral offset d across a lane of width w, the fix's covariance projected on the lane
    normal: L = P(|X| < w/2), X ~ N(d, s^2); the conditioned mean shift and variance ratio
    are those of X truncated to the lane (scipy.stats.truncnorm)."""
    cov = np.asarray(cov, float)
    h = math.radians(30.0)
    nx, ny = -math.cos(h), math.sin(h)
    log_lik, sx, sy, ratio, sigma, gain = _terms(3, d, nx, ny, w, cov[0, 0], cov[0, 1], cov[1, 0], cov[1, 1],
                                                 1e-9, 0.0, 0.0)
    s = math.sqrt(_projected(cov, nx, ny))
    tn = stats.truncnorm((-w / 2 - d) / s, (w / 2 - d) / s, loc=d, scale=s)
    assert sigma == pytest.approx(s, rel=1e-14)
    assert log_lik == pytest.approx(math.log(stats.norm.cdf(w / 2, d, s) - stats.norm.cdf(-w / 2, d, s)), rel=1e-10)
    assert gain == pytest.approx((tn.mean() - d) / s ** 2, rel=1e-9, abs=1e-15)
    assert ratio == pytest.approx(tn.var() / s ** 2, rel=1e-9)
    # the shift in x/y is the covariance times the normal times the gain (a Kalman-like step)
    np.testing.assert_allclose([sx, sy], cov @ np.array([nx, ny]) * gain, rtol=1e-12, atol=1e-15)
    assert 0.0 < ratio < 1.0  # conditioning on the lane never widens


def test_the_sigma_floor_and_the_map_s_error_widen_the_position():
    args = (0, 0.5, -1.0, 0.0, 3.5, 1e-4, 0.0, 0.0, 1e-4, 1e-9)
    assert _terms(*args, 0.0, 0.0)[4] == pytest.approx(0.01)
    assert _terms(*args, 0.3 ** 2, 0.0)[4] == pytest.approx(0.3)  # floored at min_sigma
    assert _terms(*args, 0.3 ** 2, 0.4 ** 2)[4] == pytest.approx(0.5)  # plus the map's error: 0.3^2 + 0.4^2


def test_no_lane_or_a_likelihood_below_the_floor_gives_the_floor_and_no_shift():
    for ln, d in ((-1, 0.0), (2, 40.0)):  # no lane; a lane far across (L ~ 0)
        log_lik, sx, sy, ratio, sigma, gain = _terms(ln, d, -1.0, 0.0, 3.5, 1.0, 0.0, 0.0, 1.0, 1e-3, 0.0, 0.0)
        assert log_lik == pytest.approx(math.log(1e-3)) and (sx, sy, ratio, gain) == (0.0, 0.0, 1.0, 0.0)
        assert sigma == 1.0


@pytest.mark.parametrize("d, var, eps", [(0.0, 0.5, 0.3), (1.5, 0.5, 0.3), (-4.0, 2.0, 0.3), (6.0, 0.2, 0.1),
                                         (0.8, 1.0, 0.0)])
def test_the_lane_keeping_mixture_is_the_bayes_posterior_of_the_lateral_position(d, var, eps):
    """The lateral model "gaussian": a position's lateral offset ``y ~ N(d, var)``, the car
    ``u`` from the mapped centre line ``N(0, keep^2 + map^2)`` with weight ``1 - eps`` or
    ``N(0, off^2 + map^2)`` with weight ``eps``, the measurement ``y = u``. The likelihood
    (times the lane width), the posterior mean of ``y`` and its variance ratio are those of
    the posterior on a fine grid; the shift is the covariance times the normal times the
    gain, and the map's error is not in the reported sigma (the position's own)."""
    keep, off, mp, w = 0.3, 4.0, 0.2, 3.2
    nx, ny = -1.0, 0.0  # heading 0: the normal along -x, the variance cxx
    got = _terms(3, d, nx, ny, w, var, 0.0, 0.0, 0.5, 1e-12, 0.0, mp**2, 1, keep**2, eps, off**2)
    y = np.linspace(d - 12 * np.sqrt(var), d + 12 * np.sqrt(var), 400_001)
    prior = stats.norm.pdf(y, d, np.sqrt(var))
    pu = (1 - eps) * stats.norm.pdf(y, 0, np.hypot(keep, mp)) + eps * stats.norm.pdf(y, 0, np.hypot(off, mp))
    post = prior * pu
    dy = y[1] - y[0]
    z = post.sum() * dy
    mean = (y * post).sum() * dy / z
    v = ((y - mean) ** 2 * post).sum() * dy / z
    log_lik, sx, sy, ratio, sigma, gain = got
    assert log_lik == pytest.approx(math.log(w * z), rel=1e-6, abs=1e-9)
    assert gain == pytest.approx((mean - d) / var, rel=1e-6, abs=1e-9)
    assert ratio == pytest.approx(min(v / var, 1.0), rel=1e-5)
    assert sigma == pytest.approx(math.sqrt(var))
    np.testing.assert_allclose([sx, sy], [var * nx * gain, 0.0], atol=1e-12)


def test_the_heavy_tail_keeps_a_car_off_its_lane_from_looking_impossible():
    """A position 5 m off its lane's centre with 0.5 m across-lane sd: with lane keeping
    alone the likelihood is below any floor and nothing is conditioned; with the off-lane
    tail it is the tail's density and the position barely moves (the car is believed to be
    off the mapped lane, not moved 5 m onto it)."""
    args = (3, 5.0, -1.0, 0.0, 3.2, 0.25, 0.0, 0.0, 0.25, 1e-3, 0.0, 0.0, 1, 0.09)
    hard = _terms(*args, 0.0, 16.0)
    tail = _terms(*args, 0.3, 16.0)
    assert hard[0] == pytest.approx(math.log(1e-3)) and hard[3] == 1.0
    assert tail[0] == pytest.approx(math.log(3.2 * 0.3 * stats.norm.pdf(5.0, 0, math.sqrt(16.25))), rel=1e-9)
    assert abs(tail[5] * 0.25) < 0.1  # the shift: under 0.1 m of 5 m


def test_road_terms_fills_output_rows_from_headings_and_shared_covariances():
    """Headings in degrees give the normal (-cos h, sin h); NaN fields (no lane) give the
    floor; position i is written to row dest[i] with covariance cov[dest[i] // inner]."""
    lane = np.array([0, 5, -1, 2], np.int64)
    lateral = np.array([0.3, -1.0, np.nan, 0.0])
    heading = np.array([0.0, 90.0, np.nan, 45.0])
    width = np.array([3.5, 3.0, np.nan, 4.0])
    dest = np.array([3, 2, 1, 0], np.int64)
    cov = np.array([np.diag([1.0, 4.0]), np.diag([0.25, 0.25])])
    n = lane.size
    log_lik, ratio, sigma, gain = (np.full(n, np.nan) for _ in range(4))
    shift, normal = np.full((n, 2), np.nan), np.full((n, 2), np.nan)
    lane_out = np.full(n, -9, np.int64)
    floor = 1e-6
    road_terms(lane, lateral, heading, width, dest, cov, 2, floor, 0.0, 0.0, 0, 0.3, 0.0, 5.0,
               log_lik, shift, normal, ratio, sigma, gain, lane_out)
    np.testing.assert_array_equal(lane_out, lane[np.argsort(dest)])
    for i in range(n):
        o, c = dest[i], cov[dest[i] // 2]
        h = math.radians(0.0 if np.isnan(heading[i]) else heading[i])
        nv = np.array([-math.cos(h), math.sin(h)])
        np.testing.assert_allclose(normal[o], nv, atol=1e-15)
        want = _terms(int(lane[i]), 0.0 if np.isnan(lateral[i]) else float(lateral[i]), nv[0], nv[1],
                      1.0 if np.isnan(width[i]) else float(width[i]), c[0, 0], c[0, 1], c[1, 0], c[1, 1], floor, 0.0, 0.0)
        assert (log_lik[o], shift[o, 0], shift[o, 1], ratio[o], sigma[o], gain[o]) == pytest.approx(want)
    assert sigma[3] == pytest.approx(0.5) and sigma[2] == pytest.approx(0.5)  # rows 2, 3: cov[1] (inner 2)
    assert sigma[1] == pytest.approx(1.0)  # row 1: cov[0]; no heading: the normal along x, var cxx
    assert sigma[0] == pytest.approx(math.sqrt(2.5))  # 45 deg: (1 + 4) / 2
    assert log_lik[1] == pytest.approx(math.log(floor))  # no lane


def test_shared_rows_keeps_one_covariance_per_vehicle():
    """(moved from test_mapmatch.py) A covariance broadcast over a vehicle's particles is
    one row with inner = the particles, not a copy per particle."""
    cov = np.arange(3 * 4, dtype=float).reshape(3, 1, 2, 2)
    rows, inner = shared_rows(cov, (3, 5))
    assert rows.shape == (3, 2, 2) and inner == 5
    np.testing.assert_array_equal(rows, cov[:, 0])
    full = np.broadcast_to(cov, (3, 5, 2, 2)).copy()
    rows, inner = shared_rows(full, (3, 5))
    assert rows.shape == (15, 2, 2) and inner == 1
    np.testing.assert_array_equal(rows, full.reshape(15, 2, 2))
    rows, inner = shared_rows(np.eye(2), (4, 6))
    assert rows.shape == (1, 2, 2) and inner == 24
