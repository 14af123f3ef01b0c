"""Vehicles standing still in SUMO, for the paper's stationary studies.

Two layouts, both written as an ordinary SUMO route file whose vehicles depart at t = 0
and stop on a lane for the whole run (SUMO ``<stop>``), so the stationary scenarios use
the same simulator, loop and outputs as moving traffic:

- ``random``: N vehicles on seeded random drivable lanes across the network, at least
  ``min_spacing_m`` apart;
- ``signals``: N vehicles waiting at traffic lights, where cars really stand: each on a
  seeded random lane of an approach to a signalised junction, within ``queue_length_m``
  of its stop line, at least ``min_spacing_m`` apart (the Safety Pilot trip summaries in
  the shared data have no positions, so trip start points could not be used);
- ``junction``: one vehicle on each approach (incoming edge) of the junction nearest to
  ``junction_lonlat``, ``approach_distance_m`` before the stop line (the paper's
  four-vehicle crossroad); that junction must lie within ``MAX_JUNCTION_DISTANCE_M`` of
  the point (a point far from the network is an error, not a snap to a corner).
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Callable
from xml.sax.saxutils import quoteattr

import numpy as np

from ..settings.cache import cached_file
from ..errors import ConfigError
from ..settings import cache_dir, file_sha256

#: Bump when the route file written changes (part of the cache key).
STATIONARY_CODE_VERSION = "2"  # 2: one folder per entry, with its SHA-256

#: Vehicles stop this far ahead of their departure position (they depart at speed 0).
_STOP_AHEAD_M = 1.0


def _eligible_lanes(net, vclass: str = "passenger"):
    lanes = []
    for edge in net.getEdges(withInternal=False):
        if edge.getFunction() != "":
            continue
        for lane in edge.getLanes():
            if lane.allows(vclass) and lane.getLength() > 20.0:
                lanes.append(lane)
    return lanes


def _signal_lanes(net, vclass: str = "passenger"):
    """Drivable lanes (longer than 20 m) of the edges that end at a traffic light."""
    return [lane for lane in _eligible_lanes(net, vclass) if "traffic_light" in lane.getEdge().getToNode().getType()]


def _random_places(net, n: int, min_spacing_m: float, rng: np.random.Generator, queue_length_m: float | None = None):
    """``n`` seeded (lane, position) places ``min_spacing_m`` apart: anywhere on drivable
    lanes, or (``queue_length_m`` given) within that distance of the stop line of an
    approach to a traffic light."""
    from sumolib.geomhelper import positionAtShapeOffset

    lanes = _eligible_lanes(net) if queue_length_m is None else _signal_lanes(net)
    if not lanes and queue_length_m is not None:
        raise ConfigError("stationary.layout = 'signals': the network has no traffic light with a drivable approach "
                          "longer than 20 m; choose stationary.layout = 'random'")
    if not lanes:
        raise ConfigError("stationary: the network has no drivable lanes longer than 20 m")
    chosen, points = [], []
    for _ in range(200 * n):
        if len(chosen) == n:
            break
        lane = lanes[int(rng.integers(len(lanes)))]
        length = lane.getLength()
        lo = 5.0 if queue_length_m is None else max(5.0, length - 2.0 - queue_length_m)
        pos = float(rng.uniform(lo, length - (5.0 if queue_length_m is None else 2.0)))
        xy = np.asarray(positionAtShapeOffset(lane.getShape(), pos))
        if points and np.min(np.linalg.norm(np.asarray(points) - xy, axis=1)) < min_spacing_m:
            continue
        chosen.append((lane, pos))
        points.append(xy)
    if len(chosen) < n:
        raise ConfigError(
            f"stationary.n_vehicles = {n}: only {len(chosen)} places {min_spacing_m} m apart found "
            f"(lower stationary.min_spacing_m or n_vehicles)"
        )
    return chosen


#: layout junction: the junction found must lie this close to ``junction_lonlat``.
MAX_JUNCTION_DISTANCE_M = 100.0


def _junction_places(net, lonlat: tuple[float, float], distance_m: float):
    x, y = net.convertLonLat2XY(*lonlat)
    nodes = [n for n in net.getNodes() if len(n.getIncoming()) >= 3]
    if not nodes:
        raise ConfigError("stationary.layout = 'junction': the network has no junction with 3+ approaches")
    node = min(nodes, key=lambda n: np.hypot(n.getCoord()[0] - x, n.getCoord()[1] - y))
    gap_m = float(np.hypot(node.getCoord()[0] - x, node.getCoord()[1] - y))
    if gap_m > MAX_JUNCTION_DISTANCE_M:
        (x0, y0), (x1, y1) = net.getBBoxXY()
        lon0, lat0 = net.convertXY2LonLat(x0, y0)
        lon1, lat1 = net.convertXY2LonLat(x1, y1)
        nlon, nlat = net.convertXY2LonLat(*node.getCoord())
        raise ConfigError(
            f"stationary.junction_lonlat = [{lonlat[0]}, {lonlat[1]}] is {gap_m:.0f} m from the nearest junction with "
            f"3+ approaches (at [{nlon:.5f}, {nlat:.5f}]); give a point within {MAX_JUNCTION_DISTANCE_M:.0f} m of a "
            f"junction of this network (lon {lon0:.4f}..{lon1:.4f}, lat {lat0:.4f}..{lat1:.4f})"
        )
    places = []
    for edge in node.getIncoming():
        if edge.getFunction() != "":
            continue
        lanes = [ln for ln in edge.getLanes() if ln.allows("passenger")]
        if not lanes:
            continue
        lane = lanes[0]
        pos = max(2.0, lane.getLength() - distance_m)
        places.append((lane, pos))
    return node.getID(), places


def stationary_routes_xml(places, stand_s: float) -> str:
    """Route file text: one vehicle per (lane, position) standing for ``stand_s``."""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             "<!-- stationary vehicles; network derived from OSM: (c) OpenStreetMap contributors -->",
             "<routes>",
             '    <vType id="stationary_car" vClass="passenger"/>']
    for k, (lane, pos) in enumerate(places):
        edge = lane.getEdge().getID()
        depart_pos = max(0.0, pos - _STOP_AHEAD_M)
        lines.append(
            f'    <vehicle id="st{k:03d}" type="stationary_car" depart="0" departLane="{lane.getIndex()}" '
            f'departPos="{depart_pos:.2f}" departSpeed="0">'
        )
        lines.append(f"        <route edges={quoteattr(edge)}/>")
        lines.append(
            f"        <stop lane={quoteattr(lane.getID())} endPos=\"{pos:.2f}\" duration=\"{stand_s:.1f}\"/>"
        )
        lines.append("    </vehicle>")
    lines.append("</routes>")
    return "\n".join(lines) + "\n"


def ensure_stationary_routes(net_path: Path, cfg, seed: int, *, stand_s: float, cache_root: Path | None = None,
                             log: Callable[[str], None] | None = None) -> Path:
    """Route file of standing vehicles for ``cfg`` (a StationaryConfig), cached by content.

    Kept as ``routes/stationary-<key>/stationary.rou.xml`` with its SHA-256 (checked on
    every call, rebuilt when broken); written in a temporary folder of its own and renamed
    into place, so concurrent callers never share a temporary name (:mod:`icl_sumo.settings.cache`).
    """
    import sumolib

    # the net's bytes, not its path: a cache moved elsewhere keeps its entries
    key_src = f"{file_sha256(net_path)}|{cfg}|{seed}|{stand_s}|{STATIONARY_CODE_VERSION}"
    key = hashlib.sha256(key_src.encode()).hexdigest()[:16]

    def build(tmp: Path) -> None:
        net = sumolib.net.readNet(str(net_path))
        if cfg.layout == "junction":
            _node, places = _junction_places(net, tuple(cfg.junction_lonlat), cfg.approach_distance_m)
        elif cfg.layout == "signals":
            places = _random_places(net, cfg.n_vehicles, cfg.min_spacing_m, np.random.default_rng(seed),
                                    queue_length_m=cfg.queue_length_m)
        else:
            places = _random_places(net, cfg.n_vehicles, cfg.min_spacing_m, np.random.default_rng(seed))
        (tmp / "stationary.rou.xml").write_text(stationary_routes_xml(places, stand_s), encoding="utf-8")

    folder = (cache_root or cache_dir()) / "routes" / f"stationary-{key}"
    return cached_file(folder, "stationary.rou.xml", build, what="stationary route file", log=log)
