"""A recorded trip (Safety Pilot BSMs): read, projected to the network plane, interpolated.

The BSM files (``spmd/`` in the data folder, see its README) hold one row per message at
10 Hz: ``FileId`` (the trip), ``GenTime`` (microseconds since 2004-01-01 UTC),
``Latitude``/``Longitude`` (deg), ``Speed`` (m/s), ``Heading`` (deg, true north,
clockwise). :func:`read_trip` reads one trip (sorted by time, repeated times dropped);
:func:`project_trip` puts it in the network plane with the project's
:class:`~icl_sumo.network.geo.GeoFrame`, so the host's truth and the map agree.
"""

from __future__ import annotations

import functools

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..settings.files import read_table
from ..errors import ConfigError, DataError
from ..network.geo import GeoFrame

#: The columns a BSM file must have.
BSM_COLUMNS = ("FileId", "GenTime", "Latitude", "Longitude", "Speed", "Heading")


@dataclass(frozen=True)
class RecordedTrip:
    """One trip as recorded. Arrays have shape ``[N]``, sorted by time, times distinct.

    ``t_s`` counts from the trip's first message; ``gen_time0_us`` is that message's
    ``GenTime`` (microseconds since 2004-01-01 00:00 UTC).
    """

    trip_id: int
    gen_time0_us: int
    t_s: np.ndarray
    lon_deg: np.ndarray
    lat_deg: np.ndarray
    speed_mps: np.ndarray
    heading_true_deg: np.ndarray  # 0 = true north, clockwise

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])


def read_trip(path: str | Path, trip_id: int, *, setting: str = "host.trajectory") -> RecordedTrip:
    """The trip ``trip_id`` of the BSM CSV at ``path``; a one-line error if the file is
    missing or unreadable, lacks a column, or has no such trip (the message lists its
    trips). ``setting`` names the key the path came from, for the messages."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{setting}: file not found: {path} (give a path relative to the data folder; set "
                        f"ICL_SUMO_DATA to the folder that holds spmd/, default ../shared/data)")
    try:  # every BSM column present and numeric (a cell of text is named with its row)
        table = read_table(path, f"{setting}: the BSM CSV", columns=BSM_COLUMNS, numeric=BSM_COLUMNS,
                           usecols=BSM_COLUMNS)
    except DataError as exc:
        raise DataError(f"{exc} (expected the columns {', '.join(BSM_COLUMNS)} of numbers)") from None
    trips = table[table["FileId"] == trip_id]
    if trips.empty:
        ids = ", ".join(str(int(v)) for v in sorted(table["FileId"].dropna().unique())) or "none"
        raise ConfigError(f"host.trip_id = {trip_id} is not a trip of {path.name}; its trips (FileId) are: {ids}")
    # unusable messages first, so that a damaged duplicate cannot stand in for a good one
    trips = trips.dropna(subset=list(BSM_COLUMNS))
    trips = trips.sort_values("GenTime", kind="stable").drop_duplicates("GenTime", keep="first")
    if len(trips) < 2:
        raise DataError(f"{setting}: trip {trip_id} of {path.name} has fewer than two usable messages")
    gen_us = trips["GenTime"].to_numpy(np.int64)
    return RecordedTrip(
        trip_id=int(trip_id),
        gen_time0_us=int(gen_us[0]),
        t_s=(gen_us - gen_us[0]) / 1e6,
        lon_deg=trips["Longitude"].to_numpy(float),
        lat_deg=trips["Latitude"].to_numpy(float),
        speed_mps=trips["Speed"].to_numpy(float),
        heading_true_deg=trips["Heading"].to_numpy(float) % 360.0,
    )


@dataclass(frozen=True)
class Track:
    """A trip in the network plane. Arrays ``[N]``; ``heading_deg`` is SUMO's angle (0 =
    grid north of the network plane, clockwise)."""

    trip_id: int
    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    speed_mps: np.ndarray
    heading_deg: np.ndarray

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])

    @functools.cached_property
    def _heading_unwrapped_deg(self) -> np.ndarray:
        """``heading_deg`` without its 360-degree jumps (computed once, used at every step)."""
        return np.unwrap(self.heading_deg, period=360.0)

    def at(self, t_s: float) -> tuple[float, float, float, float]:
        """``(x_m, y_m, speed_mps, heading_deg)`` at trip time ``t_s`` (linear between
        messages; the heading along the shorter turn)."""
        x = float(np.interp(t_s, self.t_s, self.x_m))
        y = float(np.interp(t_s, self.t_s, self.y_m))
        v = float(np.interp(t_s, self.t_s, self.speed_mps))
        h = float(np.interp(t_s, self.t_s, self._heading_unwrapped_deg)) % 360.0
        return x, y, v, h

    def window(self, start_s: float, end_s: float = np.inf) -> np.ndarray:
        """bool ``[N]``: the messages with ``start_s <= t_s <= end_s``."""
        return (self.t_s >= start_s) & (self.t_s <= end_s)


def grid_convergence_deg(frame: GeoFrame, lon_deg, lat_deg) -> np.ndarray:
    """Direction of true north in the network plane, degrees clockwise from its grid north
    (``[N]``; about +1.8 deg in Ann Arbor's UTM plane). Taken from the projection of a
    point 1e-4 deg (~11 m) further north through the frame itself (pyproj's
    ``Proj.get_factors`` gives the same number, -1.84 deg in its opposite sign convention,
    but for a bare projection, not for the frame's transformer)."""
    lon = np.asarray(lon_deg, float)
    lat = np.asarray(lat_deg, float)
    x0, y0 = frame.lonlat_to_xy(lon, lat)
    x1, y1 = frame.lonlat_to_xy(lon, lat + 1e-4)
    return np.degrees(np.arctan2(x1 - x0, y1 - y0))


def project_trip(trip: RecordedTrip, frame: GeoFrame) -> Track:
    """The trip in network x/y (the frame's projection) with SUMO-angle headings."""
    x, y = frame.lonlat_to_xy(trip.lon_deg, trip.lat_deg)
    heading = (trip.heading_true_deg + grid_convergence_deg(frame, trip.lon_deg, trip.lat_deg)) % 360.0
    return Track(trip.trip_id, trip.t_s, np.asarray(x, float), np.asarray(y, float), trip.speed_mps, heading)
