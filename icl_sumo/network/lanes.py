"""Vectorised lane-geometry index for map matching (the particle filters' hot path).

:class:`LaneMap` holds every lane centre line of a SUMO network as straight segments in
SUMO network metres and answers, for arrays of points of any shape, the exact nearest
lane centre line: distance, signed lateral offset, position along the lane, lane heading
and lane width (:class:`LaneQuery`).

Why hand-written: sumolib answers one point at a time in pure Python
(``Net.getNeighboringLanes`` + ``geomhelper.polygonOffsetAndDistanceToPoint``), which is
far too slow for tens of thousands of particle positions per step. scipy's ``cKDTree``
indexes points, not segments, so the segment logic below (split segments into pieces of
bounded length, k-nearest piece midpoints, exact point-to-segment distance, a bound that
proves no unseen segment is closer) is the part neither library provides.

Exactness argument: every segment is split into pieces of length <= ``piece_m``, so every
point of a piece lies within ``half`` (max half piece length) of the piece midpoint. For a
query q, let ``r_k`` be the distance to its k-th nearest midpoint and ``d`` the exact
distance to the best segment among the k candidates. Any piece outside the k candidates
is at least ``r_k - half`` away; if ``r_k - half >= d`` no unseen segment can be closer,
so ``d`` is the true minimum. Points that fail the test are re-queried with a larger k
until they pass (k grows to the number of pieces at worst), so the answer is always exact.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numba
import numpy as np
from scipy.spatial import cKDTree

from ..errors import DataError, IclError
from .lane_kernels import group_centres, score_groups

__all__ = ["GroupedCandidates", "LaneMap", "LaneQuery", "UnknownLaneError", "lane_arrays_cached"]

# Default piece length for the spatial index (m). Smaller: more tree points, fewer
# candidates per query. 5 m was fastest on the Ann Arbor network (tools/bench_lanemap.py).
DEFAULT_PIECE_M = 5.0
# Nearest piece midpoints examined per point in the first pass.
DEFAULT_K = 12
# Points per block in nearest (cache-sized temporaries).
_CHUNK = 4096

# Columns of the packed per-segment table (one row gathered per candidate).
_AX, _AY, _DX, _DY, _INV_LEN2 = range(5)
_SENTINEL_XY = 1.0e150  # "no segment" row: finite (no overflow warnings), never nearest
_NO_SEG = np.iinfo(np.int64).max
# nearest_grouped: candidate pieces per group above which its points take the general path
DEFAULT_MAX_PIECES = 256


class UnknownLaneError(IclError, KeyError):
    """A lane id that is not in the LaneMap."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


@dataclass(frozen=True)
class LaneQuery:
    """Result of :meth:`LaneMap.nearest`; every array has the shape of the query points.

    - ``lane``: int lane index into ``LaneMap.lane_ids`` (-1 if none within ``max_dist_m``).
    - ``distance_m``: unsigned distance to the nearest lane centre line (inf if none).
    - ``lateral_m``: signed offset, positive to the LEFT of the direction of travel;
      ``|lateral_m| == distance_m`` (also beyond a lane's end, where the foot point is the
      end point). NaN if none.
    - ``along_m``: position of the foot point along that lane from its start, in SUMO lane
      position units (shape distance x lane length / shape length, the same scale as
      libsumo ``vehicle.getLanePosition`` and sumolib ``Lane.getClosestLanePosAndDist``).
      NaN if none.
    - ``heading_deg``: lane direction at the foot point, navigation convention (0 = north,
      clockwise, in [0, 360)), as libsumo ``vehicle.getAngle``. NaN if none.
    - ``width_m``: that lane's width (NaN if none).
    """

    lane: np.ndarray
    distance_m: np.ndarray
    lateral_m: np.ndarray
    along_m: np.ndarray
    heading_deg: np.ndarray
    width_m: np.ndarray


@dataclass(frozen=True)
class GroupedCandidates:
    """The plan of a grouped lane query (:meth:`LaneMap.grouped_candidates`).

    shape: the query points' shape; qx, qy: ``[n]`` the flat points; lim: the distance
    limit (inf: none); order: ``[n']`` the finite points' flat indices, grouped; general:
    flat indices of the points of spread-out groups (the general path); fast: ``[G']``
    the groups (in group order) scored against candidates; fast_points: positions in
    ``order`` of their points (group after group); g0, g1: ``[G']`` each fast group's
    points ``order[fast_points[g0:g1]]``; c0, c1, cand: its candidate segments
    ``cand[c0:c1]`` (ascending; none: no lane in reach); starts: ``[G + 1]`` every group's
    bounds in ``order``; rho2: None (kept for the layout; the numpy scoring computes the
    points' distances from their centre itself); cx, cy, r, d_eff (per group): the
    centre, radius and centre distance of the bound (for the numpy scoring's shells).

    inner > 1 (rows): ``order``, ``general``, ``fast_points``, ``g0, g1`` and ``starts``
    count rows of ``inner`` flat points (row ``i``: points ``i * inner .. i * inner + inner -
    1``), all rows in ``order`` (those with non-finite points too: the kernels skip such
    points, which are left unmatched). n_scored: the number of finite points of the fast
    groups (all of them with ``inner = 1``).
    """

    shape: tuple
    qx: np.ndarray
    qy: np.ndarray
    lim: float
    order: np.ndarray
    general: np.ndarray
    fast: np.ndarray
    fast_points: np.ndarray
    g0: np.ndarray
    g1: np.ndarray
    c0: np.ndarray
    c1: np.ndarray
    cand: np.ndarray
    starts: np.ndarray
    rho2: np.ndarray | None
    cx: np.ndarray
    cy: np.ndarray
    r: np.ndarray
    d_eff: np.ndarray
    inner: int = 1
    n_scored: int = 0


def _lane_segments(lane_ids: np.ndarray, shapes_m: Sequence[np.ndarray]):
    """The lanes' centre lines as segments: ``(a_m [K, 2], b_m [K, 2], lane [K], geom_len_m
    [L])``, zero-length segments dropped (a zero-length lane keeps one degenerate segment).
    A loop over lanes, once, at build time."""
    a_parts, b_parts, lane_parts = [], [], []
    geom_len = np.zeros(len(shapes_m))
    for i, shape in enumerate(shapes_m):
        pts = np.asarray(shape, dtype=np.float64)[:, :2]
        if pts.shape[0] < 2:
            raise IclError(f"lane {lane_ids[i]!r} has fewer than 2 shape points")
        seg_len = np.hypot(*(pts[1:] - pts[:-1]).T)
        geom_len[i] = seg_len.sum()
        keep = seg_len > 0
        if not keep.any():  # a zero-length lane: keep one degenerate segment
            keep[0] = True
        a_parts.append(pts[:-1][keep])
        b_parts.append(pts[1:][keep])
        lane_parts.append(np.full(int(keep.sum()), i, dtype=np.int64))
    return np.concatenate(a_parts), np.concatenate(b_parts), np.concatenate(lane_parts), geom_len


def _lane_positions(seg_len: np.ndarray, seg_lane: np.ndarray) -> np.ndarray:
    """[K] the geometric distance along its lane of each segment's start (segments of a
    lane consecutive, in order)."""
    cum = np.cumsum(seg_len)
    start = np.r_[0, np.flatnonzero(np.diff(seg_lane)) + 1]
    first_of_lane = np.repeat(start, np.diff(np.r_[start, len(seg_len)]))
    return cum - seg_len - (cum[first_of_lane] - seg_len[first_of_lane])


class LaneMap:
    """Lane centre lines as segments + a k-d tree over bounded-length pieces.

    Arrays (L lanes, K segments), all float64 in SUMO network metres unless stated:

    - ``lane_ids`` [L] str, ``width_m`` [L], ``length_m`` [L] (SUMO lane length),
      ``internal`` [L] bool (junction-internal lane), ``geom_factor`` [L]
      (lane length / shape length; SUMO lane positions = shape distance x this).
    - ``seg_a_m``, ``seg_b_m`` [K, 2] segment end points; ``seg_lane`` [K] int lane index;
      ``seg_s0_m`` [K] lane position at ``seg_a`` (SUMO lane position units, see
      :class:`LaneQuery`); ``seg_heading_deg`` [K] navigation heading of the segment.

    Build with :meth:`from_net`; the constructor takes the raw shapes (for tests and for
    callers with their own geometry).
    """

    def __init__(
        self,
        lane_ids: Sequence[str],
        width_m: Sequence[float],
        length_m: Sequence[float] | None,
        shapes_m: Sequence[np.ndarray],
        *,
        internal: Sequence[bool] | None = None,
        piece_m: float = DEFAULT_PIECE_M,
        k: int = DEFAULT_K,
        edge_ids: Sequence[str] | None = None,
        oneway: Sequence[bool] | None = None,
        opposite_edge: Sequence[str] | None = None,
    ) -> None:
        """Args:
            lane_ids: [L] lane ids.
            width_m: [L] lane widths (m).
            length_m: [L] SUMO lane lengths (m); None = the shape lengths.
            shapes_m: L arrays [n_i, 2] (n_i >= 2) of centre-line points (m).
            internal: [L] junction-internal flags (default all False).
            piece_m: maximum piece length of the spatial index (m), > 0.
            k: nearest pieces examined per point in the first pass, >= 1.
            edge_ids, oneway, opposite_edge: [L] the road topology of each lane (from
                sumolib, :meth:`from_net`): its edge, whether that edge is one-way (no edge
                runs back between its two junctions) and the edge of the opposite direction
                ("" if none). Default: each lane its own two-way-unknown edge.
        """
        n_lanes = len(lane_ids)
        if n_lanes == 0:
            raise IclError("LaneMap has no lanes (check the network file and the vclass)")
        if not piece_m > 0:
            raise IclError(f"LaneMap piece_m must be > 0, got {piece_m}")
        if len(width_m) != n_lanes or len(shapes_m) != n_lanes:
            raise IclError("LaneMap lane_ids, width_m and shapes_m must have the same length")
        self.lane_ids = np.asarray(lane_ids, dtype=str)
        self.width_m = np.asarray(width_m, dtype=np.float64).copy()
        self.internal = (np.zeros(n_lanes, bool) if internal is None
                         else np.asarray(internal, dtype=bool).copy())
        self._index = {lid: i for i, lid in enumerate(self.lane_ids.tolist())}
        if len(self._index) != n_lanes:
            raise IclError("LaneMap lane_ids must be unique")
        self.edge_ids = np.asarray(self.lane_ids if edge_ids is None else edge_ids, dtype=str)
        self.oneway = np.zeros(n_lanes, bool) if oneway is None else np.asarray(oneway, dtype=bool).copy()
        self.opposite_edge = np.asarray([""] * n_lanes if opposite_edge is None else opposite_edge, dtype=str)

        a, b, seg_lane, geom_len = _lane_segments(self.lane_ids, shapes_m)
        self.length_m = (geom_len.copy() if length_m is None
                         else np.asarray(length_m, dtype=np.float64).copy())
        self.geom_factor = np.where(geom_len > 0, self.length_m / np.where(geom_len > 0, geom_len, 1.0), 1.0)
        self.seg_a_m, self.seg_b_m, self.seg_lane = a, b, seg_lane
        d = self.seg_b_m - self.seg_a_m
        seg_len = np.hypot(d[:, 0], d[:, 1])
        self.seg_s0_m = _lane_positions(seg_len, seg_lane) * self.geom_factor[self.seg_lane]
        self.seg_heading_deg = np.mod(np.degrees(np.arctan2(d[:, 0], d[:, 1])), 360.0)
        self._seg_len_pos = seg_len * self.geom_factor[self.seg_lane]  # length in lane-pos units
        self._set_gather_tables(d, seg_len)
        self._set_piece_tree(d, seg_len, piece_m)
        self._k = max(1, int(k))
        self.piece_m = float(piece_m)

    def _set_gather_tables(self, d: np.ndarray, seg_len: np.ndarray) -> None:
        """The per-segment tables the queries gather from (``d`` [K, 2] segment vectors,
        ``seg_len`` [K]), each with a trailing sentinel row ("no neighbour", "no lane")."""
        n_seg = len(seg_len)
        tab = np.empty((n_seg + 1, 5))
        tab[:n_seg, _AX] = self.seg_a_m[:, 0]
        tab[:n_seg, _AY] = self.seg_a_m[:, 1]
        tab[:n_seg, _DX] = d[:, 0]
        tab[:n_seg, _DY] = d[:, 1]
        tab[:n_seg, _INV_LEN2] = np.where(seg_len > 0, 1.0 / np.where(seg_len > 0, seg_len, 1.0) ** 2, 0.0)
        tab[n_seg] = (_SENTINEL_XY, _SENTINEL_XY, 0.0, 0.0, 0.0)
        self._tab = tab
        # per-segment outputs with a trailing sentinel row ("no lane"), gathered per point
        self._x_lane = np.r_[self.seg_lane, -1]
        self._x_s0 = np.r_[self.seg_s0_m, np.nan]
        self._x_len_pos = np.r_[self._seg_len_pos, np.nan]
        self._x_heading = np.r_[self.seg_heading_deg, np.nan]
        self._x_width = np.r_[self.width_m[self.seg_lane], np.nan]
        self._x_cols = [np.ascontiguousarray(tab[:, c]) for c in (_AX, _AY, _DX, _DY)]
        self._x_inv_len2 = np.ascontiguousarray(tab[:, _INV_LEN2])
        # per segment (sentinel row last): the columns a compiled scorer needs, the lane
        # normal (to the left) as the numpy form computes it from the heading
        h = np.radians(np.nan_to_num(self._x_heading))
        self.kernel_columns = (*self._x_cols, self._x_inv_len2, np.ascontiguousarray(self._x_lane),
                               np.ascontiguousarray(-np.cos(h)), np.ascontiguousarray(np.sin(h)),
                               np.ascontiguousarray(np.nan_to_num(self._x_width, nan=1.0)))

    def _set_piece_tree(self, d: np.ndarray, seg_len: np.ndarray, piece_m: float) -> None:
        """The k-d tree over pieces of at most ``piece_m`` of the segments (their midpoints)."""
        n_seg = len(seg_len)
        n_piece = np.maximum(1, np.ceil(seg_len / piece_m)).astype(np.int64)
        piece_seg = np.repeat(np.arange(n_seg), n_piece)
        j = np.arange(len(piece_seg)) - np.repeat(np.cumsum(n_piece) - n_piece, n_piece)
        frac = (j + 0.5) / n_piece[piece_seg]
        mid = self.seg_a_m[piece_seg] + frac[:, None] * d[piece_seg]
        # piece_seg with a sentinel entry so tree "missing" indices (== n) map to the sentinel row
        self._piece_seg = np.r_[piece_seg, n_seg]
        self._half_m = float(np.max(seg_len / n_piece) / 2.0) * (1 + 1e-12) + 1e-12
        self._tree = cKDTree(mid, balanced_tree=False, compact_nodes=False)
        self._n_piece = len(piece_seg)

    # ------------------------------------------------------------------ building
    @classmethod
    def from_net(
        cls,
        net: "str | Path | object",
        *,
        vclass: str = "passenger",
        include_internal: bool = True,
        piece_m: float = DEFAULT_PIECE_M,
        k: int = DEFAULT_K,
    ) -> "LaneMap":
        """Build from a SUMO ``.net.xml`` path or a ``sumolib.net.Net``.

        Lanes that do not allow ``vclass`` are left out (``vclass=None``: keep all);
        junction-internal lanes are kept when ``include_internal`` (a Net object must then
        have been read with ``withInternal=True``). Crossings, walking areas and other
        special edges are only kept if they allow ``vclass``.
        """
        ids, widths, lengths, shapes, internal, edges, oneway, opposite = _read_lanes(net, vclass, include_internal)
        return cls(ids, widths, lengths, shapes, internal=internal, piece_m=piece_m, k=k, edge_ids=edges,
                   oneway=oneway, opposite_edge=opposite)

    @classmethod
    def from_net_cached(cls, net_path: "str | Path", *, vclass: str = "passenger",
                        include_internal: bool = True, cache_root: "Path | None" = None,
                        log=None) -> "LaneMap":
        """:meth:`from_net`, with the lane shapes kept in the cache as ``.npz``.

        Reading a city network with sumolib takes seconds; the arrays load in
        milliseconds. The key is the net file's SHA-256 plus the options; the arrays are
        checked against their own SHA-256 on every use and rebuilt when broken
        (:func:`lane_arrays_cached`).
        """
        file = lane_arrays_cached(net_path, vclass=vclass, include_internal=include_internal,
                                  cache_root=cache_root, log=log)
        with np.load(file, allow_pickle=False) as z:
            shapes = np.split(z["points"], z["offsets"][1:-1])
            return cls(list(z["ids"]), z["widths"], z["lengths"], shapes, internal=z["internal"],
                       edge_ids=z["edges"], oneway=z["oneway"], opposite_edge=z["opposite"])

    def with_geometry(self, kind: str) -> "LaneMap":
        """This map as the filters get it (``network.filter_map``): ``"exact"``, itself;
        ``"chords"``, :meth:`chords`."""
        if kind == "exact":
            return self
        if kind == "chords":
            return self.chords()
        raise IclError(f"unknown lane geometry {kind!r}; fix: use 'exact' or 'chords'")

    def _lane_spans(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(lane [L'], first [L'], last [L'])``: each lane's first and last segment (the
        segments of a lane are consecutive, in order)."""
        first = np.r_[0, np.flatnonzero(np.diff(self.seg_lane)) + 1]
        last = np.r_[first[1:] - 1, len(self.seg_lane) - 1]
        return self.seg_lane[first], first, last

    def lane_shapes(self) -> list[np.ndarray]:
        """Each lane's centre line: L arrays [n_i, 2] (m) of its points (those of its
        segments; zero-length steps dropped)."""
        shapes: list[np.ndarray] = [None] * self.n_lanes  # type: ignore[list-item]
        for i, f, l in zip(*(a.tolist() for a in self._lane_spans())):
            shapes[i] = np.vstack((self.seg_a_m[f:l + 1], self.seg_b_m[l:l + 1]))
        return shapes

    def chord_shapes(self) -> list[np.ndarray]:
        """Each lane's centre line as :meth:`chords` draws it: L arrays [n_i, 2] (m), a normal
        lane's its two end points ``[first, last]``, a junction-internal lane's (or a closed
        lane's, whose end points coincide) its own points."""
        shapes = self.lane_shapes()
        for i, sh in enumerate(shapes):
            if not self.internal[i] and np.hypot(*(sh[-1] - sh[0])) > 0:
                shapes[i] = sh[[0, -1]]
        return shapes

    def chords(self) -> "LaneMap":
        """The same lanes (ids, widths, SUMO lengths, internal flags, topology, end points)
        with each normal lane's centre line replaced by the straight chord between its end
        points (junction to junction): the map of a network whose curves are chords, as the
        city extract draws every street. Junction-internal lanes keep their shapes (they join
        the same end points). Lane positions keep SUMO's scale (``geom_factor`` = SUMO
        length / chord length), so ``along_m`` still runs from 0 to the lane's length."""
        return self.with_shapes(self.chord_shapes())

    def with_shapes(self, shapes) -> "LaneMap":
        """The same lanes (ids, widths, SUMO lengths, internal flags, topology, query options)
        with new centre lines ``shapes`` (L arrays [n_i, 2], m, in lane order), indexed anew;
        this map is not changed."""
        return LaneMap(self.lane_ids, self.width_m, self.length_m, shapes, internal=self.internal,
                       piece_m=self.piece_m, k=self._k, edge_ids=self.edge_ids, oneway=self.oneway,
                       opposite_edge=self.opposite_edge)

    # ------------------------------------------------------------------ queries
    @property
    def n_lanes(self) -> int:
        return len(self.lane_ids)

    def lane_index(self, lane_id: str) -> int:
        """Index of ``lane_id`` in ``lane_ids``; :class:`UnknownLaneError` if absent."""
        try:
            return self._index[lane_id]
        except KeyError:
            raise UnknownLaneError(
                f"lane {lane_id!r} is not in the LaneMap (not in the network, or it does "
                f"not allow the LaneMap's vclass, or internal lanes were excluded)") from None

    def _candidates(self, qx, qy, idx):
        """Exact squared distance to the candidate segments of pieces ``idx`` [n, k].

        Returns (best squared distance [n], best segment index [n], t of foot [n])."""
        seg = self._piece_seg[idx]
        tab = self._tab[seg]  # [n, k, 5] one gather
        d2, t = _foot_d2(qx, qy, tab)
        # exact ties (e.g. a point beyond the shared end point of two consecutive lanes): the
        # lowest segment index wins, so that every query path returns the same lane
        d2min = d2.min(axis=1)
        j = np.argmin(np.where(d2 == d2min[:, None], seg, _NO_SEG), axis=1)
        rows = np.arange(len(j))
        return d2min, seg[rows, j], t[rows, j]

    def _search(self, qx: np.ndarray, qy: np.ndarray, lim: float):
        """k-d tree search of flat finite points: (best d2 [n], best segment [n], t [n])."""
        n = qx.size
        best_d2 = np.full(n, np.inf)
        best_seg = np.full(n, len(self._tab) - 1)
        best_t = np.zeros(n)
        ub = lim + self._half_m
        # Visit points in spatial order (100 m cells): neighbouring queries then touch the
        # same tree nodes and segment rows, which roughly halves the time for scattered input
        # such as flattened [P, V] particle clouds. Results are written back by index.
        cell = (np.floor(qx * 0.01).astype(np.int64) << 32) + np.floor(qy * 0.01).astype(np.int64)
        todo = np.argsort(cell, kind="stable")
        pts = np.column_stack((qx, qy))
        # Blocks of _CHUNK points keep the [n, k, 5] candidate temporaries in cache.
        for c0 in range(0, todo.size, _CHUNK):
            sub = todo[c0:c0 + _CHUNK]
            k = min(self._k, self._n_piece)
            while sub.size:
                rk, idx = self._tree.query(pts[sub], k=k, distance_upper_bound=ub, workers=1)
                if k == 1:
                    rk = rk[:, None]
                    idx = idx[:, None]
                d2, seg, t = self._candidates(qx[sub], qy[sub], idx)
                best_d2[sub] = d2
                best_seg[sub] = seg
                best_t[sub] = t
                # proof of exactness: no unseen piece can be closer than r_k - half
                bound = np.minimum(np.sqrt(d2), lim) + self._half_m
                ok = (rk[:, -1] >= bound) | (k >= self._n_piece)
                sub = sub[~ok]
                k = min(4 * k, self._n_piece)
        return best_d2, best_seg, best_t

    def _fields(self, qx, qy, d2, seg, t, lim: float):
        """(lane, distance, lateral, along, heading, width) of flat points from their best
        squared distance ``d2``, segment ``seg`` (sentinel = none) and foot parameter ``t``."""
        n_seg = len(self._tab) - 1
        dist = np.sqrt(d2)
        found = (dist <= lim) & (seg < n_seg)
        if not found.all():
            seg = np.where(found, seg, n_seg)
            dist = np.where(found, dist, np.inf)
        ax, ay, dx, dy = (col[seg] for col in self._x_cols)
        cross = dx * (qy - ay) - dy * (qx - ax)
        lateral = np.where(cross < 0, -dist, dist)
        if not found.all():
            lateral[~found] = np.nan
        along = self._x_s0[seg] + t * self._x_len_pos[seg]
        return self._x_lane[seg], dist, lateral, along, self._x_heading[seg], self._x_width[seg]

    def _result(self, qx, qy, finite, best_d2, best_seg, best_t, lim: float, shape) -> LaneQuery:
        """LaneQuery of flat points from their best squared distance, segment and foot t."""
        out = self._fields(qx, qy, best_d2, best_seg, best_t, lim)
        return LaneQuery(*(a.reshape(shape) for a in out))

    @staticmethod
    def _flat_points(x_m, y_m):
        x = np.asarray(x_m, dtype=np.float64)
        y = np.asarray(y_m, dtype=np.float64)
        if x.shape != y.shape:
            x, y = np.broadcast_arrays(x, y)
        return x.shape, x.ravel(), y.ravel()

    @staticmethod
    def _limit(max_dist_m) -> float:
        if max_dist_m is None:
            return np.inf
        if not max_dist_m >= 0:
            raise IclError(f"max_dist_m must be >= 0, got {max_dist_m}")
        return float(max_dist_m)

    def nearest(self, x_m, y_m, *, max_dist_m: float | None = None) -> LaneQuery:
        """Exact nearest lane centre line for points of any shape.

        Args:
            x_m, y_m: arrays (same shape, any shape, or scalars) of SUMO x/y (m).
            max_dist_m: if given, points farther than this from every lane get lane -1,
                distance inf and NaN elsewhere (and are cheaper to answer).
        Returns:
            :class:`LaneQuery` with arrays of the input shape. Exact ties between lanes
            (equal distance) go to the lowest segment index (the same answer as
            :meth:`nearest_grouped`).
        """
        shape, qx, qy = self._flat_points(x_m, y_m)
        lim = self._limit(max_dist_m)
        finite = np.isfinite(qx) & np.isfinite(qy)
        n = qx.size
        best_d2 = np.full(n, np.inf)
        best_seg = np.full(n, len(self._tab) - 1)
        best_t = np.zeros(n)
        todo = np.flatnonzero(finite)
        if todo.size:
            best_d2[todo], best_seg[todo], best_t[todo] = self._search(qx[todo], qy[todo], lim)
        return self._result(qx, qy, finite, best_d2, best_seg, best_t, lim, shape)

    def segments_near(self, x_m, y_m, radius_m) -> tuple[np.ndarray, np.ndarray]:
        """Segments within ``radius_m[g]`` of each centre ``(x_m[g], y_m[g])``.

        Args:
            x_m, y_m, radius_m: ``[G]`` (broadcast) centres and radii (m). A non-finite
                centre or radius has no segments.
        Returns:
            ``(cand [G, C], count [G])``: segment indices (rows of ``seg_a_m`` ...) whose
            exact distance to the centre is <= the radius, ascending within each row,
            padded with -1 to ``C = max(count)``.
        """
        cx, cy, r = (np.ravel(a).astype(np.float64) for a in np.broadcast_arrays(x_m, y_m, radius_m))
        g = cx.size
        ok = np.flatnonzero(np.isfinite(cx) & np.isfinite(cy) & np.isfinite(r) & (r >= 0))
        if ok.size == 0:
            return np.full((g, 0), -1, dtype=np.int64), np.zeros(g, dtype=np.int64)
        lists = self._tree.query_ball_point(np.column_stack((cx[ok], cy[ok])), r[ok] + self._half_m, workers=1)
        lists = [lists] if ok.size == 1 and not isinstance(lists, np.ndarray) else list(lists)
        counts = np.fromiter((len(li) for li in lists), dtype=np.int64, count=ok.size)
        flat = np.fromiter(itertools.chain.from_iterable(lists), dtype=np.int64, count=int(counts.sum()))
        grp = np.repeat(ok, counts)
        seg = self._piece_seg[flat]
        tab = self._tab[seg]
        ex = cx[grp] - tab[:, _AX]
        ey = cy[grp] - tab[:, _AY]
        t = np.clip((ex * tab[:, _DX] + ey * tab[:, _DY]) * tab[:, _INV_LEN2], 0.0, 1.0)
        d2 = (ex - t * tab[:, _DX]) ** 2 + (ey - t * tab[:, _DY]) ** 2
        keep = d2 <= r[grp] ** 2
        key = np.unique(grp[keep] * (len(self._tab) + 1) + seg[keep])
        grp, seg = key // (len(self._tab) + 1), key % (len(self._tab) + 1)
        count = np.bincount(grp, minlength=g).astype(np.int64)
        cand = np.full((g, int(count.max()) if count.size else 0), -1, dtype=np.int64)
        cand[grp, np.arange(len(seg)) - np.repeat(np.cumsum(count) - count, count)] = seg
        return cand, count

    def nearest_grouped(
        self,
        x_m,
        y_m,
        group,
        *,
        max_dist_m: float | None = None,
        max_pieces: int = DEFAULT_MAX_PIECES,
        heading_deg=None,
        heading_tol_deg: float = 90.0,
        compiled: bool = True,
        order=None,
    ) -> LaneQuery:
        """:meth:`nearest` (the same answer, to the bit) for points that come in tight clusters.

        ``group`` (int, broadcast to the points' shape) labels clusters, e.g. the particle
        positions of one vehicle. Per group ``g`` with centre ``c`` (mean of its finite
        points), radius ``r`` (largest distance of a point from ``c``) and ``d_c`` (exact
        distance of ``c`` to the nearest segment): a point ``q`` within ``r`` of ``c`` has
        a segment within ``d_c + r``, so its nearest segment is within ``d_c + 2 r`` of
        ``c`` (with ``max_dist_m``: only segments within ``max_dist_m + r`` of ``c`` can be
        matched at all). Those candidates (:meth:`segments_near`) are then scored exactly
        against every point of the group, without any tree query per point. Groups with
        more than ``max_pieces`` candidate index pieces (points spread widely, or far from
        every road) take the general :meth:`nearest` path, so the cost stays bounded.

        Direction of travel: ``heading_deg`` (broadcast to the points; one value per group,
        NaN = unknown) restricts a group to the lanes whose direction lies within
        ``heading_tol_deg`` of it (the lanes of its direction of travel; a group of unknown
        heading takes the lanes of both directions). The answer is then the exact nearest
        allowed lane: with ``d_a`` the distance of the centre to the nearest allowed
        candidate found, every point's nearest allowed segment is within ``d_a + 2 r`` of
        the centre, and those are the group's candidates.

        ``order`` (optional): the flat indices of the points, grouped (each group's points
        together), when the caller knows it (:meth:`grouped_candidates`).

        ``compiled``: score the points against their group's candidates in the compiled
        loop (:func:`icl_sumo.network.lane_kernels.score_groups`, the same distances to the
        bit); False: the numpy blocks (:meth:`_score_blocks`), the reference.
        """
        plan = self.grouped_candidates(x_m, y_m, group, max_dist_m=max_dist_m, max_pieces=max_pieces,
                                       heading_deg=heading_deg, heading_tol_deg=heading_tol_deg, order=order)
        n = plan.qx.size
        out = (np.full(n, -1, dtype=np.int64), np.full(n, np.inf), np.full(n, np.nan),
               np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan))
        lim = plan.lim
        if plan.general.size:  # the general path for the spread-out groups
            sx, sy = plan.qx[plan.general], plan.qy[plan.general]
            for o, v in zip(out, self._fields(sx, sy, *self._search(sx, sy, lim), lim)):
                o[plan.general] = v
        if plan.fast.size:
            pts = plan.order[plan.fast_points]
            px, py = plan.qx[pts], plan.qy[pts]
            if compiled:
                n_f = pts.size
                d2 = np.full(n_f, np.inf)
                seg = np.full(n_f, len(self._tab) - 1, dtype=np.int64)
                t = np.zeros(n_f)
                ax, ay, dx, dy = self._x_cols
                score_groups(px, py, plan.g0, plan.g1, plan.c0, plan.c1, plan.cand,
                             ax, ay, dx, dy, self._x_inv_len2, d2, seg, t, numba.get_num_threads())
                for o, v in zip(out, self._fields(px, py, d2, seg, t, lim)):
                    o[pts] = v
            else:  # the numpy blocks over the whole grouped order
                count = plan.c1 - plan.c0
                cand = np.full((plan.fast.size, int(count.max())), len(self._tab) - 1, dtype=np.int64)
                cand[np.repeat(np.arange(plan.fast.size), count),
                     np.arange(plan.cand.size) - np.repeat(plan.c0, count)] = plan.cand
                gx, gy = plan.qx[plan.order], plan.qy[plan.order]
                size = np.diff(plan.starts)
                rho2 = (gx - np.repeat(plan.cx, size)) ** 2 + (gy - np.repeat(plan.cy, size)) ** 2  # from the centre
                shells = (rho2, plan.cx, plan.cy, plan.r, plan.d_eff, lim)
                for sel, tab, sg in self._score_blocks(plan.starts, plan.fast, cand, count, shells):
                    sx, sy = gx[sel], gy[sel]
                    for o, v in zip(out, self._fields(sx, sy, *self._score(sx, sy, tab, sg), lim)):
                        o[plan.order[sel]] = v
        return LaneQuery(*(a.reshape(plan.shape) for a in out))

    def grouped_candidates(self, x_m, y_m, group, *, max_dist_m: float | None = None,
                           max_pieces: int = DEFAULT_MAX_PIECES, heading_deg=None,
                           heading_tol_deg: float = 90.0, order=None, inner: int = 1) -> "GroupedCandidates":
        """The plan of :meth:`nearest_grouped`: the points grouped, each group's candidate
        segments (the bound of :meth:`nearest_grouped`), and the points that take the
        general path instead (:class:`GroupedCandidates`). Compiled callers score the
        candidates themselves (:mod:`icl_sumo.estimation.road_kernel`).

        ``order`` (int ``[n]``, optional): the flat indices of all points in an order that
        keeps each group's points together (e.g. pairs sorted by vehicle, then particle),
        so that points given in the caller's own order need no sort here (the plan's
        ``order`` and the rows it writes are then the caller's flat indices). Groups are
        sorted anyway if it does not keep them together.

        ``inner > 1``: the flat points come in rows of ``inner`` consecutive points that
        share a group and a direction (e.g. the particles of one (filter, member) pair);
        ``group``, ``heading_deg`` and ``order`` are then per row (``[n / inner]``), and the
        plan lists rows, not points (:class:`GroupedCandidates`), so that no array of the
        points' size is made here. A group's centre and radius are those of its finite
        points (as with ``inner = 1``, the same to the bit: the same points in the same
        order); its direction is its first row's."""
        shape, qx, qy = self._flat_points(x_m, y_m)
        lim = self._limit(max_dist_m)
        inner = int(inner)
        if inner < 1 or qx.size % inner:
            raise IclError(f"grouped_candidates: inner must be a positive divisor of the {qx.size} points "
                           f"(got {inner}); fix: pass the length of the rows that share a group")
        n_rows = qx.size // inner
        if inner == 1:
            gid = np.broadcast_to(np.asarray(group), shape).ravel()
        else:
            gid = np.broadcast_to(np.asarray(group).reshape(-1) if np.ndim(group) else group, (n_rows,))
        finite = np.isfinite(qx) & np.isfinite(qy) if inner == 1 else None  # rows: the kernels skip NaN points
        if order is None:
            pts = np.flatnonzero(finite) if inner == 1 else np.arange(n_rows, dtype=np.int64)
        else:
            order = np.asarray(order).ravel()
            seen = np.zeros(n_rows, dtype=bool)
            if order.size == n_rows and np.issubdtype(order.dtype, np.integer) and order.size:
                if order.min() >= 0 and order.max() < n_rows:
                    seen[order] = True
            if order.size != n_rows or not seen.all():
                what = "points' flat indices" if inner == 1 else "rows' indices"
                raise IclError(f"grouped_candidates: order must list each of the {n_rows} {what} once "
                               f"(got {order.size} values of dtype {order.dtype}); fix: pass a permutation, or no order")
            pts = order.astype(np.int64, copy=False)
            if inner == 1:
                pts = pts[finite[order]]
        g = gid[pts]
        empty = np.zeros(0, np.int64)
        if g.size == 0:
            return GroupedCandidates(shape, qx, qy, lim, pts, empty, empty, empty, empty, empty, empty, empty, empty,
                                     empty, np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), inner, 0)
        if g.size > 1 and not np.all(g[1:] >= g[:-1]):  # group the points (callers may pre-sort)
            order = np.argsort(g, kind="stable")
            pts = pts[order]
            g = g[order]
        starts = np.r_[0, np.flatnonzero(g[1:] != g[:-1]) + 1, g.size]
        size = np.diff(starts)
        cx, cy, r2 = np.empty(size.size), np.empty(size.size), np.empty(size.size)
        n_finite = np.empty(size.size, np.int64)
        group_centres(qx, qy, np.ascontiguousarray(pts, np.int64), inner, starts.astype(np.int64), cx, cy, r2,
                      n_finite, numba.get_num_threads())
        void = n_finite == 0  # (rows only) groups without a finite point: the general path, which matches none
        if void.any():
            cx[void], cy[void], r2[void] = 0.0, 0.0, 0.0
        r = np.sqrt(r2) * (1 + 1e-9) + 1e-9
        d_c = np.sqrt(self._search(cx, cy, np.inf)[0])
        rad = np.minimum(d_c + 2.0 * r, lim + r) * (1 + 1e-9) + 1e-9
        head = None
        if heading_deg is not None:
            first = pts[starts[:-1]]
            if inner == 1:
                hd = np.broadcast_to(np.asarray(heading_deg, float), shape)  # a view: one value per group read
                head = hd[np.unravel_index(first, shape)] if len(shape) else np.full(first.size, float(hd))  # [G]: a group's first point's heading
            else:
                hd = np.asarray(heading_deg, float)
                head = np.broadcast_to(hd.reshape(-1) if hd.ndim else hd, (n_rows,))[first]  # its first row's
            if not np.isfinite(head).any():
                head = None
        # headed groups always take the fast path (candidates within reach, filtered by
        # direction); the others if their reach holds few enough pieces (counted only for them)
        fast = np.ones(size.size, dtype=bool) if head is not None else np.zeros(size.size, dtype=bool)
        unheaded = np.flatnonzero(~np.isfinite(head)) if head is not None else np.arange(size.size)
        if unheaded.size:
            n_pieces = np.asarray(self._tree.query_ball_point(np.column_stack((cx[unheaded], cy[unheaded])),
                                                              rad[unheaded] + self._half_m, workers=1,
                                                              return_length=True)).reshape(-1)
            fast[unheaded] = n_pieces <= int(max_pieces)
        fast &= ~void
        general = pts[np.repeat(~fast, size)]  # flat indices of the spread-out groups' points
        fg = np.flatnonzero(fast)
        d_eff = d_c
        if fg.size:
            cand, count = self.segments_near(cx[fg], cy[fg], rad[fg])
            if head is not None:
                cand, count, d_eff = self._heading_candidates(fg, cand, count, cx, cy, r, d_c, rad, lim, head,
                                                              heading_tol_deg)
            valid = cand >= 0
            flat = np.ascontiguousarray(cand[valid], dtype=np.int64)  # row by row, ascending
            cptr = np.r_[0, np.cumsum(valid.sum(axis=1))].astype(np.int64)
        else:
            flat, cptr = empty, np.zeros(1, np.int64)
        fast_points = np.flatnonzero(np.repeat(fast, size))  # positions in `order` of the fast groups' points
        # the fast groups' bounds in the order of their points (fast_points)
        sz = size[fg]
        g1 = np.cumsum(sz).astype(np.int64)
        return GroupedCandidates(shape, qx, qy, lim, pts, general, fg.astype(np.int64), fast_points, g1 - sz, g1,
                                 cptr[:-1], cptr[1:], flat, starts, None, cx, cy, r, d_eff, inner,
                                 int(n_finite[fg].sum()))

    def _allowed(self, cand: np.ndarray, head: np.ndarray, tol_deg: float) -> np.ndarray:
        """``[G', C]`` bool: candidate segments (padded with -1) whose heading lies within
        ``tol_deg`` of their group's ``head[G']`` (NaN: any)."""
        valid = cand >= 0
        out = np.zeros(cand.shape, dtype=bool)
        rows, cols = np.nonzero(valid)  # only the real entries (rows are padded to the longest)
        if rows.size:
            h = head[rows]
            diff = np.abs((self._x_heading[cand[rows, cols]] - h + 180.0) % 360.0 - 180.0)
            out[rows, cols] = ~np.isfinite(h) | (diff <= tol_deg)
        return out

    def _heading_candidates(self, fg, cand, count, cx, cy, r, d_c, rad, lim, head, tol_deg):
        """The candidates of the groups ``fg`` restricted to their direction of travel (see
        :meth:`nearest_grouped`), widened where the nearest allowed lane lies beyond the
        first search. Returns ``(cand [G', C'], count [G'], d_eff [G])`` with ``d_eff`` the
        centre distances the scoring bounds use (the allowed ones for headed groups)."""
        h = head[fg]
        headed = np.isfinite(h)
        ok = self._allowed(cand, h, tol_deg)
        d2c, _ = _foot_d2(cx[fg], cy[fg], self._tab[np.where(cand < 0, len(self._tab) - 1, cand)])
        d_a = np.sqrt(np.where(ok, d2c, np.inf).min(axis=1)) if cand.shape[1] else np.full(fg.size, np.inf)
        need = np.minimum(d_a + 2.0 * r[fg], lim + r[fg]) * (1 + 1e-9) + 1e-9
        rows = [np.where(ok[i], cand[i], -1) for i in range(fg.size)]
        # no allowed lane found and no distance limit: widen the search until one is (the
        # network's extent at most), then the bound above
        lost = headed & ~np.isfinite(need)
        if lost.any():
            span = float(np.hypot(*(self.seg_a_m.max(axis=0) - self.seg_a_m.min(axis=0)))) + 1.0
            for i in np.flatnonzero(lost):
                radius = max(float(rad[fg[i]]), 25.0)
                while True:
                    c1, _ = self.segments_near(cx[fg[i]:fg[i] + 1], cy[fg[i]:fg[i] + 1], np.array([radius]))
                    ok1 = self._allowed(c1, h[i:i + 1], tol_deg)[0]
                    if ok1.any() or radius > span:
                        break
                    radius *= 2.0
                if ok1.any():
                    d2, _ = _foot_d2(cx[fg[i]:fg[i] + 1], cy[fg[i]:fg[i] + 1], self._tab[c1[0][ok1]])
                    need[i] = (np.sqrt(d2.min()) + 2.0 * r[fg[i]]) * (1 + 1e-9) + 1e-9
        wider = headed & (need > rad[fg]) & np.isfinite(need)
        if wider.any():
            w = np.flatnonzero(wider)
            c2, _n2 = self.segments_near(cx[fg[w]], cy[fg[w]], need[w])
            ok2 = self._allowed(c2, h[w], tol_deg)
            for j, i in enumerate(w):
                rows[i] = np.where(ok2[j], c2[j], -1)
        kept = [row[row >= 0] for row in rows]
        count = np.fromiter((len(k) for k in kept), dtype=np.int64, count=len(kept))
        out = np.full((fg.size, int(count.max()) if count.size else 0), -1, dtype=np.int64)
        for i, k in enumerate(kept):
            out[i, : len(k)] = np.sort(k)
        d_eff = d_c.copy()
        d_eff[fg[headed]] = np.where(np.isfinite(d_a[headed]), d_a[headed], (need[headed] - 1e-9) / (1 + 1e-9) - 2.0 * r[fg[headed]])
        return out, count, d_eff

    def _score_blocks(self, starts, fg, cand, count, shells):
        """Yield ``(points, candidate rows, segments)`` blocks for the exact scoring.

        Blocks of about ``_CHUNK * DEFAULT_K`` point-candidate pairs: a big group alone (a
        slice of its points, its candidates ``[C, 5]`` broadcast against them), runs of
        small groups together, in order of their candidate count (candidates padded to the
        run's widest row, ``[n, C, 5]`` copied per point from the run's rows). Groups
        without candidates are skipped (no lane in reach).

        A big group's points within half its radius of its centre (most of a particle
        cloud: the radius is set by the farthest particle) are scored against only the
        candidates that can be nearest to them: with ``rho`` a point's distance from the
        centre, its nearest segment is within ``d_c + 2 rho`` (and, with a distance limit,
        only segments within ``lim + rho`` count), the bound of :meth:`nearest_grouped`
        applied per point. ``shells = (rho2 [n] (squared), cx [G], cy [G], r [G], d_c [G],
        lim)``.
        Selecting with a mask keeps the candidates ascending, so ties still go to the
        lowest segment index.
        """
        rho2, cx, cy, r, d_c, lim = shells
        budget = _CHUNK * DEFAULT_K
        # groups by candidate count: a run of small groups is padded to its widest row, so
        # neighbours of similar width waste little (point order does not matter: results
        # are written back by index)
        order = np.argsort(count, kind="stable")
        fg, cand, count = fg[order], cand[order], count[order]
        sizes = starts[fg + 1] - starts[fg]
        j = 0
        while j < fg.size:
            c = int(count[j])
            if c == 0:
                j += 1
                continue
            if sizes[j] * c >= budget:
                g = fg[j]
                segs = cand[j, :c]
                tab = self._tab[segs]
                s0, s1 = int(starts[g]), int(starts[g + 1])
                r_in = 0.5 * r[g]
                d_cs = np.sqrt(_foot_d2(cx[g : g + 1], cy[g : g + 1], tab)[0][0])  # [C] from the centre
                near = d_cs <= min(d_c[g] + 2.0 * r_in, lim + r_in) * (1 + 1e-9) + 1e-9
                if near.sum() > 0.75 * c:  # one pass over all candidates
                    step = max(1, budget // c)
                    for b0 in range(s0, s1, step):
                        yield slice(b0, min(b0 + step, s1)), tab, segs
                    j += 1
                    continue
                inner = rho2[s0:s1] <= r_in * r_in
                for pts, tab_p, segs_p in ((s0 + np.flatnonzero(inner), tab[near], segs[near]),
                                           (s0 + np.flatnonzero(~inner), tab, segs)):
                    if pts.size == 0 or segs_p.size == 0:  # no segment in reach: left unmatched
                        continue
                    step = max(1, budget // segs_p.size)
                    for b0 in range(0, pts.size, step):
                        yield pts[b0 : b0 + step], tab_p, segs_p
                j += 1
                continue
            j1, acc, cmax = j, 0, 0
            while j1 < fg.size and count[j1] > 0:
                cm = max(cmax, int(count[j1]))
                if (acc + sizes[j1]) * cm > budget and j1 > j:
                    break
                acc += sizes[j1]
                cmax = cm
                j1 += 1
            sz = sizes[j:j1]
            sel = np.repeat(starts[fg[j:j1]] - (np.cumsum(sz) - sz), sz) + np.arange(int(sz.sum()))
            rows = cand[j:j1, :cmax]  # [R, C]
            # the run's rows once ([5, R, C], small), then copied per point along the point
            # axis: a block copy instead of a gather from the whole table, and each column
            # of the [n, C, 5] view is contiguous for the arithmetic of _foot_d2
            cols = np.ascontiguousarray(np.moveaxis(self._tab[rows], -1, 0))
            yield sel, np.moveaxis(np.repeat(cols, sz, axis=1), 0, -1), np.repeat(rows, sz, axis=0)
            j = j1

    @staticmethod
    def _score(qx, qy, tab, seg):
        """Nearest of candidate rows ``tab`` ([C, 5] shared or [n, C, 5], segments ascending
        along the last axis) for points [n]: (d2 [n], segment [n], t [n]). The arithmetic
        of :meth:`_candidates` (bitwise the same distances); the first minimum over
        ascending segment indices is the lowest-index tie."""
        d2, t = _foot_d2(qx, qy, tab)
        j = np.argmin(d2, axis=1)
        rows = np.arange(len(j))
        return d2[rows, j], (seg[j] if seg.ndim == 1 else seg[rows, j]), t[rows, j]

    def lanes_within(self, x_m: float, y_m: float, radius_m: float) -> np.ndarray:
        """Sorted indices [M] of lanes whose centre line comes within ``radius_m`` of (x, y)."""
        if not radius_m >= 0:
            raise IclError(f"radius_m must be >= 0, got {radius_m}")
        pieces = self._tree.query_ball_point((float(x_m), float(y_m)), radius_m + self._half_m)
        if not pieces:
            return np.zeros(0, dtype=np.int64)
        seg = np.unique(self._piece_seg[np.asarray(pieces, dtype=np.int64)])
        tab = self._tab[seg]
        ex = float(x_m) - tab[:, _AX]
        ey = float(y_m) - tab[:, _AY]
        t = np.clip((ex * tab[:, _DX] + ey * tab[:, _DY]) * tab[:, _INV_LEN2], 0.0, 1.0)
        d2 = (ex - t * tab[:, _DX]) ** 2 + (ey - t * tab[:, _DY]) ** 2
        return np.unique(self.seg_lane[seg[d2 <= radius_m * radius_m]])

    def __repr__(self) -> str:
        return (f"LaneMap({self.n_lanes} lanes, {len(self.seg_lane)} segments, "
                f"{self._n_piece} index pieces of <= {self.piece_m:g} m)")


def _foot_d2(qx: np.ndarray, qy: np.ndarray, tab: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Squared distance of points [n] to candidate segments ``tab`` ([C, 5] or [n, C, 5]) and
    the foot parameter t in [0, 1], both [n, C]: the one distance formula of every query."""
    ex = qx[:, None] - tab[..., _AX]
    ey = qy[:, None] - tab[..., _AY]
    dx = tab[..., _DX]
    dy = tab[..., _DY]
    t = (ex * dx + ey * dy) * tab[..., _INV_LEN2]
    np.clip(t, 0.0, 1.0, out=t)
    ex -= t * dx
    ey -= t * dy
    return ex * ex + ey * ey, t


#: Bump when the cached lane arrays change (part of their key).
_LANE_CACHE_VERSION = "v3"  # v2: one folder per entry, with its SHA-256; v3: edge topology


def lane_arrays_cached(net_path: "str | Path", *, vclass: str = "passenger", include_internal: bool = True,
                       cache_root: "Path | None" = None, log=None) -> Path:
    """The cached ``lanes.npz`` of a net (``lanemaps/<key>/lanes.npz``), made if missing or
    broken: arrays ``ids`` [L] str, ``widths`` [L], ``lengths`` [L], ``points`` [N, 2]
    (all lanes' shape points, m), ``offsets`` [L + 1] (lane i's points are
    ``points[offsets[i]:offsets[i+1]]``), ``internal`` [L] bool, and the topology ``edges``
    [L] str, ``oneway`` [L] bool, ``opposite`` [L] str (:func:`_read_lanes`).

    ``log(line)`` receives the one-line note when a broken entry is rebuilt.
    """
    import hashlib

    from ..settings.cache import cached_file
    from ..settings import cache_dir

    path = Path(net_path)
    if not path.is_file():
        raise DataError(f"SUMO network not found: {path} (build it with 'network build')")
    h = hashlib.sha256(path.read_bytes())
    h.update(f"|{vclass}|{include_internal}|{_LANE_CACHE_VERSION}".encode())

    def build(tmp: Path) -> None:
        ids, widths, lengths, shapes, internal, edges, oneway, opposite = _read_lanes(path, vclass, include_internal)
        offsets = np.r_[0, np.cumsum([len(sh) for sh in shapes])]
        np.savez(tmp / "lanes.npz", ids=np.asarray(ids, dtype=str), widths=np.asarray(widths, float),
                 lengths=np.asarray(lengths, float),
                 points=np.concatenate([np.asarray(sh, float)[:, :2] for sh in shapes]), offsets=offsets,
                 internal=np.asarray(internal, bool), edges=np.asarray(edges, dtype=str),
                 oneway=np.asarray(oneway, bool), opposite=np.asarray(opposite, dtype=str))

    folder = (cache_root or cache_dir()) / "lanemaps" / h.hexdigest()[:20]
    return cached_file(folder, "lanes.npz", build, what="lane map", log=log)


def _read_lanes(net, vclass, include_internal):
    """(ids, widths, lengths, shapes, internal, edges, oneway, opposite) of the net's lanes
    that allow ``vclass``.

    Topology from sumolib: a lane's edge; the edge is one-way when no normal edge runs from
    its end junction back to its start junction (the opposite direction), which is then
    ``opposite`` (the first such edge by id; "" for one-way and junction-internal edges).
    """
    import sumolib  # deferred: no side effects / heavy imports at module import

    if isinstance(net, (str, Path)):
        path = Path(net)
        if not path.is_file():
            raise DataError(f"SUMO network not found: {path} (build it with "
                            f"icl_sumo.network.build.ensure_network or pass an existing .net.xml)")
        net = sumolib.net.readNet(str(path), withInternal=include_internal)
    ids, widths, lengths, shapes, internal, edges, oneway, opposite = [], [], [], [], [], [], [], []
    for edge in net.getEdges():
        func = edge.getFunction()
        if func == "internal" and not include_internal:
            continue
        back = ""
        if func != "internal":
            back_edges = sorted(e.getID() for e in edge.getToNode().getOutgoing()
                                if e.getToNode() is edge.getFromNode() and e.getFunction() != "internal")
            back = back_edges[0] if back_edges else ""
        for lane in edge.getLanes():
            if vclass is not None and not lane.allows(vclass):
                continue
            ids.append(lane.getID())
            widths.append(lane.getWidth())
            lengths.append(lane.getLength())
            shapes.append(np.asarray(lane.getShape(), dtype=np.float64))
            internal.append(func == "internal")
            edges.append(edge.getID())
            oneway.append(func != "internal" and not back)
            opposite.append(back)
    if not ids:
        raise IclError(f"no lanes in the network allow vclass {vclass!r} "
                       f"(use a SUMO vehicle class such as 'passenger')")
    return ids, widths, lengths, shapes, internal, edges, oneway, opposite
