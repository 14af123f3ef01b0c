"""One epoch's observations as the estimators get them; a subset of vehicles keeps the satellites."""

from __future__ import annotations

import numpy as np

from icl_sumo.gnss.observation import GnssObservation


def _obs(v=4, s=3, common=True):
    rng = np.random.default_rng(2)
    return GnssObservation(10.0, 1.2e9, np.array([3, 9, 17][:s]), rng.normal(size=(s, 3)) * 2e7,
                           rng.normal(2e7, 1e3, (v, s)), rng.random((v, s)) > 0.2, rng.uniform(1, 3, (v, s)),
                           np.array([1.0, 2.0, 3.0][:s]) if common else None)


def test_take_keeps_the_rows_of_the_chosen_vehicles_in_their_order():
    obs = _obs()
    sub = obs.take(np.array([2, 0]))
    assert obs.n_vehicles == 4 and sub.n_vehicles == 2
    np.testing.assert_array_equal(sub.pr_m, obs.pr_m[[2, 0]])
    np.testing.assert_array_equal(sub.valid, obs.valid[[2, 0]])
    np.testing.assert_array_equal(sub.sigma_m, obs.sigma_m[[2, 0]])
    # the satellites are the epoch's, whoever is kept
    assert sub.prn is obs.prn and sub.sat_ecef_m is obs.sat_ecef_m and sub.common_sigma_m is obs.common_sigma_m
    assert (sub.t_s, sub.t_gps_s) == (obs.t_s, obs.t_gps_s)


def test_take_of_no_vehicle_and_without_a_budget():
    obs = _obs(common=False)
    none = obs.take([])
    assert none.n_vehicles == 0 and none.pr_m.shape == (0, 3) and none.common_sigma_m is None
