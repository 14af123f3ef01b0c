"""The truth of the connected vehicles at one step: positions and selections."""

from __future__ import annotations

import numpy as np

from icl_sumo.truth.snapshot import Snapshot


def _snap(jumped=True):
    ids = np.array(["a", "b", "c"])
    return Snapshot(12.5, ids, np.array([1.0, 2.0, 3.0]), np.array([-1.0, -2.0, -3.0]), np.array([5.0, 6.0, 7.0]),
                    np.array([0.0, 90.0, 180.0]), np.array(["l0", "l1", "l2"]), 10,
                    np.array([False, True, False]) if jumped else None)


def test_positions_stack_and_counts():
    s = _snap()
    assert s.n_connected == 3 and s.n_vehicles == 10
    np.testing.assert_array_equal(s.xy_m, [[1.0, -1.0], [2.0, -2.0], [3.0, -3.0]])


def test_select_keeps_every_field_of_the_chosen_vehicles():
    s = _snap().select(np.array([True, False, True]))
    assert s.t_s == 12.5 and s.n_vehicles == 10 and s.n_connected == 2
    assert s.vehicle_id.tolist() == ["a", "c"] and s.lane_id.tolist() == ["l0", "l2"]
    assert s.speed_mps.tolist() == [5.0, 7.0] and s.heading_deg.tolist() == [0.0, 180.0]
    assert s.jumped.tolist() == [False, False] and s.xy_m.tolist() == [[1.0, -1.0], [3.0, -3.0]]
    assert _snap(jumped=False).select([False, True, False]).jumped is None
    assert _snap().select(np.zeros(3, bool)).xy_m.shape == (0, 2)
