"""The centralized mechanism's plan: one filter over every vehicle with a fix, or one per group
that hears itself (the filters' accuracy on the runner: test_runner.py)."""

from __future__ import annotations

import numpy as np
import pytest

from icl_sumo.comms.channel import Links
from icl_sumo.estimation.centralized import CentralizedMechanism
from icl_sumo.estimation.mechanism import StepContext


class _Inputs:
    def __init__(self, ids, has_fix, links):
        self.vehicle_ids, self.has_fix, self.links = ids, np.asarray(has_fix, bool), links
        self.n_vehicles, self.t_s = len(ids), 0.0


IDS = ["a", "b", "c", "d", "e"]
FIX = [True, True, False, True, True]
# a <-> b hear each other, d hears e; c has no fix
LINKS = Links.from_pairs(5, [0, 1, 4], [1, 0, 3], [10.0, 10.0, 20.0], 30)


def _members(plan):
    return [sorted(IDS[v] for v in plan.pair_vehicle[plan.pair_filter == f]) for f in range(len(plan.keys))]


def test_all_scope_is_one_filter_over_every_vehicle_with_a_fix():
    mech = CentralizedMechanism(None)
    plan = mech.plan(StepContext(_Inputs(IDS, FIX, LINKS), None, True))
    assert len(plan.keys) == 1 and _members(plan) == [["a", "b", "d", "e"]]
    assert plan.report_pair[2] == -1 and IDS[plan.pair_vehicle[plan.report_pair[3]]] == "d"
    keys = mech.vehicle_keys(IDS)
    assert keys[2] is None and len({keys[i] for i in (0, 1, 3, 4)}) == 1


def test_components_scope_is_one_filter_per_group_that_hears_itself_and_keys_persist():
    mech = CentralizedMechanism(None, scope="components", name="centralized:components")
    ctx = StepContext(_Inputs(IDS, FIX, LINKS), None, True)
    plan = mech.plan(ctx)
    assert mech.name == "centralized:components" and sorted(_members(plan)) == [["a", "b"], ["d", "e"]]
    for v in range(5):  # every vehicle reports from its own pair
        assert plan.report_pair[v] == -1 if v == 2 else plan.pair_vehicle[plan.report_pair[v]] == v
    again = mech.plan(ctx)  # the same groups next update: the same keys, each keeping its particles
    assert again.keys == plan.keys and again.parent_keys == plan.keys
    assert mech.vehicle_keys(["a", "b"])[0] == mech.vehicle_keys(["a", "b"])[1] != mech.vehicle_keys(["d"])[0]


def test_an_unknown_scope_is_refused():
    with pytest.raises(ValueError, match=r"unknown centralized scope 'some'; allowed: all, components"):
        CentralizedMechanism(None, scope="some")
