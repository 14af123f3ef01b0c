"""The common (satellite) pseudo-range errors: Gauss-Markov statistics, elevation factors,
Klobuchar, the error budget, seeded draws (the per-receiver errors: test_simulator.py)."""

from __future__ import annotations

import numpy as np
import pytest

from icl_sumo.constants import C_MPS
from icl_sumo.gnss.config import GnssConfig
from icl_sumo.gnss.errors import (
    CommonErrorModel,
    common_sigma_m,
    elevation_factor,
    gm_phi,
    klobuchar_delay_m,
    tropo_mapping,
)

PRN = np.arange(1, 33)
EL = np.full(32, 45.0)
AZ = np.linspace(0, 350, 32)


def _series(cfg, seed, n_steps, dt_s, prn=PRN):
    model = CommonErrorModel(cfg, np.random.default_rng(seed))
    out = np.empty((n_steps, prn.size))
    for k in range(n_steps):
        model.step(k * dt_s, prn, EL[: prn.size], AZ[: prn.size], 1.2e9 + k * dt_s, 42.3, -83.7)
        out[k] = model.components_m["clock_orbit"]
    return out, model


def test_elevation_factor_and_tropo_mapping():
    assert float(elevation_factor(90.0)) == pytest.approx(1.0)
    assert float(elevation_factor(10.0)) == pytest.approx(np.sqrt(0.5 + 0.5 / np.sin(np.radians(10)) ** 2))
    assert float(elevation_factor(10.0)) == pytest.approx(4.13, abs=0.01)
    assert float(elevation_factor(-5.0)) == float(elevation_factor(1.0))  # clipped at 1 deg
    assert float(tropo_mapping(90.0)) == pytest.approx(1.0, abs=1e-4)
    m = tropo_mapping(np.array([90.0, 45.0, 20.0, 10.0, 5.0]))
    assert np.all(np.diff(m) > 0) and m[3] == pytest.approx(5.55, abs=0.05)
    assert float(gm_phi(0.0, 10.0)) == 1.0 and float(gm_phi(10.0, 10.0)) == pytest.approx(np.exp(-1))


def test_klobuchar_night_floor_and_obliquity():
    zeros = np.zeros(4)
    zenith = float(klobuchar_delay_m(zeros, zeros, 42.3, -83.7, 90.0, 0.0, 0.0))
    assert zenith == pytest.approx(5e-9 * C_MPS * (1 + 16 * 0.03**3))  # 5 ns at night, 1.5 m
    low = float(klobuchar_delay_m(zeros, zeros, 42.3, -83.7, 10.0, 0.0, 0.0))
    assert low / zenith == pytest.approx((1 + 16 * (0.53 - 10 / 180) ** 3) / (1 + 16 * 0.03**3))
    # the broadcast coefficients of brdc2800.15n: the afternoon delay is well above the floor
    alpha = np.array([1.490e-8, 2.235e-8, -1.192e-7, -1.192e-7])
    beta = np.array([1.167e5, 1.638e5, -1.311e5, -4.588e5])
    local_2pm = (14 - (-83.7 / 15)) * 3600.0  # GPS seconds of the day at 14:00 local solar time
    day = float(klobuchar_delay_m(alpha, beta, 42.3, -83.7, 90.0, 0.0, local_2pm))
    assert 2.0 * zenith < day < 20.0


def test_common_errors_have_the_budgets_spread_and_the_gauss_markov_correlation():
    cfg = GnssConfig(sat_clock_orbit_tau_s=100.0)
    series, _ = _series(cfg, seed=3, n_steps=400, dt_s=50.0)  # 32 satellites, 400 steps of tau / 2
    assert series.std() == pytest.approx(cfg.sat_clock_orbit_sigma_m, rel=0.06)
    lag1 = np.corrcoef(series[:-1].ravel(), series[1:].ravel())[0, 1]
    assert lag1 == pytest.approx(np.exp(-0.5), abs=0.03)
    # the budget a receiver assumes: the stationary spread of clock/orbit, iono and troposphere
    sig = common_sigma_m(cfg, np.array([90.0, 10.0]), np.array([0.0, 4.0]))
    want = np.sqrt(cfg.sat_clock_orbit_sigma_m**2 + (cfg.iono_residual_fraction * np.array([0.0, 4.0])) ** 2
                   + (cfg.tropo_zenith_sigma_m * tropo_mapping(np.array([90.0, 10.0]))) ** 2)
    np.testing.assert_allclose(sig, want)
    np.testing.assert_allclose(common_sigma_m(GnssConfig(common_scale=2.0), [90.0], [0.0]),
                               2 * common_sigma_m(GnssConfig(), [90.0], [0.0]))
    assert np.all(common_sigma_m(GnssConfig(zero_noise=True), [30.0, 60.0], [3.0, 3.0]) == 0.0)


def test_seeded_draws_repeat_and_a_risen_satellite_starts_afresh():
    cfg = GnssConfig()
    a, _ = _series(cfg, seed=8, n_steps=5, dt_s=1.0)
    b, _ = _series(cfg, seed=8, n_steps=5, dt_s=1.0)
    c, _ = _series(cfg, seed=9, n_steps=5, dt_s=1.0)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    # 1 s of a 2 h process barely moves; a satellite that set and rose is drawn anew
    assert np.abs(np.diff(a, axis=0)).max() < 0.1 * cfg.sat_clock_orbit_sigma_m
    model = CommonErrorModel(cfg, np.random.default_rng(1))
    first = model.step(0.0, np.array([5, 6]), np.array([45.0, 45.0]), np.zeros(2), 1.2e9, 42.3, -83.7)
    model.step(1.0, np.array([6]), np.array([45.0]), np.zeros(1), 1.2e9 + 1, 42.3, -83.7)  # PRN 5 sets
    again = model.step(2.0, np.array([5, 6]), np.array([45.0, 45.0]), np.zeros(2), 1.2e9 + 2, 42.3, -83.7)
    assert abs(again[1] - first[1]) < 0.1 and abs(again[0] - first[0]) > 1e-3
    zero = CommonErrorModel(GnssConfig(zero_noise=True), np.random.default_rng(1))
    assert np.all(zero.step(0.0, PRN, EL, AZ, 1.2e9, 42.3, -83.7) == 0.0)


def test_the_budget_s_correlation_time_is_the_one_process_with_its_variance_and_increments():
    """``common_tau_s``: per satellite the Gauss-Markov correlation time whose process has
    the budget's variance and the same variance of short increments as the sum of its parts
    (clock/orbit 2 h, ionosphere 30 min, troposphere 1 h); between the parts' times, near the
    ionosphere's where its residual dominates."""
    from icl_sumo.gnss.errors import common_tau_s, tropo_mapping

    cfg = GnssConfig()
    el = np.array([15.0, 45.0, 80.0])
    klob = np.array([6.0, 3.0, 1.5])
    tau = common_tau_s(cfg, el, klob)
    parts = np.stack([np.full(3, cfg.sat_clock_orbit_sigma_m**2), (cfg.iono_residual_fraction * klob) ** 2,
                      (cfg.tropo_zenith_sigma_m * tropo_mapping(el)) ** 2])
    taus = np.array([cfg.sat_clock_orbit_tau_s, cfg.iono_tau_s, cfg.tropo_tau_s])[:, None]
    np.testing.assert_allclose(tau, parts.sum(0) / (parts / taus).sum(0), rtol=1e-12)
    assert np.all((tau > cfg.iono_tau_s) & (tau < cfg.sat_clock_orbit_tau_s))
    assert tau[0] < tau[2] < 3000.0  # a large ionosphere pulls it to its 30 min
    no_iono = common_tau_s(cfg, el, np.zeros(3))  # the clock's 2 h, less a low satellite's troposphere
    assert np.all((no_iono > cfg.tropo_tau_s) & (no_iono <= cfg.sat_clock_orbit_tau_s))
