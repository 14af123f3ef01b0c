"""Sanity of the synthetic GNSS scenario generator (``icl_sumo/experiment/synthetic.py``)."""

from __future__ import annotations

import numpy as np

from icl_sumo.experiment.synthetic import make_scenario, receiver_fixes, road_lanes


# ---------------------------------------------------------------------------------------
# sanity of the generator
# ---------------------------------------------------------------------------------------
def test_unbiased_fixes_are_on_the_roads(grid_lane_map):
    lanes = np.r_[road_lanes(grid_lane_map, "ew")[:2], road_lanes(grid_lane_map, "ns")[:2]]
    sc = make_scenario(grid_lane_map, lanes, n_epochs=50, bias_m=np.zeros(8), noise_sigma_m=0.5)
    fixes = receiver_fixes(sc)
    err = np.linalg.norm(fixes[-1].xy_m - sc.truth_xy_m[-1], axis=1)
    assert np.all(err < 1.5), err
    q = grid_lane_map.nearest(sc.truth_xy_m[..., 0], sc.truth_xy_m[..., 1])
    assert np.all(q.distance_m < 1e-6)


def test_bias_moves_the_fix_by_the_wls_map(grid_lane_map):
    lanes = road_lanes(grid_lane_map, "ew")[:3]
    sc = make_scenario(grid_lane_map, lanes, n_epochs=100, shift_xy_m=(4.0, -3.0), noise_sigma_m=0.2)
    bias = sc.bias_m
    fixes = receiver_fixes(sc)
    f = fixes[-1]
    pred = sc.truth_xy_m[-1] + np.einsum("vds,s->vd", f.bias_to_xy, bias)
    assert np.max(np.linalg.norm(f.xy_m - pred, axis=1)) < 0.5
    err = np.linalg.norm(f.xy_m - sc.truth_xy_m[-1], axis=1)
    assert np.all(np.abs(err - 5.0) < 1.0), err
