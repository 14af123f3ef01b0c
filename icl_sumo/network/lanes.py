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

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
from scipy.spatial import cKDTree

from ..errors import DataError, IclError

__all__ = ["LaneMap", "LaneQuery", "UnknownLaneError"]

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
    ) -> None:
        """Args:
            lane_ids: [L] lane ids.
            width_m: [L] lane widths (m).
            length_m: [L] SUMO lane lengths (m); None = the shape lengths.
            shapes_m: L arrays [n_i, 2] (n_i >= 2) of centre-line points (m).
            internal: [L] junction-internal flags (default all False).
            piece_m: maximum piece length of the spatial index (m), > 0.
            k: nearest pieces examined per point in the first pass, >= 1.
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

        # --- segments (a loop over lanes, once, at build time) ---
        a_parts, b_parts, lane_parts = [], [], []
        geom_len = np.zeros(n_lanes)
        for i, shape in enumerate(shapes_m):
            pts = np.asarray(shape, dtype=np.float64)[:, :2]
            if pts.shape[0] < 2:
                raise IclError(f"lane {self.lane_ids[i]!r} has fewer than 2 shape points")
            seg_len = np.hypot(*(pts[1:] - pts[:-1]).T)
            geom_len[i] = seg_len.sum()
            keep = seg_len > 0
            if not keep.any():  # a zero-length lane: keep one degenerate segment
                keep[0] = True
            a_parts.append(pts[:-1][keep])
            b_parts.append(pts[1:][keep])
            lane_parts.append(np.full(int(keep.sum()), i, dtype=np.int64))
        self.length_m = (geom_len.copy() if length_m is None
                         else np.asarray(length_m, dtype=np.float64).copy())
        self.geom_factor = np.where(geom_len > 0, self.length_m / np.where(geom_len > 0, geom_len, 1.0), 1.0)

        self.seg_a_m = np.concatenate(a_parts)
        self.seg_b_m = np.concatenate(b_parts)
        self.seg_lane = np.concatenate(lane_parts)
        d = self.seg_b_m - self.seg_a_m
        seg_len = np.hypot(d[:, 0], d[:, 1])
        # lane position at seg_a: cumulative geometric length within the lane, scaled
        cum = np.cumsum(seg_len)
        start = np.r_[0, np.flatnonzero(np.diff(self.seg_lane)) + 1]
        first_of_lane = np.repeat(start, np.diff(np.r_[start, len(seg_len)]))
        geo_s0 = cum - seg_len - (cum[first_of_lane] - seg_len[first_of_lane])
        self.seg_s0_m = geo_s0 * self.geom_factor[self.seg_lane]
        self.seg_heading_deg = np.mod(np.degrees(np.arctan2(d[:, 0], d[:, 1])), 360.0)
        self._seg_len_pos = seg_len * self.geom_factor[self.seg_lane]  # length in lane-pos units

        # packed table gathered per candidate; last row = sentinel for "no neighbour"
        n_seg = len(seg_len)
        tab = np.empty((n_seg + 1, 5))
        tab[:n_seg, _AX] = self.seg_a_m[:, 0]
        tab[:n_seg, _AY] = self.seg_a_m[:, 1]
        tab[:n_seg, _DX] = d[:, 0]
        tab[:n_seg, _DY] = d[:, 1]
        tab[:n_seg, _INV_LEN2] = np.where(seg_len > 0, 1.0 / np.where(seg_len > 0, seg_len, 1.0) ** 2, 0.0)
        tab[n_seg] = (_SENTINEL_XY, _SENTINEL_XY, 0.0, 0.0, 0.0)
        self._tab = tab

        # --- pieces of bounded length for the k-d tree ---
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
        self._k = max(1, int(k))
        self.piece_m = float(piece_m)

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
        import sumolib  # deferred: no side effects / heavy imports at module import

        if isinstance(net, (str, Path)):
            path = Path(net)
            if not path.is_file():
                raise DataError(f"SUMO network not found: {path} (build it with "
                                f"icl_sumo.network.build.ensure_network or pass an existing .net.xml)")
            net = sumolib.net.readNet(str(path), withInternal=include_internal)
        ids, widths, lengths, shapes, internal = [], [], [], [], []
        for edge in net.getEdges():
            func = edge.getFunction()
            if func == "internal" and not include_internal:
                continue
            for lane in edge.getLanes():
                if vclass is not None and not lane.allows(vclass):
                    continue
                ids.append(lane.getID())
                widths.append(lane.getWidth())
                lengths.append(lane.getLength())
                shapes.append(np.asarray(lane.getShape(), dtype=np.float64))
                internal.append(func == "internal")
        if not ids:
            raise IclError(f"no lanes in the network allow vclass {vclass!r} "
                           f"(use a SUMO vehicle class such as 'passenger')")
        return cls(ids, widths, lengths, shapes, internal=internal, piece_m=piece_m, k=k)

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
        ex = qx[:, None] - tab[..., _AX]
        ey = qy[:, None] - tab[..., _AY]
        dx = tab[..., _DX]
        dy = tab[..., _DY]
        t = (ex * dx + ey * dy) * tab[..., _INV_LEN2]
        np.clip(t, 0.0, 1.0, out=t)
        ex -= t * dx
        ey -= t * dy
        d2 = ex * ex + ey * ey
        j = np.argmin(d2, axis=1)
        rows = np.arange(len(j))
        return d2[rows, j], seg[rows, j], t[rows, j]

    def nearest(self, x_m, y_m, *, max_dist_m: float | None = None) -> LaneQuery:
        """Exact nearest lane centre line for points of any shape.

        Args:
            x_m, y_m: arrays (same shape, any shape, or scalars) of SUMO x/y (m).
            max_dist_m: if given, points farther than this from every lane get lane -1,
                distance inf and NaN elsewhere (and are cheaper to answer).
        Returns:
            :class:`LaneQuery` with arrays of the input shape.
        """
        x = np.asarray(x_m, dtype=np.float64)
        y = np.asarray(y_m, dtype=np.float64)
        if x.shape != y.shape:
            x, y = np.broadcast_arrays(x, y)
        shape = x.shape
        qx = x.ravel()
        qy = y.ravel()
        n = qx.size
        ub = np.inf if max_dist_m is None else float(max_dist_m) + self._half_m
        if max_dist_m is not None and max_dist_m < 0:
            raise IclError(f"max_dist_m must be >= 0, got {max_dist_m}")
        finite = np.isfinite(qx) & np.isfinite(qy)
        best_d2 = np.full(n, np.inf)
        best_seg = np.full(n, len(self._tab) - 1)
        best_t = np.zeros(n)

        # Visit points in spatial order (100 m cells): neighbouring queries then touch the
        # same tree nodes and segment rows, which roughly halves the time for scattered input
        # such as flattened [P, V] particle clouds. Results are written back by index.
        todo = np.flatnonzero(finite)
        cell = (np.floor(qx[todo] * 0.01).astype(np.int64) << 32) + np.floor(qy[todo] * 0.01).astype(np.int64)
        todo = todo[np.argsort(cell, kind="stable")]
        pts = np.column_stack((qx, qy))
        lim = np.inf if max_dist_m is None else float(max_dist_m)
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

        dist = np.sqrt(best_d2)
        found = finite & (dist <= lim)
        lane = np.where(found, self.seg_lane[np.minimum(best_seg, len(self.seg_lane) - 1)], -1)
        dist = np.where(found, dist, np.inf)

        lateral = np.full(n, np.nan)
        along = np.full(n, np.nan)
        heading = np.full(n, np.nan)
        width = np.full(n, np.nan)
        f = np.flatnonzero(found)
        if f.size:
            s = best_seg[f]
            tab = self._tab[s]
            cross = tab[:, _DX] * (qy[f] - tab[:, _AY]) - tab[:, _DY] * (qx[f] - tab[:, _AX])
            lateral[f] = np.where(cross < 0, -dist[f], dist[f])
            along[f] = self.seg_s0_m[s] + best_t[f] * self._seg_len_pos[s]
            heading[f] = self.seg_heading_deg[s]
            width[f] = self.width_m[lane[f]]
        return LaneQuery(
            lane=lane.reshape(shape),
            distance_m=dist.reshape(shape),
            lateral_m=lateral.reshape(shape),
            along_m=along.reshape(shape),
            heading_deg=heading.reshape(shape),
            width_m=width.reshape(shape),
        )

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
