"""The common errors' error budget: the spread of the GNSS model itself, and the filters'
per-satellite prior when ``estimation.prior = "budget"`` (raw's covariance from it: test_raw.py)."""

from __future__ import annotations

import numpy as np
import pytest

from icl_sumo.errors import IclError
from icl_sumo.estimation.rbpf import FastRbpfBank, condition_new_columns, condition_prior
from icl_sumo.estimation.rbpf_exact import ExactRbpf
from icl_sumo.estimation.runner import MechanismRunner
from icl_sumo.gnss.config import GnssConfig
from icl_sumo.gnss.errors import common_sigma_m
from icl_sumo.gnss.simulator import GnssSimulator
from icl_sumo.network.geo import GeoFrame
from icl_sumo.experiment.synthetic import estimation_config, estimator_input, make_scenario, receiver_fixes, road_lanes


def _epochs(cfg: GnssConfig, seeds, times_s):
    frame = GeoFrame.ann_arbor()
    for seed in seeds:
        sim = GnssSimulator(cfg, frame, np.random.SeedSequence(seed))
        for t in times_s:
            yield sim, sim.epoch(float(t), ["a", "b"], [0.0, 800.0], [0.0, -500.0])


@pytest.mark.parametrize("utc, scale", [("2015-10-07T11:30:00Z", 1.0), ("2015-10-07T16:00:00Z", 1.0),
                                        ("2015-10-07T11:30:00Z", 2.5)])
def test_the_budget_is_the_spread_of_the_common_errors(utc, scale):
    """Each satellite's common error divided by its budget sigma has unit variance (pooled
    over satellites, times of day and seeds): the budget is the model's own spread, and
    it follows the time of day (the ionosphere at noon) and gnss.common_scale."""
    cfg = GnssConfig(start_utc=utc, common_scale=scale)
    z, sig = [], []
    for _, ep in _epochs(cfg, range(1, 121), [0.0]):  # independent draws: one epoch per seed
        z.append(ep.truth.common_m / ep.observed.common_sigma_m)
        sig.append(ep.observed.common_sigma_m)
    z = np.concatenate(z)
    assert z.size > 800
    assert np.var(z) == pytest.approx(1.0, abs=0.15)  # ~1,200 draws, half of them nearly shared per seed (troposphere)
    print(utc, scale, "budget RMS per satellite", float(np.sqrt(np.mean(np.square(np.concatenate(sig))))))


def test_the_budget_is_zero_without_noise_and_grows_at_low_elevation():
    cfg = GnssConfig()
    el = np.array([80.0, 30.0, 10.0])
    klob = np.array([1.0, 1.8, 3.0])
    s = common_sigma_m(cfg, el, klob)
    assert np.all(np.diff(s) > 0)
    mapped_tropo = 0.2 * 1.001 / np.sqrt(0.002001 + np.sin(np.radians(80.0)) ** 2)
    assert s[0] == pytest.approx(np.sqrt(1.5**2 + 1.0**2 + mapped_tropo**2))
    assert np.all(common_sigma_m(GnssConfig(zero_noise=True), el, klob) == 0.0)


def test_the_bank_draws_each_satellite_from_its_own_prior(grid_lane_map):
    bank = FastRbpfBank(estimation_config(n_particles=4000), grid_lane_map, np.random.default_rng(0))
    bank.set_satellites([3, 7, 9], prior_sigma_m=[1.0, 4.0, np.nan])  # NaN: the setting (5 m)
    bank.set_filters(["a"])
    assert np.std(bank.bias_m[0], axis=0) == pytest.approx([1.0, 4.0, 5.0], rel=0.05)
    bank.set_satellites([3, 7, 9, 12], prior_sigma_m=[1.0, 4.0, 2.0, 0.5])  # a rising satellite
    assert np.std(bank.bias_m[0, :, 3]) == pytest.approx(0.5, rel=0.05)
    assert np.std(bank.bias_m[0, :, 2]) == pytest.approx(5.0, rel=0.05)  # kept columns keep their draws
    with pytest.raises(IclError, match="one per satellite"):
        bank.set_satellites([3, 7], prior_sigma_m=[1.0, 2.0, 3.0])


@pytest.mark.slow
def test_the_runner_hands_the_budget_to_the_filters_only_when_asked(grid_lane_map):
    ew, ns = road_lanes(grid_lane_map, "ew"), road_lanes(grid_lane_map, "ns")
    sc = make_scenario(grid_lane_map, np.r_[ew[[0, 3]], ns[[1, 4]]], n_epochs=3, seed=2)
    fixes = receiver_fixes(sc)
    budget = np.linspace(1.0, 3.0, len(sc.prn))
    seen = {}
    for prior in ("fixed", "budget"):
        run = MechanismRunner(estimation_config(mechanisms=("raw", "centralized"), prior=prior), grid_lane_map,
                              np.random.default_rng(1), frame=sc.frame)
        inputs = estimator_input(sc, fixes[0], 0)
        inputs = type(inputs)(inputs.t_s, inputs.vehicle_ids, type(inputs.gnss)(
            *[getattr(inputs.gnss, f) for f in ("t_s", "t_gps_s", "prn", "sat_ecef_m", "pr_m", "valid", "sigma_m")],
            budget), inputs.fix, inputs.links)
        run.step(inputs)
        seen[prior] = run.mechanisms["centralized"].filters.bank.prior_sigma_m.copy()
    assert np.allclose(seen["fixed"], 5.0)
    assert np.allclose(seen["budget"], budget)


def test_conditioning_with_a_prior_per_satellite_is_the_gaussian_posterior():
    """Prior N(0, diag(sigma^2)) times a diagonal residual information: each column's
    posterior variance 1 / (1 / sigma^2 + a) and mean var * b; a rising column drawn from
    its conditional the same way."""
    sig = np.array([1.0, 3.0, 0.5])
    z = np.random.default_rng(1).standard_normal((1, 200_000, 3))
    a = np.diag([2.0, 0.1, 8.0])[None]
    b = np.array([[1.0, -0.3, 2.0]])
    post = condition_prior(sig * z, sig, a, b)[0]
    var = 1.0 / (1.0 / sig**2 + np.diag(a[0]))
    np.testing.assert_allclose(post.var(axis=0), var, rtol=0.02)
    np.testing.assert_allclose(post.mean(axis=0), var * b[0], atol=0.01)
    new = condition_new_columns(sig * z, np.array([False, True, False]), sig, a, b)[0]
    np.testing.assert_array_equal(new[:, [0, 2]], (sig * z)[0][:, [0, 2]])  # the other columns stay
    assert new[:, 1].var() == pytest.approx(var[1], rel=0.02)


def test_the_exact_filter_refuses_a_prior_of_the_wrong_length(grid_lane_map):
    flt = ExactRbpf(estimation_config(n_particles=8), grid_lane_map, GeoFrame.ann_arbor(), np.random.default_rng(0))
    flt.predict(0.0, [1, 2, 3], prior_sigma_m=[1.0, 2.0, 3.0])
    assert np.all(np.isfinite(flt.bias_m))
    with pytest.raises(IclError, match="one per satellite"):
        flt.predict(0.5, [1, 2, 3], prior_sigma_m=[1.0, 2.0])
