"""What the estimators are given each epoch: shapes checked on entry, who has a fix."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from icl_sumo.comms.channel import Links
from icl_sumo.errors import IclError
from icl_sumo.estimation.inputs import EstimatorInput
from icl_sumo.experiment.synthetic import estimator_input, lossless, make_scenario, receiver_fixes, road_lanes


@pytest.fixture(scope="module")
def epoch(grid_lane_map):
    sc = make_scenario(grid_lane_map, road_lanes(grid_lane_map, "ew")[:4], n_epochs=3, noise_sigma_m=0.5)
    fixes = receiver_fixes(sc)
    return sc, fixes


def test_an_epoch_of_the_synthetic_grid(epoch):
    sc, fixes = epoch
    inp = estimator_input(sc, fixes[1], 1, channel=lossless(1000.0))
    assert inp.n_vehicles == len(sc.ids) == inp.links.n_vehicles and inp.t_s == float(sc.t_s[1])
    assert inp.prn.dtype.kind == "i" and len(inp.prn) == np.shape(fixes[1].bias_to_xy)[2] == inp.gnss.pr_m.shape[1]
    assert inp.has_fix.all() and inp.links.n_links > 0


def test_a_vehicle_without_a_fix_is_flagged(epoch):
    sc, fixes = epoch
    xy = np.array(fixes[0].xy_m, float)
    xy[1] = np.nan
    inp = estimator_input(sc, dataclasses.replace(fixes[0], xy_m=xy), 0)
    assert inp.has_fix.tolist() == [i != 1 for i in range(len(sc.ids))]


def test_inconsistent_shapes_are_refused_naming_the_fix(epoch):
    sc, fixes = epoch
    good = estimator_input(sc, fixes[0], 0)
    v, s = good.n_vehicles, len(good.prn)
    bad_fix = dataclasses.replace(fixes[0], bias_to_xy=np.zeros((v, 2, s + 1)))
    with pytest.raises(IclError, match=rf"bias_to_xy has shape \({v}, 2, {s + 1}\), expected \({v}, 2, {s}\) \(fix: one fix"):
        EstimatorInput(good.t_s, good.vehicle_ids, good.gnss, bad_fix, good.links)
    with pytest.raises(IclError, match=rf"the links are among {v + 1} vehicles, expected {v}$"):
        EstimatorInput(good.t_s, good.vehicle_ids, good.gnss, good.fix, Links.empty(v + 1))
