"""GPS time: UTC <-> GPS seconds with leap seconds, week / time of week, calendar stamps."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone

import numpy as np
import pytest

from icl_sumo.errors import ConfigError
from icl_sumo.gnss.time import (
    SECONDS_PER_WEEK,
    from_week_tow,
    gps_datetime_to_s,
    gps_s_to_datetime64,
    gps_s_to_utc,
    leap_seconds,
    parse_utc,
    utc_to_gps_s,
    week_tow,
)

UTC = timezone.utc


def test_the_data_days_week_and_time_of_week():
    # 2015-10-07 (day 280, brdc2800.15n) is a Wednesday of GPS week 1865; GPS - UTC = 17 s then
    week, tow = week_tow(utc_to_gps_s("2015-10-07T11:30:00Z"))
    assert int(week) == 1865 and float(tow) == 3 * 86400 + 11.5 * 3600 + 17
    assert float(from_week_tow(week, tow)) == utc_to_gps_s("2015-10-07T11:30:00Z")
    assert utc_to_gps_s("1980-01-06T00:00:00Z") == 0.0


def test_leap_seconds_step_at_the_bulletin_dates():
    assert leap_seconds(datetime(1981, 6, 30, 23, 59, 59, tzinfo=UTC)) == 0
    assert leap_seconds(datetime(2015, 6, 30, 23, 59, 59, tzinfo=UTC)) == 16
    assert leap_seconds(datetime(2015, 7, 1, tzinfo=UTC)) == 17
    assert leap_seconds(datetime(2016, 12, 31, 23, 59, 59, tzinfo=UTC)) == 17
    assert leap_seconds(datetime(2017, 1, 1)) == 18  # naive = UTC
    # across the 2017 leap second one UTC second is two GPS seconds
    before = utc_to_gps_s(datetime(2016, 12, 31, 23, 59, 59, tzinfo=UTC))
    assert utc_to_gps_s(datetime(2017, 1, 1, tzinfo=UTC)) - before == 2.0


@pytest.mark.parametrize("utc", ["2015-10-07T11:30:00.250Z", "2016-12-31T23:59:58Z", "2017-01-01T00:00:00Z",
                                 "2019-06-01T12:00:00Z", "1985-07-01T00:00:00Z"])
def test_utc_gps_round_trip(utc):
    dt = parse_utc(utc)
    assert gps_s_to_utc(utc_to_gps_s(dt)) == dt


def test_parse_utc_offsets_naive_and_bad_text():
    assert parse_utc("2015-10-07T07:30:00-04:00") == datetime(2015, 10, 7, 11, 30, tzinfo=UTC)
    assert parse_utc(" 2015-10-07T11:30:00 ") == datetime(2015, 10, 7, 11, 30, tzinfo=UTC)  # no offset: UTC
    assert parse_utc("2015-10-07T11:30:00z").tzinfo == UTC
    with pytest.raises(ConfigError, match=r"gnss.start_utc = 'yesterday' is not an ISO time \(use e.g.") as e:
        parse_utc("yesterday")
    assert "\n" not in str(e.value)
    with pytest.raises(ConfigError, match=r"^host.start = '2015-13-01'"):
        parse_utc("2015-13-01", key="host.start")


def test_week_tow_of_arrays_and_calendar_stamps():
    t = np.array([0.0, SECONDS_PER_WEEK - 0.5, SECONDS_PER_WEEK, 1865 * SECONDS_PER_WEEK + 12.25])
    week, tow = week_tow(t)
    assert week.tolist() == [0, 0, 1, 1865] and tow.tolist() == [0.0, SECONDS_PER_WEEK - 0.5, 0.0, 12.25]
    np.testing.assert_array_equal(from_week_tow(week, tow), t)
    stamps = gps_s_to_datetime64(t)  # GPS calendar, no leap seconds
    assert str(stamps[1]) == "1980-01-12T23:59:59.500"
    np.testing.assert_allclose(gps_datetime_to_s(stamps), t, atol=1e-3)
    # a RINEX epoch in GPS time is the UTC time plus the leap seconds
    utc = datetime(2015, 10, 7, 12, 0, tzinfo=UTC)
    gps_stamp = np.datetime64((utc + timedelta(seconds=17)).replace(tzinfo=None), "ns")
    assert float(gps_datetime_to_s(gps_stamp)) == utc_to_gps_s(utc)


# moved from test_simulator.py
def test_gps_time():
    assert leap_seconds(datetime(2015, 10, 7, tzinfo=timezone.utc)) == 17
    assert leap_seconds(datetime(2017, 1, 1, tzinfo=timezone.utc)) == 18
    t = utc_to_gps_s("2015-10-07T07:30:00-04:00")
    assert t == utc_to_gps_s("2015-10-07T11:30:00Z")
    week, tow = week_tow(t)
    assert week == 1865 and tow == 3 * 86400 + 11.5 * 3600 + 17
    assert gps_s_to_utc(t) == parse_utc("2015-10-07T11:30:00Z")
    with pytest.raises(ConfigError, match="gnss.start_utc"):
        parse_utc("yesterday")
