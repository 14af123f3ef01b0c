"""The filter mechanisms' shared step: report each vehicle's filter at an update, hold in between
(a stand-in filter set with known results, so each number can be followed)."""

from __future__ import annotations

import numpy as np

from icl_sumo.comms.channel import Links
from icl_sumo.estimation.filters import FilterPlan, FilterUpdate
from icl_sumo.estimation.mechanism import FilterMechanism, StepContext
from icl_sumo.estimation.rbpf import FixInput

PRN = np.array([4, 9])
BIAS = np.array([[1.0, -2.0], [0.5, 3.0]])  # filters "g", "h"
ESS = np.array([40.0, 12.0])


class _Filters:
    """A filter set whose update returns fixed estimates (and remembers what it was given)."""

    bursts = 0

    def __init__(self):
        self.calls = []

    def update(self, t_s, plan, fix, inputs):
        self.calls.append((t_s, plan))
        v = fix.n_vehicles
        xy = np.full((v, 2), np.nan)
        cov = np.full((v, 2, 2), np.nan)
        err = np.zeros((v, 2))
        for i in range(3):  # vehicle 3 has no estimate
            xy[i] = fix.xy_m[i] - fix.bias_to_xy[i] @ BIAS[plan.pair_filter[plan.report_pair[i]]]
            cov[i] = np.eye(2) * (i + 1)
            err[i] = [0.5 * i, -0.5 * i]
        return FilterUpdate(BIAS, ESS, xy, cov, err)


class _Groups(FilterMechanism):
    name = "groups"

    def plan(self, ctx):
        return FilterPlan(["g", "h"], [None, None], np.array([0, 0, 1]), np.array([0, 1, 2]),
                          np.array([0, 1, 2, -1]))

    def vehicle_keys(self, vehicle_ids):
        return [{"a": "g", "b": "g", "c": "h"}.get(v) for v in vehicle_ids]


class _Inputs:
    def __init__(self, t_s, ids):
        self.t_s, self.vehicle_ids, self.links = t_s, ids, Links.empty(len(ids))


def _fix(shift=0.0):
    g = np.stack([np.eye(2)] * 4)  # bias of satellite k moves coordinate k by 1 m
    xy = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 5.0], [30.0, 5.0]]) + shift
    return FixInput(PRN, xy, np.tile(np.eye(2), (4, 1, 1)), g)


def test_an_update_reports_each_vehicles_own_filter_and_a_hold_epoch_reuses_it():
    filters = _Filters()
    mech = _Groups(filters)
    mech.fix_error_tau_s = 4.0
    ids = ["a", "b", "c", "d"]
    est = mech.step(StepContext(_Inputs(10.0, ids), _fix(), True))
    assert len(filters.calls) == 1 and filters.calls[0][0] == 10.0
    np.testing.assert_array_equal(est.n_members, [2, 2, 1, 0])
    np.testing.assert_array_equal(est.ess[:3], [40.0, 40.0, 12.0])
    np.testing.assert_array_equal(est.bias_m[:3], BIAS[[0, 0, 1]])
    assert np.isnan(est.ess[3]) and np.isnan(est.bias_m[3]).all() and np.isnan(est.x_m[3])
    assert est.x_m[2] == 20.0 - 0.5 and est.y_m[2] == 5.0 - 3.0 and est.cov_xy_m2[1, 0, 0] == 2.0
    # 2 s later, no update: the new fixes corrected by the held estimates, the fix error decayed
    held = mech.step(StepContext(_Inputs(12.0, ids), _fix(shift=1.0), False))
    assert len(filters.calls) == 1  # the filters did not run
    rho = np.exp(-2.0 / 4.0)
    for i, row in ((0, 0), (1, 0), (2, 1)):
        want = _fix(1.0).xy_m[i] - BIAS[row] - rho * np.array([0.5 * i, -0.5 * i])
        np.testing.assert_allclose([held.x_m[i], held.y_m[i]], want)
    np.testing.assert_array_equal(held.n_members, [2, 2, 1, 0])
    np.testing.assert_array_equal(held.cov_xy_m2[2], np.eye(2) * 3)
    assert held.x_m[3] == 31.0 and np.isnan(held.ess[3])  # no filter: its own fix


def test_plan_counts_members_per_filter():
    plan = FilterPlan(["a", "b", "c"], [None] * 3, np.array([0, 0, 2]), np.array([0, 1, 2]), np.array([0, 1, 2]))
    np.testing.assert_array_equal(plan.n_members, [2, 0, 1])
    assert FilterPlan([], [], np.zeros(0, int), np.zeros(0, int), np.zeros(0, int)).n_members.size == 0
