"""GPS time: seconds since the GPS epoch, week / time of week, UTC <-> GPS (leap seconds).

GPS time counts SI seconds from 1980-01-06 00:00:00 UTC without leap seconds, so
``GPS = UTC + (leap seconds since 1980)``: 17 s from 2015-07-01, 18 s from 2017-01-01
(IERS Bulletin C; the RINEX headers of the data files say 17 and 18).
Times are plain floats (``t_gps_s``), which keeps microsecond resolution for decades.
"""

from __future__ import annotations

from datetime import datetime, timedelta, timezone

import numpy as np

from ..errors import ConfigError

GPS_EPOCH = datetime(1980, 1, 6, tzinfo=timezone.utc)
SECONDS_PER_WEEK = 604800.0

#: (UTC date from which it applies, GPS - UTC in seconds), IERS Bulletin C.
LEAP_SECONDS = (
    (datetime(1981, 7, 1, tzinfo=timezone.utc), 1),
    (datetime(1982, 7, 1, tzinfo=timezone.utc), 2),
    (datetime(1983, 7, 1, tzinfo=timezone.utc), 3),
    (datetime(1985, 7, 1, tzinfo=timezone.utc), 4),
    (datetime(1988, 1, 1, tzinfo=timezone.utc), 5),
    (datetime(1990, 1, 1, tzinfo=timezone.utc), 6),
    (datetime(1991, 1, 1, tzinfo=timezone.utc), 7),
    (datetime(1992, 7, 1, tzinfo=timezone.utc), 8),
    (datetime(1993, 7, 1, tzinfo=timezone.utc), 9),
    (datetime(1994, 7, 1, tzinfo=timezone.utc), 10),
    (datetime(1996, 1, 1, tzinfo=timezone.utc), 11),
    (datetime(1997, 7, 1, tzinfo=timezone.utc), 12),
    (datetime(1999, 1, 1, tzinfo=timezone.utc), 13),
    (datetime(2006, 1, 1, tzinfo=timezone.utc), 14),
    (datetime(2009, 1, 1, tzinfo=timezone.utc), 15),
    (datetime(2012, 7, 1, tzinfo=timezone.utc), 16),
    (datetime(2015, 7, 1, tzinfo=timezone.utc), 17),
    (datetime(2017, 1, 1, tzinfo=timezone.utc), 18),
)


def parse_utc(text: str, *, key: str = "gnss.start_utc") -> datetime:
    """Parse an ISO-8601 time (``2015-10-07T11:30:00Z`` or with an offset ``-04:00``).

    A time without an offset is taken as UTC. Bad text -> :class:`ConfigError` naming ``key``.
    """
    s = str(text).strip()
    if s.endswith(("Z", "z")):
        s = s[:-1] + "+00:00"
    try:
        dt = datetime.fromisoformat(s)
    except ValueError:
        raise ConfigError(
            f"{key} = {text!r} is not an ISO time (use e.g. '2015-10-07T11:30:00Z' or '2015-10-07T07:30:00-04:00')"
        ) from None
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=timezone.utc)
    return dt.astimezone(timezone.utc)


def leap_seconds(utc: datetime) -> int:
    """GPS - UTC [s] at the given UTC time (0 before 1981-07-01)."""
    if utc.tzinfo is None:
        utc = utc.replace(tzinfo=timezone.utc)
    n = 0
    for since, value in LEAP_SECONDS:
        if utc >= since:
            n = value
    return n


def utc_to_gps_s(utc: datetime | str) -> float:
    """UTC (datetime or ISO text) -> GPS seconds since the GPS epoch."""
    if isinstance(utc, str):
        utc = parse_utc(utc)
    if utc.tzinfo is None:
        utc = utc.replace(tzinfo=timezone.utc)
    return (utc - GPS_EPOCH).total_seconds() + leap_seconds(utc)


def gps_s_to_utc(t_gps_s: float) -> datetime:
    """GPS seconds -> UTC datetime (leap second of the resulting date)."""
    approx = GPS_EPOCH + timedelta(seconds=float(t_gps_s))
    utc = approx - timedelta(seconds=leap_seconds(approx))
    # at a leap-second boundary the first guess can be one table entry off
    return approx - timedelta(seconds=leap_seconds(utc))


def gps_datetime_to_s(gps_time) -> np.ndarray:
    """GPS-time calendar stamps (``numpy.datetime64``, as RINEX nav epochs) -> GPS seconds."""
    t = np.asarray(gps_time, dtype="datetime64[ns]")
    return (t - np.datetime64("1980-01-06T00:00:00", "ns")).astype("int64") / 1e9


def gps_s_to_datetime64(t_gps_s) -> np.ndarray:
    """GPS seconds -> GPS-time calendar stamps ``datetime64[ms]`` (no leap seconds)."""
    ms = np.round(np.asarray(t_gps_s, float) * 1e3).astype("int64")
    return np.datetime64("1980-01-06T00:00:00", "ms") + ms.astype("timedelta64[ms]")


def week_tow(t_gps_s) -> tuple[np.ndarray, np.ndarray]:
    """GPS seconds -> (full GPS week, time of week [s])."""
    t = np.asarray(t_gps_s, float)
    week = np.floor(t / SECONDS_PER_WEEK)
    return week.astype(np.int64), t - week * SECONDS_PER_WEEK


def from_week_tow(week, tow_s) -> np.ndarray:
    """(full GPS week, time of week [s]) -> GPS seconds."""
    return np.asarray(week, float) * SECONDS_PER_WEEK + np.asarray(tow_s, float)
