"""Which broadcast record a receiver uses: the latest transmitted inside its fit interval;
an unhealthy record in use drops the satellite; a record whose orbit disagrees grossly
with its neighbours is never used (brdc2800.15n, PRN 10)."""

from __future__ import annotations

import numpy as np
import pytest

from icl_sumo.gnss.ephemeris import Ephemeris
from icl_sumo.gnss.time import utc_to_gps_s
from icl_sumo.settings import data_file


@pytest.fixture(scope="module")
def eph():
    return Ephemeris.from_rinex(data_file("gnss/brdc2800.15n"))


def test_prn10_unhealthy_all_day_and_its_stray_record_flagged(eph):
    # PRN 10 is unhealthy (63) in every record but one at 09:59:44 whose eccentricity is
    # 0.0004 against 0.0101: that record is an outlier, and the satellite is never used
    (stray,) = np.flatnonzero((eph.prn == 10) & eph.healthy)
    assert eph.flagged[stray] and np.count_nonzero(eph.flagged) == 1
    assert eph.flag_distance_m[stray] > 1e6
    assert eph.flag_notes() == [
        "brdc2800.15n: PRN 10 record of 2015-10-07T09:59:27Z disagrees with its neighbours by 22980 km; not used"]
    lo, hi = eph.covered_interval()
    for t in np.arange(lo, hi, 300.0):
        assert 10 not in eph.prn[eph.select(t)]


def test_the_record_in_use_is_the_latest_transmitted_in_its_fit_interval(eph):
    t = utc_to_gps_s("2015-10-07T12:20:00Z")
    idx = eph.select(t)
    assert np.all(eph.trans_gps_s[idx] <= t) and np.all(np.abs(t - eph.ref_gps_s[idx]) <= eph.half_fit_s[idx])
    for i in idx:  # no other usable record of the satellite was transmitted later
        same = (eph.prn == eph.prn[i]) & ~eph.flagged & (eph.trans_gps_s <= t) & (np.abs(t - eph.ref_gps_s) <= 7200)
        assert eph.trans_gps_s[i] == eph.trans_gps_s[same].max()
    # at 12:20 most satellites already broadcast the set for 14:00 (transmitted from ~12:00)
    assert np.count_nonzero(eph.ref_gps_s[idx] > t) > len(idx) // 2


def test_an_unhealthy_record_in_use_drops_the_satellite(eph):
    t = utc_to_gps_s("2015-10-07T12:20:00Z")
    idx = eph.select(t)
    prn = int(eph.prn[idx[0]])
    eph2 = Ephemeris.__new__(Ephemeris)  # a copy whose record in use for that satellite is unhealthy
    eph2.__dict__.update(eph.__dict__)
    eph2.healthy = eph.healthy.copy()
    eph2.healthy[idx[0]] = False
    # an older healthy record of that satellite still covers t, but the receiver uses the new one
    older = (eph.prn == prn) & eph.healthy & (np.abs(t - eph.ref_gps_s) <= 7200) & (eph.trans_gps_s < eph.trans_gps_s[idx[0]])
    assert older.any()
    assert prn not in eph2.prn[eph2.select(t)]
