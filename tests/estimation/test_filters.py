"""The keyed filter sets behind every filter mechanism (icl_sumo/estimation/filters.py):
FastFilters (one batched bank) and ExactFilters (an EKF per particle) run the same
FilterPlan on a tiny synthetic case (four cars on a netgenerate grid, a common error that
moves the fixes by about 3.6 m): what the update gives back, who reports, splits and
fresh filters, dropped keys, and seeded reproducibility."""

from __future__ import annotations

import numpy as np
import pytest

from icl_sumo.estimation.config import RoadConfig
from icl_sumo.estimation.filters import ExactFilters, FastFilters, FilterPlan
from icl_sumo.estimation.rbpf import fix_input_from_receiver
from icl_sumo.experiment.synthetic import (estimation_config, estimator_input, make_scenario, receiver_fixes,
                                           road_lanes)

KINDS = ("fast", "exact")


@pytest.fixture(scope="module")
def case(grid_lane_map):
    ew, ns = road_lanes(grid_lane_map, "ew"), road_lanes(grid_lane_map, "ns")
    sc = make_scenario(grid_lane_map, np.r_[ew[[0, 5]], ns[[1, 6]]], n_epochs=80, noise_sigma_m=1.0, seed=4,
                       shift_xy_m=(3.0, -2.0))
    return grid_lane_map, sc, receiver_fixes(sc)


def _filters(kind, case, cfg, seed=3):
    lm, sc, _ = case
    rng = np.random.default_rng(seed)
    return FastFilters(cfg, lm, rng) if kind == "fast" else ExactFilters(cfg, lm, sc.frame, rng)


def _plan(keys, parents, pf, pv, report):
    return FilterPlan(list(keys), list(parents), np.asarray(pf, int), np.asarray(pv, int), np.asarray(report, int))


def _epoch(case, k):
    _, sc, fixes = case
    return fix_input_from_receiver(fixes[k], sc.prn), estimator_input(sc, fixes[k], k)


def test_n_members_counts_each_filter_s_pairs():
    assert _plan(["a", "b", "c"], [None] * 3, [0, 0, 2], [0, 1, 2], [0, 1, 2]).n_members.tolist() == [2, 0, 1]
    assert _plan([], [], [], [], []).n_members.shape == (0,)


@pytest.mark.parametrize("kind", KINDS)
def test_an_update_s_estimates_and_who_reports(kind, case):
    """Shapes; a vehicle without a report pair has no estimate; each estimate is its fix
    minus the common error its filter estimates minus its own error part."""
    _, sc, _ = case
    cfg = estimation_config(n_particles=40)
    fs = _filters(kind, case, cfg)
    plan = _plan(["a", "b"], ["a", "b"], [0, 0, 1, 1], [0, 1, 2, 3], [0, 1, 2, -1])
    for k in range(0, 12, 3):
        fi, inp = _epoch(case, k)
        u = fs.update(sc.t_s[k], plan, fi, inp)
    s = len(sc.prn)
    assert u.bias_m.shape == (2, s) and u.ess.shape == (2,) and u.xy_m.shape == (4, 2)
    assert u.cov_xy_m2.shape == (4, 2, 2) and u.error_m.shape == (4, 2)
    assert np.isfinite(u.bias_m).all() and ((u.ess >= 1.0) & (u.ess <= 40.0 + 1e-9)).all()
    assert np.isnan(u.xy_m[3]).all() and np.isnan(u.cov_xy_m2[3]).all() and (u.error_m[3] == 0).all()
    assert np.isfinite(u.xy_m[:3]).all() and np.isfinite(u.cov_xy_m2[:3]).all()
    g = np.asarray(fi.bias_to_xy, float)
    rebuilt = np.asarray(fi.xy_m, float) - np.einsum("vks,vs->vk", g, u.bias_m[[0, 0, 1, 1]]) - u.error_m
    np.testing.assert_allclose(rebuilt[:3], u.xy_m[:3], atol=1e-9)
    for c in u.cov_xy_m2[:3]:  # a covariance: symmetric, positive definite
        np.testing.assert_allclose(c, c.T, atol=1e-9)
        assert np.linalg.eigvalsh(c).min() > 0


@pytest.mark.parametrize("kind", KINDS)
def test_one_filter_of_all_four_cars_removes_most_of_the_common_error(kind, case):
    _, sc, fixes = case
    fs = _filters(kind, case, estimation_config(n_particles=60, road=RoadConfig(conditioning=False)))
    plan = _plan(["all"], ["all"], [0, 0, 0, 0], [0, 1, 2, 3], [0, 1, 2, 3])
    err, raw = [], []
    for k in range(0, 80, 2):
        fi, inp = _epoch(case, k)
        u = fs.update(sc.t_s[k], plan, fi, inp)
        err.append(np.linalg.norm(u.xy_m - sc.truth_xy_m[k], axis=1).mean())
        raw.append(np.linalg.norm(fixes[k].xy_m - sc.truth_xy_m[k], axis=1).mean())
    assert np.mean(raw[-10:]) > 2.5  # the common error is there ...
    assert np.mean(err[-10:]) < 0.35 * np.mean(raw[-10:])  # ... and the filter takes most of it out
    assert fs.bursts >= 0 and (kind == "fast" or fs.bursts == 0)


@pytest.mark.parametrize("kind", KINDS)
def test_a_split_copies_its_parent_and_a_new_key_starts_from_the_prior(kind, case):
    """Without drift, a filter split from 'a' with a's members ends the update exactly where
    'a' does; a fresh key with the same members starts from the prior and does not."""
    _, sc, _ = case
    fs = _filters(kind, case, estimation_config(n_particles=40, road=RoadConfig(conditioning=False),
                                                dynamics="random_walk", random_walk_sigma_mps=0.0))
    for k in range(0, 30, 3):
        fi, inp = _epoch(case, k)
        fs.update(sc.t_s[k], _plan(["a"], ["a"], [0, 0], [0, 1], [0, 1, -1, -1]), fi, inp)
    fi, inp = _epoch(case, 30)
    u = fs.update(sc.t_s[30], _plan(["a", "a2", "c"], ["a", "a", None], [0, 0, 1, 1, 2, 2], [0, 1, 0, 1, 0, 1],
                                    [0, 1, -1, -1]), fi, inp)
    np.testing.assert_array_equal(u.bias_m[0], u.bias_m[1])
    assert u.ess[0] == u.ess[1]
    assert np.abs(u.bias_m[2] - u.bias_m[0]).max() > 1.0  # 40 prior draws of 5 m: not a's converged estimate
    if kind == "exact":
        assert list(fs.filters) == ["a", "a2", "c"] and fs.filters["a2"] is not fs.filters["a"]
    # a key left out of the plan is dropped: naming it as a parent later gives a fresh filter
    fs.update(sc.t_s[31], _plan(["c"], ["c"], [0, 0], [0, 1], [0, 1, -1, -1]), *_epoch(case, 31))
    if kind == "fast":
        assert fs.bank.row_of("a") == -1 and fs.bank.row_of("c") == 0
    else:
        assert list(fs.filters) == ["c"]


@pytest.mark.parametrize("kind", KINDS)
def test_the_same_seed_gives_the_same_numbers_to_the_bit(kind, case):
    _, sc, _ = case
    cfg = estimation_config(n_particles=30)
    plan = _plan(["a", "b"], ["a", "b"], [0, 0, 1, 1], [0, 1, 2, 3], [0, 1, 2, 3])
    runs = []
    for seed in (11, 11, 12):
        fs = _filters(kind, case, cfg, seed)
        for k in range(0, 10, 2):
            u = fs.update(sc.t_s[k], plan, *_epoch(case, k))
        runs.append(np.r_[u.bias_m.ravel(), u.xy_m.ravel()])
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])
