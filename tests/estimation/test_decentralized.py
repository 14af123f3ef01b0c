"""The decentralized mechanism's plan: every vehicle's own filter over itself and the senders it
chose (the filters' accuracy on the runner: test_runner.py)."""

from __future__ import annotations

import numpy as np

from icl_sumo.comms.channel import Links
from icl_sumo.estimation.decentralized import DecentralizedMechanism
from icl_sumo.estimation.mechanism import StepContext


class _Inputs:
    def __init__(self, ids, has_fix, links):
        self.vehicle_ids, self.has_fix, self.links = ids, np.asarray(has_fix, bool), links
        self.n_vehicles, self.t_s = len(ids), 0.0


def test_each_vehicle_with_a_fix_runs_its_own_filter_over_those_it_chose():
    ids = ["a", "b", "c", "d"]
    # a hears b; b hears a and d (d is the farther and not chosen with max_neighbours 1); c has no fix
    links = Links.from_pairs(4, [0, 1, 1], [1, 0, 3], [10.0, 10.0, 50.0], 1)
    mech = DecentralizedMechanism(None)
    plan = mech.plan(StepContext(_Inputs(ids, [True, True, False, True], links), None, True))
    assert plan.keys == ["a", "b", "d"] and plan.parent_keys == plan.keys  # a filter lives with its vehicle
    members = {plan.keys[f]: sorted(ids[v] for v in plan.pair_vehicle[plan.pair_filter == f]) for f in range(3)}
    assert members == {"a": ["a", "b"], "b": ["a", "b"], "d": ["d"]}
    for v, key in ((0, "a"), (1, "b"), (3, "d")):  # each reports its own pair of its own filter
        k = plan.report_pair[v]
        assert plan.pair_vehicle[k] == v and plan.keys[plan.pair_filter[k]] == key
    assert plan.report_pair[2] == -1 and mech.vehicle_keys(ids) == ids
