"""A recorded track matched to a real SUMO network (a netgenerate 4 x 4 grid of 200 m blocks).

The grid's streets are two-way, the two directions' edges 3.2 m apart: eastbound ``A1B1``
along y = 198.4 m, westbound ``B1A1`` along y = 201.6 m, northbound ``B1B2`` along x = 201.6 m.
"""

from __future__ import annotations

import numpy as np
import pytest
import sumolib

from icl_sumo.errors import ConfigError, DataError
from icl_sumo.experiment.synthetic import build_grid_net
from icl_sumo.truth.route_match import check_on_network, match_route, nearest_road_m
from icl_sumo.truth.trajectory import Track


@pytest.fixture(scope="module")
def net(tmp_path_factory):
    path = build_grid_net(tmp_path_factory.mktemp("grid_route_match"))
    return sumolib.net.readNet(str(path), withInternal=False, withPrograms=False)


def _track(x_m, y_m, heading_deg, dt_s=0.5, trip_id=7):
    x = np.asarray(x_m, float)
    n = x.size
    return Track(trip_id, np.arange(n) * dt_s, x, np.broadcast_to(np.asarray(y_m, float), n).copy(),
                 np.full(n, 10.0), np.broadcast_to(np.asarray(heading_deg, float), n).copy())


def _assert_connected(net, edges):
    for a, b in zip(edges, edges[1:]):
        assert net.getEdge(b) in net.getEdge(a).getOutgoing(), (a, b)


def test_a_straight_drive_matches_the_edges_of_its_direction(net):
    east = _track(np.arange(10.0, 590.0, 5.0), 198.4, 90.0)
    route = match_route(net, east, np.ones(east.t_s.size, bool))
    assert route.edges == ("A1B1", "B1C1", "C1D1")
    assert route.point_distance_m.shape == east.t_s.shape
    # on the edges' lines, except inside a junction (an edge ends 7.2 m from its centre)
    inside = np.abs((east.x_m + 100.0) % 200.0 - 100.0) < 8.0
    assert route.point_distance_m[~inside].max() < 1e-6 and route.point_distance_m[inside].max() < 7.5
    assert len(route.beyond) == 1 and net.getEdge(route.beyond[0]) in net.getEdge("C1D1").getOutgoing()
    # the same street driven the other way, 3.2 m beside it: the opposite edges
    west = _track(np.arange(590.0, 10.0, -5.0), 201.6, 270.0)
    assert match_route(net, west, np.ones(west.t_s.size, bool)).edges == ("D1C1", "C1B1", "B1A1")


def test_a_turn_and_a_sparse_track_give_a_connected_route(net):
    x = np.r_[np.arange(20.0, 195.0, 5.0), np.full(35, 201.6)]
    y = np.r_[np.full(35, 198.4), np.arange(205.0, 380.0, 5.0)]
    h = np.r_[np.full(35, 90.0), np.zeros(35)]
    route = match_route(net, _track(x, y, h), np.ones(70, bool))
    assert route.edges == ("A1B1", "B1B2")
    # only two points, 400 m apart: the edge between them is filled in
    sparse = _track([100.0, 500.0], 198.4, 90.0)
    route = match_route(net, sparse, np.ones(2, bool))
    assert route.edges[0] == "A1B1" and route.edges[-1] == "C1D1" and "B1C1" in route.edges
    _assert_connected(net, route.edges)


def test_a_standing_car_and_points_outside_the_mask_are_left_out(net):
    x = np.r_[np.arange(20.0, 180.0, 5.0), np.full(20, 180.0), np.arange(185.0, 390.0, 5.0)]
    h = np.full(x.size, 90.0)
    h[33:52] = np.random.default_rng(1).uniform(0, 360, 19)  # a standing car's heading means nothing
    track = _track(x, 198.4, h)
    assert match_route(net, track, np.ones(x.size, bool)).edges == ("A1B1", "B1C1")
    mask = track.x_m < 150.0  # only the first part replayed
    route = match_route(net, track, mask)
    assert route.edges == ("A1B1",) and route.point_distance_m.shape == (int(mask.sum()),)


def test_a_track_against_every_road_direction_is_refused(net):
    # driving "south" mid-block on an east-west street: no edge within 60 deg of the heading
    track = _track(np.arange(60.0, 140.0, 5.0), 198.4, 180.0)
    with pytest.raises(DataError, match=r"host trip 7: fewer than two points .* their direction") as e:
        match_route(net, track, np.ones(track.t_s.size, bool))
    assert "\n" not in str(e.value)


def test_nearest_road_distance_and_radius(net):
    d = nearest_road_m(net, np.array([100.0, 100.0, 100.0]), np.array([210.0, 198.4, 300.0]), radius_m=30.0)
    assert d[0] == pytest.approx(210.0 - 201.6, abs=1e-6)  # the westbound edge is the nearer one
    assert d[1] == pytest.approx(0.0, abs=1e-6)
    assert d[2] == np.inf  # 98 m from every road, beyond the radius


def test_a_track_off_the_network_is_refused_naming_when_and_where_to_start(net):
    x = np.arange(20.0, 420.0, 10.0)  # 40 points, 1 s apart
    y = np.full(x.size, 198.4)
    y[5:12] = 300.0  # t = 5..11 s: 98 m from every road
    track = _track(x, y, 90.0, dt_s=1.0)
    check_on_network(net, track, track.t_s >= 12.0, max_off_road_m=20.0, net_name="grid")  # no error after it
    with pytest.raises(ConfigError, match=r"host trip 7: .* outside the network 'grid' \(more than 20 m .*"
                                          r"for 7 of 40 messages between t = 5\.0 s and 11\.0 s .*host.start_s = 12\)") as e:
        check_on_network(net, track, np.ones(x.size, bool), max_off_road_m=20.0, net_name="grid")
    assert "\n" not in str(e.value)
    x[30:], y[30:] = 300.0, 300.0  # off the map to its end (standing mid-block): no later start to suggest
    with pytest.raises(ConfigError, match=r"for 17 of 40 messages between t = 5\.0 s and 39\.0 s .* replay an earlier part"):
        check_on_network(net, _track(x, y, 90.0, dt_s=1.0), np.ones(x.size, bool), 20.0, "grid")
