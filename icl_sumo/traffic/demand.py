"""Rush-hour demand: seeded trips from SUMO's randomTrips.py, routed with duarouter.

Time mapping: SUMO time 0 s = 07:00 local time. The default profile is a weekday morning
peak on Ann Arbor: the insertion rate ramps up from 07:00, is flat at the peak from 07:45 to
08:15 and falls back by 09:00 (a trapezoid in vehicles per hour, see :class:`DemandConfig`).

How trips are drawn:

- **Origins** (``<prefix>.src.xml``): edge weight = edge length x a factor for the edge
  type (residential streets highest: people leave home), plus commuters entering the city
  on major roads at the network boundary (``fringe_factor``). Motorways are not origins
  except at the boundary.
- **Destinations** (``<prefix>.dst.xml``): edge weight = edge length x (background +
  sum of Gaussian attractions around downtown, Central Campus, North Campus and the
  University of Michigan medical centre; real lon/lat converted to network x/y). A network
  without geo-reference (e.g. a netgenerate grid) gets the background weight only.
- **Departure times**: randomTrips ``--insertion-rate`` with one rate per bin of
  ``bin_s`` seconds (the profile at the bin centre), so departures per bin follow the
  profile. Trips shorter than ``min_distance_m`` (straight line) are redrawn.
- **Routes**: randomTrips validates the trips with duarouter (unroutable ones are
  redrawn), then duarouter routes them (fastest path by contraction hierarchies, single
  thread, ``--remove-loops``). Vehicles are class passenger, ``departLane="best"``,
  ``departSpeed="max"``.

:func:`ensure_routes` caches the ``.rou.xml`` under ``cache_dir()/routes/`` keyed by the
network file bytes, the config values, the seed and the SUMO version; the file is written
to a temporary folder and renamed into place, its SHA-256 is kept beside it and checked on
every use (see :mod:`icl_sumo.settings.cache`), and its header carries no time stamp or path, so
the same inputs give byte-identical files. Routes derive from OSM data: (c) OpenStreetMap
contributors, ODbL 1.0.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..settings.cache import cached_file
from ..config import param
from ..errors import ConfigError, DataError, IclError
from ..constants import OSM_ATTRIBUTION
from ..network.build import sumo_binary, sumo_tools_dir, sumo_version
from ..settings import cache_dir, umask

#: Bump when the generation procedure changes (part of the cache key).
DEMAND_CODE_VERSION = "1"

#: Trip attractors (lon_deg, lat_deg): real places in Ann Arbor, MI.
ATTRACTORS_LONLAT: dict[str, tuple[float, float]] = {
    "downtown": (-83.7485, 42.2808),  # Main St x Liberty St
    "central_campus": (-83.7382, 42.2768),  # the Diag, University of Michigan
    "north_campus": (-83.7160, 42.2920),  # Bonisteel Blvd / Pierpont Commons
    "medical_center": (-83.7286, 42.2843),  # University Hospital, Michigan Medicine
}

#: Origin weight factor per edge type (times edge length); types not listed use 'other'.
_ORIGIN_TYPE_FACTOR = {
    "highway.residential": 1.0,
    "highway.living_street": 1.0,
    "highway.unclassified": 0.5,
    "highway.tertiary": 0.3,
    "highway.secondary": 0.15,
    "highway.primary": 0.1,
}
_MAJOR_TYPES = (
    "highway.motorway", "highway.trunk", "highway.primary", "highway.secondary", "highway.tertiary",
)
_NO_LOCAL_TRIPS = ("highway.motorway", "highway.motorway_link", "highway.trunk", "highway.trunk_link")


@dataclass(frozen=True)
class DemandConfig:
    """Rush-hour demand (times in SUMO seconds; 0 s = 07:00 local time)."""

    # times at most two days: the longest warm-up plus the longest measured period ([sumo])
    begin_s: float = param(0.0, lo=0.0, hi=172_800.0, doc="first departure (0 s = 07:00)")
    ramp_end_s: float = param(2700.0, lo=0.0, hi=172_800.0, doc="rate reaches the peak (07:45)")
    peak_end_s: float = param(4500.0, lo=0.0, hi=172_800.0, doc="rate leaves the peak (08:15)")
    end_s: float = param(7200.0, lo=1.0, hi=172_800.0, doc="last departure; rate back to base (09:00)")
    peak_veh_per_hour: float = param(6000.0, lo=0.0, hi=100000.0, doc="insertion rate at the peak")
    base_veh_per_hour: float = param(2000.0, lo=0.0, hi=100000.0, doc="insertion rate at begin_s and end_s")
    bin_s: float = param(60.0, lo=1.0, hi=3600.0, doc="width of the constant-rate bins")
    residential_origin_factor: float = param(
        1.0, lo=0.0, hi=1.0, doc="0: origins by length only; 1: full residential weighting"
    )
    fringe_factor: float = param(
        20.0, lo=0.0, hi=1000.0, doc="origin weight of major roads entering at the boundary (x length factor)"
    )
    attraction_radius_m: float = param(800.0, lo=50.0, hi=5000.0, doc="1-sigma radius of each attractor")
    downtown_weight: float = param(1.0, lo=0.0, hi=100.0, doc="destination attraction of downtown")
    central_campus_weight: float = param(1.5, lo=0.0, hi=100.0, doc="attraction of Central Campus")
    north_campus_weight: float = param(1.0, lo=0.0, hi=100.0, doc="attraction of North Campus")
    medical_center_weight: float = param(1.5, lo=0.0, hi=100.0, doc="attraction of the medical centre")
    background_dst_weight: float = param(0.3, lo=0.0, hi=100.0, doc="destination weight everywhere else")
    min_distance_m: float = param(2500.0, lo=0.0, hi=50000.0, doc="minimum straight-line trip length")

    def validate(self) -> None:
        """Raise :class:`ConfigError` if the profile times are out of order."""
        if not (self.begin_s <= self.ramp_end_s <= self.peak_end_s <= self.end_s) or self.begin_s >= self.end_s:
            raise ConfigError(
                f"demand times out of order: begin_s={self.begin_s}, ramp_end_s={self.ramp_end_s}, "
                f"peak_end_s={self.peak_end_s}, end_s={self.end_s}; fix: make begin_s <= ramp_end_s <= "
                f"peak_end_s <= end_s and begin_s < end_s"
            )


def rate_profile(cfg: DemandConfig, t_s: np.ndarray) -> np.ndarray:
    """Insertion rate (veh/h) at times ``t_s`` [N] (s): the trapezoid of ``cfg``; 0 outside."""
    t = np.asarray(t_s, dtype=float)
    xp = [cfg.begin_s, cfg.ramp_end_s, cfg.peak_end_s, cfg.end_s]
    fp = [cfg.base_veh_per_hour, cfg.peak_veh_per_hour, cfg.peak_veh_per_hour, cfg.base_veh_per_hour]
    # np.interp needs increasing xp; nudge equal knots apart
    xp = np.maximum.accumulate(np.asarray(xp) + np.arange(4) * 1e-9)
    rate = np.interp(t, xp, fp)
    return np.where((t >= cfg.begin_s) & (t < cfg.end_s), rate, 0.0)


def bin_rates(cfg: DemandConfig) -> tuple[np.ndarray, np.ndarray]:
    """``(edges_s [B+1], rate_veh_per_hour [B])``: the constant-rate bins handed to randomTrips."""
    n = max(1, int(round((cfg.end_s - cfg.begin_s) / cfg.bin_s)))
    edges = np.linspace(cfg.begin_s, cfg.end_s, n + 1)
    return edges, rate_profile(cfg, 0.5 * (edges[:-1] + edges[1:]))


def _edge_weights(net_path: Path, cfg: DemandConfig) -> tuple[dict[str, float], dict[str, float]]:
    """Origin and destination weights per edge id (unnormalised)."""
    import sumolib

    net = sumolib.net.readNet(str(net_path), withInternal=False)
    edges = [e for e in net.getEdges(withInternal=False) if e.getFunction() == "" and e.allows("passenger")]
    if not edges:
        raise DataError(f"network {net_path} has no edges for passenger cars; fix: rebuild it with car roads")
    centres = {}
    if str(net._location.get("projParameter", "!")) != "!":  # a geo-referenced network
        for name, (lon, lat) in ATTRACTORS_LONLAT.items():
            centres[name] = np.asarray(net.convertLonLat2XY(lon, lat))
    weights = {
        "downtown": cfg.downtown_weight,
        "central_campus": cfg.central_campus_weight,
        "north_campus": cfg.north_campus_weight,
        "medical_center": cfg.medical_center_weight,
    }
    mid_xy = np.array([np.mean(np.asarray(e.getShape()), axis=0) for e in edges])  # [E, 2]
    attraction = np.full(len(edges), cfg.background_dst_weight)
    for name, c in centres.items():
        d2 = np.sum((mid_xy - c) ** 2, axis=1)
        attraction += weights[name] * np.exp(-0.5 * d2 / cfg.attraction_radius_m**2)
    src: dict[str, float] = {}
    dst: dict[str, float] = {}
    a = cfg.residential_origin_factor
    for e, att in zip(edges, attraction):
        etype, length = e.getType(), e.getLength()
        local = etype not in _NO_LOCAL_TRIPS
        boundary_in = e.is_fringe(e._incoming) and not e.is_fringe(e._outgoing)
        w_src = 0.0
        if local and e.getOutgoing():
            w_src = length * ((1.0 - a) + a * _ORIGIN_TYPE_FACTOR.get(etype, 0.1))
        if boundary_in and etype in _MAJOR_TYPES + ("highway.motorway_link",):
            w_src += length * cfg.fringe_factor
        if w_src > 0:
            src[e.getID()] = w_src
        if local and e.getIncoming():
            dst[e.getID()] = length * float(att)
    return src, dst


def _write_weights(path: Path, weights: dict[str, float], kind: str) -> None:
    with open(path, "w") as f:
        f.write(f'<edgedata>\n    <interval id="{kind}" begin="0" end="1e9">\n')
        for eid in sorted(weights):
            f.write(f'        <edge id="{eid}" value="{weights[eid]:.6g}"/>\n')
        f.write("    </interval>\n</edgedata>\n")


def routes_key(net_path: Path, cfg: DemandConfig, seed: int) -> str:
    """Cache key (16 hex digits): net file bytes, config values, seed, SUMO and code version."""
    h = hashlib.sha256()
    with open(net_path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    h.update(json.dumps(dataclasses.asdict(cfg), sort_keys=True).encode())
    h.update(f"seed={int(seed)}|{sumo_version()}|{DEMAND_CODE_VERSION}".encode())
    return h.hexdigest()[:16]


_HEADER_COMMENT = re.compile(rb"<!--.*?-->\s*", re.S)


def _run(cmd: list[str], cwd: Path, what: str) -> None:
    import pyproj
    import sumo

    env = dict(os.environ)
    env["SUMO_HOME"] = sumo.SUMO_HOME
    env.setdefault("PROJ_DATA", pyproj.datadir.get_data_dir())  # silences "Cannot find proj.db"
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, env=env, check=False)
    if proc.returncode != 0:
        tail = " | ".join((proc.stderr or proc.stdout).strip().splitlines()[-3:])
        raise IclError(f"{what} failed: {tail[:300]}; fix: check the network file and the [demand] settings")


def generate_routes(net_path: Path | str, cfg: DemandConfig, seed: int, out_path: Path | str) -> Path:
    """Generate the rush-hour route file ``out_path`` (no cache). See :func:`ensure_routes`."""
    cfg.validate()
    net_path = Path(net_path).resolve()
    if not net_path.is_file():
        raise DataError(f"network file not found: {net_path}; fix: build it with 'icl-sumo network build NAME'")
    out_path = Path(out_path)
    _, rates = bin_rates(cfg)
    if not np.any(rates > 0):
        raise ConfigError("demand has zero vehicles per hour everywhere; fix: set peak_veh_per_hour > 0")
    with tempfile.TemporaryDirectory(prefix="icl_demand_") as tmp_s:
        tmp = Path(tmp_s)
        src, dst = _edge_weights(net_path, cfg)
        _write_weights(tmp / "w.src.xml", src, "src")
        _write_weights(tmp / "w.dst.xml", dst, "dst")
        trips = tmp / "trips.xml"
        rt = [
            sys.executable, str(sumo_tools_dir() / "randomTrips.py"),
            "-n", str(net_path),
            "-o", str(trips),
            "--weights-prefix", str(tmp / "w"),
            "--seed", str(int(seed)),
            "-b", repr(float(cfg.begin_s)), "-e", repr(float(cfg.end_s)),
            "--insertion-rate", *[f"{r:.6f}" for r in rates],
            "--random-depart",
            "--vehicle-class", "passenger",
            "--prefix", "veh",
            "--trip-attributes", 'departLane="best" departSpeed="max"',
            "--min-distance", repr(float(cfg.min_distance_m)),
            "--maxtries", "200",
            "--duarouter-routing-algorithm", "CH",
        ]
        _run(rt, tmp, "randomTrips.py")
        raw = tmp / "routes.rou.xml"
        dua = [
            str(sumo_binary("duarouter")),
            "-n", str(net_path), "--route-files", str(trips), "-o", str(raw),
            "--ignore-errors", "--remove-loops", "--no-step-log", "--no-warnings",
            "--seed", str(int(seed)), "--routing-threads", "1",
            "--routing-algorithm", "CH",
            "--alternatives-output", str(tmp / "alt.xml"),
        ]
        _run(dua, tmp, "duarouter")
        body = _HEADER_COMMENT.sub(b"", raw.read_bytes().split(b"?>", 1)[-1], count=1).lstrip()
        header = (
            '<?xml version="1.0" encoding="UTF-8"?>\n'
            f"<!-- icl_sumo rush-hour demand; seed {int(seed)}; {sumo_version()}; "
            f"derived from OpenStreetMap data, {OSM_ATTRIBUTION}, ODbL 1.0;\n"
            f"     config: {json.dumps(dataclasses.asdict(cfg), sort_keys=True)} -->\n"
        ).encode()
        out_path.parent.mkdir(parents=True, exist_ok=True)
        fd, part = tempfile.mkstemp(prefix=out_path.name + ".", suffix=".part", dir=out_path.parent)
        try:
            os.fchmod(fd, 0o666 & ~umask())
            with os.fdopen(fd, "wb") as f:
                f.write(header + body)
            os.replace(part, out_path)
        finally:
            if os.path.exists(part):
                os.unlink(part)
    return out_path


def ensure_routes(
    net_path: Path | str, cfg: DemandConfig, seed: int, *, cache_root: Path | None = None,
    log: Callable[[str], None] | None = None,
) -> Path:
    """Path of the cached rush-hour ``.rou.xml`` for this network, config and seed.

    Generated on first use under ``<cache_root or cache_dir()>/routes/<key>/rush_hour.rou.xml``
    (key: :func:`routes_key`); same inputs -> byte-identical file. Checked against its
    SHA-256 on every call and regenerated (with a line to ``log``) when broken.
    """
    net_path = Path(net_path).resolve()
    if not net_path.is_file():
        raise DataError(f"network file not found: {net_path}; fix: build it with 'icl-sumo network build NAME'")
    cfg.validate()
    key = routes_key(net_path, cfg, seed)
    base = Path(cache_root) if cache_root is not None else cache_dir()
    return cached_file(base / "routes" / key, "rush_hour.rou.xml",
                       lambda tmp: generate_routes(net_path, cfg, seed, tmp / "rush_hour.rou.xml"),
                       what="route file", log=log)


def departures_s(route_path: Path | str) -> np.ndarray:
    """Departure times (s) [N] of the vehicles in a route file, in file order."""
    import sumolib

    return np.array(
        [float(v.depart) for v in sumolib.xml.parse_fast(str(route_path), "vehicle", ["id", "depart"])]
    )


__all__ = [
    "ATTRACTORS_LONLAT",
    "DemandConfig",
    "bin_rates",
    "departures_s",
    "ensure_routes",
    "generate_routes",
    "rate_profile",
    "routes_key",
]
