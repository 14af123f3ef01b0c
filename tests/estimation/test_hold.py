"""Held estimates between filter updates (``estimation.update_every > 1``)."""

from __future__ import annotations

import numpy as np
import pytest

from icl_sumo.estimation.hold import HeldEstimates, align_estimate
from icl_sumo.estimation.rbpf import FixInput


def _fix(xy_m, prn, g=None):
    """FixInput of ``V`` vehicles over ``prn``; ``g[V, 2, S]`` (default: a fixed random map)."""
    xy = np.asarray(xy_m, float)
    v, s = xy.shape[0], len(prn)
    if g is None:
        g = np.random.default_rng(3).normal(size=(v, 2, s))
    return FixInput(np.asarray(prn, int), xy, np.tile(np.eye(2), (v, 1, 1)), g)


def test_align_estimate_moves_kept_columns_and_fills_new_satellites():
    bias = np.array([1.0, 2.0, 3.0])
    out = align_estimate([5, 7, 9], bias, [9, 12, 5])
    assert out.tolist() == [3.0, 0.0, 1.0]  # PRN 9, new 12 (fill 0), PRN 5; PRN 7 dropped
    out = align_estimate([5, 7, 9], bias, [9, 12, 5], fill=np.array([-1.0, -2.0, -3.0]))
    assert out.tolist() == [3.0, -2.0, 1.0]  # the new column from the fill vector
    assert bias.tolist() == [1.0, 2.0, 3.0]  # input untouched
    assert align_estimate([5], [1.0], []).shape == (0,)


def test_apply_corrects_each_fix_by_its_filters_common_error_with_zero_for_a_risen_satellite():
    held = HeldEstimates()
    bias = np.array([[1.0, -2.0, 0.5], [4.0, 0.0, -1.0]])  # filters "a", "b" over PRNs 3, 8, 11
    held.record([3, 8, 11], ["a", "b"], bias, np.array([50.0, 20.0]), np.array([3, 1]))
    prn = [11, 3, 21]  # PRN 8 set, PRN 21 rose since the update
    xy = np.array([[10.0, 20.0], [30.0, 40.0], [50.0, 60.0]])
    fix = _fix(xy, prn)
    out_xy, ess, b, nm, cov = held.apply(["b", "a", "zzz"], fix)
    want_b = np.array([[-1.0, 4.0, 0.0], [0.5, 1.0, 0.0]])  # filter b then a, on PRNs 11, 3, 21
    np.testing.assert_allclose(b[:2], want_b)
    for v in range(2):
        np.testing.assert_allclose(out_xy[v], xy[v] - fix.bias_to_xy[v] @ want_b[v])
    assert ess[:2].tolist() == [20.0, 50.0] and nm.tolist() == [1, 3, 0]
    # a vehicle of an unknown filter keeps its fix, with NaN / 0 elsewhere
    assert out_xy[2].tolist() == [50.0, 60.0] and np.isnan(ess[2]) and np.isnan(b[2]).all()
    assert np.isnan(cov).all()  # no vehicles recorded
    assert fix.xy_m[0].tolist() == [10.0, 20.0]  # the input fix is not changed in place


def test_a_vehicle_without_a_fix_gets_no_estimate():
    held = HeldEstimates()
    held.record([1], ["a"], np.array([[2.0]]), np.array([10.0]), np.array([2]))
    out_xy, ess, b, nm, _ = held.apply(["a", "a"], _fix([[np.nan, np.nan], [0.0, 0.0]], [1]))
    assert np.isnan(out_xy[0]).all() and np.isnan(ess[0]) and nm.tolist() == [0, 2]
    assert np.isfinite(out_xy[1]).all() and ess[1] == 10.0


def test_recorded_fix_error_decays_with_tau_and_its_covariance_is_carried():
    held = HeldEstimates()
    held.record([1, 2], ["a"], np.zeros((1, 2)), np.array([10.0]), np.array([2]))
    err = np.array([[2.0, -4.0], [9.0, 9.0]])
    cov = np.array([np.diag([0.5, 0.25]), np.full((2, 2), np.nan)])  # vehicle "w" had no estimate
    held.record_vehicles(100.0, ["v", "w"], err, cov)
    fix = _fix([[0.0, 0.0], [1.0, 1.0]], [1, 2], g=np.zeros((2, 2, 2)))
    xy, _, _, _, c = held.apply(["a", "a"], fix, vehicle_ids=["v", "w"], t_s=103.0, tau_s=6.0)
    rho = np.exp(-3.0 / 6.0)
    np.testing.assert_allclose(xy[0], -rho * err[0])
    np.testing.assert_allclose(c[0], np.diag([0.5, 0.25]))
    assert xy[1].tolist() == [1.0, 1.0] and np.isnan(c[1]).all()  # not recorded: no correction
    # at the update itself the whole error is taken off; without a time constant none of it
    xy0, *_ = held.apply(["a", "a"], fix, vehicle_ids=["v", "w"], t_s=100.0, tau_s=6.0)
    np.testing.assert_allclose(xy0[0], -err[0])
    xy_no, _, _, _, c_no = held.apply(["a", "a"], fix, vehicle_ids=["v", "w"], t_s=103.0, tau_s=0.0)
    assert xy_no[0].tolist() == [0.0, 0.0] and np.allclose(c_no[0], np.diag([0.5, 0.25]))


def test_estimate_of_is_none_for_an_unknown_or_non_finite_filter():
    held = HeldEstimates()
    assert held.estimate_of("a") is None
    held.record([1, 2], ["a", "b"], np.array([[1.0, 2.0], [np.nan, 0.0]]), np.ones(2), np.ones(2, int))
    assert held.estimate_of("a").tolist() == [1.0, 2.0]
    assert held.estimate_of("b") is None and held.estimate_of("c") is None


@pytest.mark.parametrize("n_vehicles", [1, 4])
def test_apply_of_an_empty_record_returns_the_fixes_unchanged(n_vehicles):
    fix = _fix(np.arange(2.0 * n_vehicles).reshape(n_vehicles, 2), [4, 5])
    xy, ess, b, nm, cov = HeldEstimates().apply([None] * n_vehicles, fix, vehicle_ids=list(range(n_vehicles)),
                                               t_s=1.0, tau_s=5.0)
    np.testing.assert_array_equal(xy, fix.xy_m)
    assert np.isnan(ess).all() and b.shape == (n_vehicles, 2) and (nm == 0).all() and cov.shape == (n_vehicles, 2, 2)
