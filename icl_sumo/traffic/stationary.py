"""Vehicles standing still in SUMO, for the paper's stationary studies.

Two layouts, both written as an ordinary SUMO route file whose vehicles depart at t = 0
and stop on a lane for the whole run (SUMO ``<stop>``), so the stationary scenarios use
the same simulator, loop and outputs as moving traffic:

- ``random``: N vehicles on seeded random drivable lanes across the network, at least
  ``min_spacing_m`` apart;
- ``junction``: one vehicle on each approach (incoming edge) of the junction nearest to
  ``junction_lonlat``, ``approach_distance_m`` before the stop line (the paper's
  four-vehicle crossroad).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from ..errors import ConfigError
from ..settings import cache_dir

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


def _random_places(net, n: int, min_spacing_m: float, rng: np.random.Generator):
    from sumolib.geomhelper import positionAtShapeOffset

    lanes = _eligible_lanes(net)
    if not lanes:
        raise ConfigError("stationary: the network has no drivable lanes longer than 20 m")
    chosen, points = [], []
    for _ in range(200 * n):
        if len(chosen) == n:
            break
        lane = lanes[int(rng.integers(len(lanes)))]
        pos = float(rng.uniform(5.0, lane.getLength() - 5.0))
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


def _junction_places(net, lonlat: tuple[float, float], distance_m: float):
    x, y = net.convertLonLat2XY(*lonlat)
    nodes = [n for n in net.getNodes() if len(n.getIncoming()) >= 3]
    if not nodes:
        raise ConfigError("stationary.layout = 'junction': the network has no junction with 3+ approaches")
    node = min(nodes, key=lambda n: np.hypot(n.getCoord()[0] - x, n.getCoord()[1] - y))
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


def ensure_stationary_routes(net_path: Path, cfg, seed: int, *, stand_s: float, cache_root: Path | None = None) -> Path:
    """Route file of standing vehicles for ``cfg`` (a StationaryConfig), cached by content."""
    import sumolib

    # the cached network path already carries the hash of its inputs
    key_src = f"{Path(net_path).resolve()}|{cfg}|{seed}|{stand_s}"
    key = hashlib.sha256(key_src.encode()).hexdigest()[:16]
    folder = (cache_root or cache_dir()) / "routes"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"stationary-{key}.rou.xml"
    if path.exists():
        return path
    net = sumolib.net.readNet(str(net_path))
    if cfg.layout == "junction":
        _node, places = _junction_places(net, tuple(cfg.junction_lonlat), cfg.approach_distance_m)
    else:
        places = _random_places(net, cfg.n_vehicles, cfg.min_spacing_m, np.random.default_rng(seed))
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(stationary_routes_xml(places, stand_s), encoding="utf-8")
    os.replace(tmp, path)
    return path
