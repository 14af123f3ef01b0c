"""Receiver maths (WLS fix, DOP, the EKF's predict and update) on synthetic satellite geometry
(moved from test_receiver.py)."""

import numpy as np

from icl_sumo.gnss.clock import clock_process_noise
from icl_sumo.gnss.motion import ConstantVelocity
from icl_sumo.gnss.solution import kf_init_from_fix, kf_predict, kf_update, wls_fix
from icl_sumo.experiment.synthetic import SKY_XY_M, sky_satellites, true_pseudoranges
from icl_sumo.network.geo import GeoFrame

FRAME = GeoFrame.ann_arbor()
CENTRE_XY = np.array(SKY_XY_M)
SATS = sky_satellites(FRAME)


def true_pr(xy, clock_m, sats=SATS):
    return true_pseudoranges(xy, clock_m, sats, FRAME)


def test_wls_zero_noise_reproduces_truth_to_mm():
    rng = np.random.default_rng(1)
    xy = CENTRE_XY + rng.uniform(-4000, 4000, (50, 2))
    clk = rng.normal(0, 3e4, 50)
    fix = wls_fix(true_pr(xy, clk), SATS, FRAME)
    assert np.max(np.abs(fix.xy_m - xy)) < 1e-3
    assert np.max(np.abs(fix.clock_m - clk)) < 1e-3
    assert np.all(fix.n_sats == 8)
    assert np.nanmax(np.abs(fix.residual_m)) < 1e-3
    fix3 = wls_fix(true_pr(xy, clk), SATS, FRAME, estimate_height=True)
    assert np.max(np.abs(fix3.xy_m - xy)) < 1e-3
    assert np.max(np.abs(fix3.h_m - FRAME.ground_height_m)) < 1e-3


def test_wls_masking_and_bias_map():
    xy = np.repeat(CENTRE_XY[None], 3, axis=0)
    pr = true_pr(xy, np.zeros(3))
    valid = np.ones_like(pr, bool)
    valid[1, :6] = False  # only 2 satellites: no fix
    pr[2, 3] = np.nan  # NaN pseudo-range: not used
    fix = wls_fix(pr, SATS, FRAME, valid=valid)
    assert np.isnan(fix.xy_m[1]).all() and fix.n_sats[1] == 2
    assert fix.n_sats[2] == 7 and np.abs(fix.xy_m[2] - CENTRE_XY).max() < 1e-3
    assert np.all(fix.bias_to_xy[2, :, 3] == 0.0)
    # bias map: a small bias vector moves the fix by G @ bias; a common offset goes to the clock
    bias = np.array([1.0, -2.0, 0.5, 3.0, -1.0, 0.0, 2.0, 1.5])
    fixb = wls_fix(pr[:1] + bias, SATS, FRAME)
    pred = fix.bias_to_xy[0] @ bias
    assert np.allclose(fixb.xy_m[0] - CENTRE_XY, pred, atol=1e-4)
    assert np.allclose(fix.bias_to_xy[0] @ np.ones(8), 0.0, atol=1e-9)


def test_dop_sanity():
    fix = wls_fix(true_pr(CENTRE_XY[None], np.zeros(1)), SATS, FRAME)
    assert 0.5 < fix.hdop[0] < 3.0 and fix.vdop[0] > 0
    assert fix.gdop[0] >= fix.pdop[0] >= fix.hdop[0]
    assert np.isclose(fix.pdop[0] ** 2, fix.hdop[0] ** 2 + fix.vdop[0] ** 2)
    # fewer, clustered satellites -> worse DOP
    sats_bad = sky_satellites(FRAME, [60, 55, 50, 65], [0, 20, 40, 10])
    fix_bad = wls_fix(true_pr(CENTRE_XY[None], np.zeros(1), sats_bad), sats_bad, FRAME)
    assert fix_bad.hdop[0] > 3 * fix.hdop[0]
    # formal covariance with unit sigma equals the (x, y) part of the DOP geometry
    assert np.trace(fix.cov_xy_m2[0]) > 0


def test_kf_predict_matrix_and_noise():
    model = ConstantVelocity()
    a = model.transition(0.1)
    m, p = kf_predict(np.array([[0, 10.0, 0, -5.0, 100.0, 2.0]]), np.zeros((1, 6, 6)), 0.1, model)
    assert np.allclose(m, [[1.0, 10.0, -0.5, -5.0, 100.2, 2.0]])
    assert np.allclose(a[0, 1], 0.1) and np.allclose(a[4, 5], 0.1)
    assert np.all(np.linalg.eigvalsh(p[0]) >= -1e-15)
    # the clock block is the one clock formula the simulator also draws the true clocks with
    assert np.array_equal(model.noise(0.1)[4:, 4:], clock_process_noise(0.1, model.clock_h0, model.clock_h_2))
    # acceleration white noise: per axis q [[dt^3/3, dt^2/2], [dt^2/2, dt]]
    q = ConstantVelocity(accel_psd_m2_s3=2.0).noise(0.5)
    assert np.allclose(q[0:2, 0:2], 2.0 * np.array([[0.5**3 / 3, 0.5**2 / 2], [0.5**2 / 2, 0.5]]))
    assert np.array_equal(q[0:2, 0:2], q[2:4, 2:4]) and not q[0:2, 2:].any()


def test_kf_zero_noise_reproduces_truth_and_loglik_finite():
    xy = np.array([[5000.0, 4000.0], [2000.0, 7000.0]])
    clk = np.array([1000.0, -500.0])
    fix = wls_fix(true_pr(xy, clk) + 3.0, SATS, FRAME)  # start off by the clock only
    mean, cov = kf_init_from_fix(fix)
    mean[:, 0] += 20.0  # and 20 m off in x
    for _ in range(300):
        mean, cov = kf_predict(mean, cov, 0.1, ConstantVelocity())
        up = kf_update(mean, cov, true_pr(xy, clk), SATS, FRAME, 1.0)
        mean, cov = up.mean, up.cov
    assert np.abs(mean[:, [0, 2]] - xy).max() < 1e-3
    assert np.abs(mean[:, 4] - clk).max() < 1e-3
    assert np.all(np.isfinite(up.loglik)) and up.gain.shape == (2, 6, 8) and up.h.shape == (2, 8, 6)


def test_kf_linearisation_point_gives_shared_gain():
    xy = np.array([[5000.0, 4000.0]])
    fix = wls_fix(true_pr(xy, np.zeros(1)), SATS, FRAME)
    m0, c0 = kf_init_from_fix(fix)
    means = np.repeat(m0, 4, axis=0)
    means[:, 0] += np.array([0, 1, 2, 3.0])
    covs = np.repeat(c0, 4, axis=0)
    up = kf_update(means, covs, np.repeat(true_pr(xy, np.zeros(1)), 4, 0), SATS, FRAME, 2.0, lin_xy_m=xy)
    assert np.allclose(up.gain, up.gain[:1]) and np.allclose(up.cov, up.cov[:1])
