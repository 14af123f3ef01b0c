"""The host's route: a recorded track matched to the SUMO network's edges.

sumolib's map matcher (:func:`sumolib.route.mapTrace`: a dynamic programme over the
candidate edges of each point, joined by shortest paths) does the matching. It alone
picks edges of the wrong direction where a two-way street's edges lie a few metres apart
(a route that turns back and forth), so each point's candidates are given to it
(``vias``) already filtered: the edges within ``radius_m`` whose direction at the nearest
point lies within ``max_heading_diff_deg`` of the recorded heading. Points closer than
``spacing_m`` to the previous one (a standing car: its heading means nothing) and points
with no such candidate (inside a junction, where the network's straight chords turn) are
left out. A remaining gap between consecutive edges is filled with the shortest path.

:func:`check_on_network` refuses a track part of which lies beyond ``max_off_road_m``
from every road (a road missing from the map), naming where, before any run starts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError, DataError
from .trajectory import Track

#: vehicle class the host's route must allow
VCLASS = "passenger"


@dataclass(frozen=True)
class MatchedRoute:
    """Edges (SUMO ids, in driving order, consecutive ones connected) and, per point of
    the matched part of the track, the distance to the nearest of them (``[N]`` metres)."""

    edges: tuple[str, ...]
    point_distance_m: np.ndarray
    #: an edge after the last one (or none): the host's SUMO route goes on a little, so that
    #: it does not arrive (and leave SUMO) before its recording ends near the last edge's end
    beyond: tuple[str, ...] = ()


def _edge_heading_deg(edge, x_m: float, y_m: float) -> float:
    """SUMO angle of ``edge``'s shape at its point nearest to (x_m, y_m)."""
    from sumolib import geomhelper as gh

    shape = edge.getShape()
    off = gh.polygonOffsetWithMinimumDistanceToPoint((x_m, y_m), shape)
    off = min(max(off, 0.0), gh.polyLength(shape) - 1e-6)  # the end point has no segment of its own
    return gh.naviDegree(gh.rotationAtShapeOffset(shape, off))


def nearest_road_m(net, x_m: np.ndarray, y_m: np.ndarray, radius_m: float) -> np.ndarray:
    """``[N]`` distance of each point to the nearest edge that allows passenger cars;
    ``inf`` beyond ``radius_m`` (sumolib's R-tree of the edges)."""
    out = np.full(np.shape(x_m), np.inf)
    for i, (x, y) in enumerate(zip(x_m, y_m)):
        near = [d for e, d in net.getNeighboringEdges(float(x), float(y), radius_m, includeJunctions=False)
                if e.allows(VCLASS)]
        if near:
            out[i] = min(near)
    return out


def check_on_network(net, track: Track, mask: np.ndarray, max_off_road_m: float, net_name: str) -> None:
    """ConfigError if a point of ``track[mask]`` lies farther than ``max_off_road_m`` from
    every road of the network: the message gives the span of trip time and where the
    track is back on the network (a ``host.start_s`` to use)."""
    idx = np.flatnonzero(mask)
    dist = nearest_road_m(net, track.x_m[idx], track.y_m[idx], max_off_road_m)
    off = np.flatnonzero(~np.isfinite(dist))
    if off.size == 0:
        return
    t = track.t_s[idx]
    t0, t1 = t[off[0]], t[off[-1]]
    after = t[off[-1] + 1] if off[-1] + 1 < t.size else None
    hint = (f"start the host after it (host.start_s = {np.ceil(after):g})" if after is not None
            else "replay an earlier part (host.start_s) or another trip")
    raise ConfigError(
        f"host trip {track.trip_id}: the recording lies outside the network '{net_name}' (more than "
        f"{max_off_road_m:g} m from every road, host.max_off_road_m) for {off.size} of {idx.size} messages between "
        f"t = {t0:.1f} s and {t1:.1f} s of the trip (a road the map does not have); {hint}")


def _connect(net, edges: list) -> list:
    """``edges`` with each gap between consecutive edges filled by the shortest path."""
    out = [edges[0]]
    for e in edges[1:]:
        if e is out[-1]:
            continue
        if e not in out[-1].getOutgoing():
            path, _cost = net.getShortestPath(out[-1], e, vClass=VCLASS)
            if path is None:
                raise DataError(f"the host's matched edges {out[-1].getID()} and {e.getID()} are not connected in "
                                f"the network (no path for a passenger car); the track cannot be driven in SUMO")
            out.extend(path[1:-1])
        out.append(e)
    return out


def match_route(net, track: Track, mask: np.ndarray, *, radius_m: float = 30.0, spacing_m: float = 5.0,
                max_heading_diff_deg: float = 60.0) -> MatchedRoute:
    """The edges the points ``track[mask]`` drive along (see the module docstring)."""
    from sumolib import geomhelper as gh
    from sumolib.route import mapTrace

    idx = np.flatnonzero(mask)
    trace, vias = [], {}
    last = None
    for i in idx:
        x, y, h = float(track.x_m[i]), float(track.y_m[i]), float(track.heading_deg[i])
        if last is not None and np.hypot(x - last[0], y - last[1]) < spacing_m:
            continue
        cands = [e.getID() for e, _d in net.getNeighboringEdges(x, y, radius_m, includeJunctions=False)
                 if e.allows(VCLASS) and gh.minAngleDegreeDiff(_edge_heading_deg(e, x, y), h) <= max_heading_diff_deg]
        if not cands:
            continue
        vias[len(trace)] = cands
        trace.append((x, y))
        last = (x, y)
    if len(trace) < 2:
        raise DataError(f"host trip {track.trip_id}: fewer than two points of the replayed part lie on a road of "
                        f"their direction; nothing to match")
    edges = mapTrace(trace, net, radius_m, vClass=VCLASS, vias=vias, fillGaps=5000.0)
    if not edges:
        raise DataError(f"host trip {track.trip_id}: sumolib's map matching found no route for the track")
    edges = _connect(net, list(edges))
    shapes = [e.getShape() for e in edges]
    dist = np.array([min(gh.distancePointToPolygon((float(track.x_m[i]), float(track.y_m[i])), s) for s in shapes)
                     for i in idx])
    onward = sorted((e for e in edges[-1].getOutgoing() if e.allows(VCLASS)), key=lambda e: -e.getLength())
    return MatchedRoute(tuple(e.getID() for e in edges), dist, tuple(e.getID() for e in onward[:1]))
