"""Standing vehicles (icl_sumo/traffic/stationary.py) on the small Plymouth Rd x Murfin Ave
network: the layouts' places (spacing, queues at lights, one per approach), seeded and
cached route files, and the one-line errors of layouts that do not fit."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from icl_sumo.errors import ConfigError
from icl_sumo.traffic import stationary as st
from icl_sumo.traffic.config import StationaryConfig


@pytest.fixture(scope="module")
def net(plymouth_net):
    import sumolib

    return sumolib.net.readNet(str(plymouth_net))


def _xy(places):
    from sumolib.geomhelper import positionAtShapeOffset

    return np.array([positionAtShapeOffset(lane.getShape(), pos) for lane, pos in places])


def _min_gap(xy):
    d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
    return d[np.triu_indices(len(xy), 1)].min()


def test_random_places_are_spaced_drivable_and_seeded(net):
    places = st._random_places(net, 8, 30.0, np.random.default_rng(3))
    assert len(places) == 8 and _min_gap(_xy(places)) >= 30.0
    for lane, pos in places:
        assert lane.allows("passenger") and lane.getEdge().getFunction() == ""
        assert 5.0 <= pos <= lane.getLength() - 5.0
    again = st._random_places(net, 8, 30.0, np.random.default_rng(3))
    assert [(l.getID(), p) for l, p in again] == [(l.getID(), p) for l, p in places]
    other = st._random_places(net, 8, 30.0, np.random.default_rng(4))
    assert [(l.getID(), p) for l, p in other] != [(l.getID(), p) for l, p in places]


def test_signal_places_queue_at_traffic_lights(net):
    places = st._random_places(net, 3, 10.0, np.random.default_rng(1), queue_length_m=60.0)
    assert len(places) == 3 and _min_gap(_xy(places)) >= 10.0
    for lane, pos in places:
        assert "traffic_light" in lane.getEdge().getToNode().getType()
        assert 2.0 <= lane.getLength() - pos <= 62.0  # within the queue of the stop line


def test_too_many_vehicles_for_the_spacing_is_one_line(net):
    with pytest.raises(ConfigError, match=r"^stationary.n_vehicles = 500: only \d+ places 50.0 m apart found "
                                          r"\(lower stationary.min_spacing_m or n_vehicles\)$"):
        st._random_places(net, 500, 50.0, np.random.default_rng(1))


def test_the_junction_layout_puts_one_vehicle_on_each_approach(net):
    node_id, places = st._junction_places(net, (-83.7199, 42.2981), 20.0)
    node = net.getNode(node_id)
    x, y = net.convertLonLat2XY(-83.7199, 42.2981)
    assert np.hypot(node.getCoord()[0] - x, node.getCoord()[1] - y) <= st.MAX_JUNCTION_DISTANCE_M
    approaches = {e.getID() for e in node.getIncoming() if e.getFunction() == ""}
    edges = [lane.getEdge().getID() for lane, _ in places]
    assert len(places) >= 3 and sorted(edges) == sorted(approaches)  # one per approach, each once
    for lane, pos in places:
        assert lane.getEdge().getToNode().getID() == node_id
        assert pos == pytest.approx(max(2.0, lane.getLength() - 20.0))


def test_a_junction_point_far_from_the_network_is_refused(net):
    with pytest.raises(ConfigError, match=re.escape("stationary.junction_lonlat = [-83.7, 42.3] is ") +
                       r"\d+ m from the nearest junction with 3\+ approaches .*give a point within 100 m"):
        st._junction_places(net, (-83.70, 42.30), 20.0)


def test_the_route_file_stands_each_vehicle_where_it_was_placed():
    class _Lane:
        def __init__(self, eid, idx):
            self.eid, self.idx = eid, idx

        def getEdge(self):
            return type("E", (), {"getID": lambda _s: self.eid})()

        def getIndex(self):
            return self.idx

        def getID(self):
            return f"{self.eid}_{self.idx}"

    root = ET.fromstring(st.stationary_routes_xml([(_Lane("e1", 0), 30.0), (_Lane("a&b", 1), 0.5)], 125.0))
    veh = root.findall("vehicle")
    assert [v.get("id") for v in veh] == ["st000", "st001"]
    assert [v.get("departPos") for v in veh] == ["29.00", "0.00"]  # 1 m behind the stop, never below 0
    assert [v.get("departLane") for v in veh] == ["0", "1"] and veh[1].find("route").get("edges") == "a&b"
    stop = veh[0].find("stop")
    assert (stop.get("lane"), stop.get("endPos"), stop.get("duration")) == ("e1_0", "30.00", "125.0")


def test_route_files_are_cached_per_seed_and_layout(plymouth_net, tmp_path):
    cfg = StationaryConfig(layout="random", n_vehicles=5, min_spacing_m=40.0)
    a = st.ensure_stationary_routes(plymouth_net, cfg, 1, stand_s=60.0, cache_root=tmp_path)
    b = st.ensure_stationary_routes(plymouth_net, cfg, 1, stand_s=60.0, cache_root=tmp_path)
    c = st.ensure_stationary_routes(plymouth_net, cfg, 2, stand_s=60.0, cache_root=tmp_path)
    assert a == b and a != c and a.is_relative_to(tmp_path / "routes")
    assert a.read_text() != c.read_text() and len(ET.parse(a).getroot().findall("vehicle")) == 5
    j = st.ensure_stationary_routes(plymouth_net, StationaryConfig(layout="junction"), 1, stand_s=60.0,
                                    cache_root=tmp_path)
    assert len(ET.parse(j).getroot().findall("vehicle")) >= 3 and j.parent != a.parent
