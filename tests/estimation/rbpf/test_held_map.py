"""The map's error held in the members' states (``estimation.road.map_error_length_m``): the
collapsed two-part prediction against the two-part Kalman filter it stands for, its limit
without a map error, the store's decay by time and by distance, and the pair estimates as
the fix error's share."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from icl_sumo.estimation.config import ComputeConfig, RoadConfig
from icl_sumo.estimation.mapmatch import RoadMeasurement
from icl_sumo.estimation.rbpf import PairStates, PairStore
from icl_sumo.estimation.rbpf.pairs import (
    fix_error_covariance,
    fix_share,
    held_map_prediction,
    held_map_variance,
    held_map_variances,
    map_neighbour_counts,
    map_neighbour_counts_numpy,
    likelihood_map_sigma,
    rescaled_covariance,
    sqrtm_spd2,
)
from icl_sumo.estimation.state_kernels import condition_pairs, condition_pairs_numpy
from icl_sumo.experiment.synthetic import estimation_config, small_fix_input, small_pair_states


def _spd(rng, k):
    a = rng.standard_normal((k, 2, 2))
    return a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(2)


def test_the_symmetric_root_and_the_fix_share():
    rng = np.random.default_rng(0)
    r = _spd(rng, 20)
    h = sqrtm_spd2(r)
    np.testing.assert_allclose(h @ h, r, atol=1e-12)
    np.testing.assert_allclose(h, np.swapaxes(h, 1, 2), atol=1e-15)
    a = fix_share(r, 2.25)
    np.testing.assert_allclose(a, r @ np.linalg.inv(r + 2.25 * np.eye(2)), atol=1e-12)
    np.testing.assert_allclose(fix_share(r, 0.0), np.broadcast_to(np.eye(2), r.shape), atol=1e-12)


@pytest.mark.parametrize("rho_fix, rho_map", [(0.3, 0.9), (0.0, 1.0), (1.0, 0.0), (0.7, 0.7)])
def test_one_measurement_predicts_as_the_two_part_kalman_filter(rho_fix, rho_map):
    """After one measurement of ``f + m`` the collapsed state's prediction is the exact
    prediction of the joint (fix error, map offset) state: mean and covariance."""
    rng = np.random.default_rng(1)
    r = _spd(rng, 1)[0]
    m2 = 1.5**2
    noise = np.diag([0.4, 0.2])
    s = r + m2 * np.eye(2)
    z = rng.standard_normal(2)
    gain = s @ np.linalg.inv(s + noise)
    mu, p = gain @ z, s - gain @ s  # the sum's posterior
    gamma, cov = held_map_prediction(p[None], r[None], r[None], m2, m2, np.array([rho_fix]), np.array([rho_map]))
    # the joint state: x = (f, m), prior blockdiag(R, M I), measured through H = [I, I]
    j = np.block([[r, np.zeros((2, 2))], [np.zeros((2, 2)), m2 * np.eye(2)]])
    h = np.hstack([np.eye(2), np.eye(2)])
    kj = j @ h.T @ np.linalg.inv(h @ j @ h.T + noise)
    xj, pj = kj @ z, j - kj @ h @ j
    f = np.hstack([rho_fix * np.eye(2), rho_map * np.eye(2)])
    q = (1 - rho_fix**2) * r + (1 - rho_map**2) * m2 * np.eye(2)
    np.testing.assert_allclose(gamma[0] @ mu, f @ xj, atol=1e-12)
    np.testing.assert_allclose(cov[0], f @ pj @ f.T + q, atol=1e-12)
    # and the fix error's part of the posterior is its share
    a = fix_share(r, m2)
    np.testing.assert_allclose(a @ mu, xj[:2], atol=1e-12)
    np.testing.assert_allclose(r - a @ (s - p) @ a, pj[:2, :2], atol=1e-12)


def test_without_a_map_error_it_is_the_rescaled_fix_error_state():
    rng = np.random.default_rng(2)
    k = 30
    r_then, r_now = _spd(rng, k), _spd(rng, k)
    p = 0.4 * r_then
    rho = rng.uniform(0, 1, k)
    gamma, cov = held_map_prediction(p, r_then, r_now, 0.0, 0.0, rho, rho)
    np.testing.assert_allclose(gamma, rho[:, None, None] * np.eye(2), atol=1e-15)
    np.testing.assert_allclose(cov, rescaled_covariance(p, r_then, r_now, rho), atol=1e-12)
    # whatever it learnt, a predicted state stays positive definite and below its prior
    gamma, cov = held_map_prediction(p, r_then, r_now, 2.25, rng.uniform(1, 3, k) * 2.25, rho, rng.uniform(0, 1, k))
    for c in cov:
        assert np.all(np.linalg.eigvalsh(c) > 0)
    gamma, cov = held_map_prediction(p, r_then, r_now, 2.25, 2.25, rho, rng.uniform(0, 1, k))
    for c, rn in zip(cov, r_now):
        assert np.all(np.linalg.eigvalsh(rn + 2.25 * np.eye(2) - c) >= -1e-12)


def _held_config(length_m=200.0, sigma_m=1.5):
    return estimation_config(fix_error_tau_s=2.0, fix_cov_scale=1.0,
                             road=RoadConfig(min_cross_sigma_m=0.1, state_memory_s=30.0, map_sigma_m=sigma_m,
                                             map_error_length_m=length_m),
                             compute=ComputeConfig(store_float32=False))


def test_the_settings_say_where_the_map_error_goes():
    assert held_map_variance(_held_config()) == pytest.approx(2.25)
    assert likelihood_map_sigma(_held_config()) == 0.0  # in the states' covariance, not again in the likelihood
    white = _held_config(length_m=0.0)
    assert held_map_variance(white) == 0.0 and likelihood_map_sigma(white) == 1.5


def test_a_standing_car_keeps_its_map_offset_and_a_driving_one_forgets_it_with_distance():
    """Satellites changed for both (the fix error renewed, rho_fix = 0): the standing car's
    state keeps the map's share of its mean, the one that drove 200 m (one correlation
    length) keeps exp(-1) of it; new pairs start from R + M I."""
    cfg = _held_config()
    p = 4
    vel = np.array([[0.0, 0.0], [20.0, 0.0], [0.0, 0.0]])
    fix = small_fix_input(v=3, keys=np.array([10, 11, 12], np.uint64), vel=vel)
    store = PairStore(p)
    stored = small_pair_states([10, 11], p, t_s=0.0)
    r_then = fix_error_covariance(np.asarray(fix.cov_xy_m2)[:2], cfg)
    store.rows = np.array([0, 1])  # one member per filter: no neighbours share the map's offset
    store.states = PairStates(stored.key, stored.mu, stored.cov, stored.log_z, stored.standing, stored.t_s,
                              stored.sats, r_then, np.full(2, 2.25))  # sats 0: the fix's differ (a new fix error)
    got = store.predicted(np.array([0, 1, 2]), np.array([0, 1, 2]), fix, 10.0, cfg)
    b = np.eye(2) - fix_share(r_then, 2.25)  # the map's share
    np.testing.assert_allclose(got.mu[0], stored.mu[0] @ b[0], atol=1e-12)
    np.testing.assert_allclose(got.mu[1], np.exp(-1.0) * stored.mu[1] @ b[1], atol=1e-12)
    r_now = fix_error_covariance(np.asarray(fix.cov_xy_m2), cfg)
    np.testing.assert_allclose(got.cov[2], r_now[2] + 2.25 * np.eye(2), atol=1e-12)  # a new pair
    assert np.all(got.mu[2] == 0.0)
    np.testing.assert_allclose(got.r_cov, r_now)
    np.testing.assert_allclose(got.map_var, 2.25)


def test_members_on_one_stretch_of_map_share_its_offset():
    """n members at one place count as one (each holds n times the map's variance); members
    far apart, or in other filters, keep their own; the count falls as exp(-d / L)."""
    pf = np.array([0, 0, 0, 1, 1, 2])
    xy = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [200.0, 0.0], [5.0, 5.0]])
    c = map_neighbour_counts(pf, xy, 200.0)
    np.testing.assert_allclose(c, [3.0, 3.0, 3.0, 1 + np.exp(-1.0), 1 + np.exp(-1.0), 1.0])
    np.testing.assert_allclose(held_map_variances(_held_config(), pf, xy), 2.25 * c)
    assert held_map_variances(_held_config(length_m=0.0), pf, xy) is None
    assert map_neighbour_counts(np.zeros(0, int), np.zeros((0, 2)), 200.0).shape == (0,)
    # by their lanes' directions: one street (either way) shares the offset across it,
    # crossing streets measure its two components; an unknown direction counts whole
    pf = np.zeros(4, int)
    xy = np.zeros((4, 2))
    c = map_neighbour_counts(pf, xy, 200.0, np.array([0.0, 180.0, 90.0, np.nan]))
    np.testing.assert_allclose(c, [3.0, 3.0, 2.0, 4.0], atol=1e-12)



def test_the_count_follows_the_correlation_the_field_is_told_to_have():
    """With the gaussian kernel (the field's default shape) members at L / 2 and L count
    0.88 and 0.61 of one, not exp(-1/2) and exp(-1); the setting reaches the variances."""
    pf = np.zeros(3, int)
    xy = np.array([[0.0, 0.0], [100.0, 0.0], [200.0, 0.0]])
    g = map_neighbour_counts(pf, xy, 200.0, kernel="gaussian")
    e = map_neighbour_counts(pf, xy, 200.0)
    k = np.exp(-0.5 * np.array([0.25, 1.0]))  # exp(-d^2 / 2 L^2) at L / 2, L
    np.testing.assert_allclose(g, [1 + k[0] + k[1], 1 + 2 * k[0], 1 + k[0] + k[1]])
    np.testing.assert_allclose(e, [1 + np.exp(-0.5) + np.exp(-1.0), 1 + 2 * np.exp(-0.5), 1 + np.exp(-0.5) + np.exp(-1.0)])
    assert np.all(g > e)  # alike at short range: counted more often
    cfg = _held_config()
    cfg = replace(cfg, road=replace(cfg.road, map_error_kernel="gaussian"))
    np.testing.assert_allclose(held_map_variances(cfg, pf, xy), 2.25 * g)
    # far beyond L the gaussian field is independent sooner than the exponential one
    far = np.array([[0.0, 0.0], [600.0, 0.0]])
    assert map_neighbour_counts(np.zeros(2, int), far, 200.0, kernel="gaussian")[0] < \
        map_neighbour_counts(np.zeros(2, int), far, 200.0)[0]

@pytest.mark.parametrize("kernel", ["exponential", "gaussian"])
def test_the_compiled_count_is_the_padded_numpy_reference(kernel):
    """Filters of 1..40 members in no order, some positions and directions NaN: the same
    counts to rounding, filter by filter."""
    rng = np.random.default_rng(7)
    pf = rng.permutation(np.repeat(np.arange(60), rng.integers(1, 41, 60)))
    xy = rng.uniform(-800, 800, (pf.size, 2))
    xy[rng.random(pf.size) < 0.03] = np.nan
    head = rng.uniform(0, 360, pf.size)
    head[rng.random(pf.size) < 0.1] = np.nan
    for h in (None, head):
        np.testing.assert_allclose(map_neighbour_counts(pf, xy, 250.0, h, kernel),
                                   map_neighbour_counts_numpy(pf, xy, 250.0, h, kernel), rtol=1e-12, atol=1e-14)


def test_the_counts_take_the_directions_of_the_nearest_lanes(grid_lane_map):
    """On the grid's crossing: two cars on the east-west street and two on the north-south
    one each count two (not four)."""
    from icl_sumo.experiment.synthetic import road_lanes

    ew, ns = road_lanes(grid_lane_map, "ew"), road_lanes(grid_lane_map, "ns")
    lanes = np.r_[ew[[0, 5]], ns[[1, 6]]]
    shapes = grid_lane_map.lane_shapes()
    xy = np.array([shapes[i][len(shapes[i]) // 2] if len(shapes[i]) > 2 else shapes[i].mean(axis=0) for i in lanes])
    q = grid_lane_map.nearest(xy[:, 0], xy[:, 1])
    m = held_map_variances(_held_config(length_m=1e6), np.zeros(4, int), xy, grid_lane_map)
    head = q.heading_deg
    want = 2.25 * map_neighbour_counts(np.zeros(4, int), xy, 1e6, head)
    np.testing.assert_allclose(m, want)
    same = np.abs(np.cos(np.radians(head[:, None] - head[None, :]))) > 0.99
    assert same.sum(axis=1).tolist() == [2, 2, 2, 2]  # the two streets of the test
    np.testing.assert_allclose(m, 2.25 * 2.0, rtol=1e-3)  # (the distances: exp(-d / 1e6))
    # the pairs' vehicles given (each vehicle a member of two filters): the same answer
    pf, pv = np.array([0, 0, 0, 0, 1, 1, 1, 1]), np.array([0, 1, 2, 3, 3, 2, 1, 0])
    cfg = _held_config(length_m=1e6)
    np.testing.assert_array_equal(held_map_variances(cfg, pf, xy[pv], grid_lane_map, vehicle=pv),
                                  held_map_variances(cfg, pf, xy[pv], grid_lane_map))


def _measurement(rng, k, p):
    h = rng.uniform(0, 2 * np.pi, (k, p))
    return RoadMeasurement(log_lik=rng.uniform(-7, 0, (k, p)), shift_m=0.3 * rng.standard_normal((k, p, 2)),
                           normal=np.stack([-np.cos(h), np.sin(h)], axis=-1), var_ratio=rng.uniform(1e-6, 1.0, (k, p)),
                           sigma_m=rng.uniform(0.2, 3.0, (k, p)), gain_per_m=np.zeros((k, p)),
                           lane=rng.integers(-1, 5, (k, p)))


def test_the_pair_estimates_are_the_fix_errors_share_compiled_and_numpy():
    rng = np.random.default_rng(5)
    f, k, p = 4, 25, 48
    w_f = rng.dirichlet(np.ones(p), size=f)
    pf = np.sort(rng.integers(0, f, k))
    mu = 0.5 * rng.standard_normal((k, p, 2))
    r = _spd(rng, k)
    m2 = 2.25
    cov = r + m2 * np.eye(2)
    meas = _measurement(rng, k, p)
    gc = rng.standard_normal((k, p, 2))
    standing = rng.random(k) < 0.4
    a = fix_share(r, m2)
    split = (a, r - a @ cov @ a)
    got = condition_pairs(w_f, pf, mu, cov, meas, gc, standing, split=split)
    want = condition_pairs_numpy(w_f, pf, mu, cov, meas, gc, standing, split=split)
    for name, g, w in zip(("mu_store", "cov_store", "log_z_store", "err", "pcov"), got, want):
        np.testing.assert_allclose(g, w, rtol=1e-11, atol=1e-12, err_msg=name)
    plain = condition_pairs_numpy(w_f, pf, mu, cov, meas, gc, standing)
    for g, w in zip(got[:3], plain[:3]):  # what is stored is the sum's state either way
        np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-13)
    # the fix error's part is the share of the sum's: its mean, and (a moving member) the
    # fix's prior less the share of what the road taught the sum, R - A (S - Q) A, plus the
    # particles' spread of G C + A mu
    w = w_f[pf]
    np.testing.assert_allclose(got[3], np.einsum("kij,kj->ki", a, plain[3]), atol=1e-12)
    mv = ~standing
    q_post = plain[1][mv]
    u = (mu - meas.shift_m)[mv] @ a[mv]
    dev = gc[mv] + u
    d = dev - np.einsum("kp,kpi->ki", w[mv], dev)[:, None, :]
    spread = np.swapaxes(d * w[mv][..., None], 1, 2) @ d
    np.testing.assert_allclose(got[4][mv], spread + r[mv] - a[mv] @ (cov[mv] - q_post) @ a[mv], atol=1e-10)
    # with no map error the split is the identity: the plain estimates
    eye = np.broadcast_to(np.eye(2), (k, 2, 2)).copy()
    same = condition_pairs(w_f, pf, mu, cov, meas, gc, standing, split=(eye, np.zeros((k, 2, 2))))
    for g, w_ in zip(same, condition_pairs(w_f, pf, mu, cov, meas, gc, standing)):
        np.testing.assert_allclose(g, w_, rtol=1e-12, atol=1e-13)
    assert w.shape == (k, p)
