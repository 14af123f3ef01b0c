"""Which broadcast record a receiver uses: the latest transmitted inside its fit interval;
an unhealthy record in use drops the satellite; a record whose orbit disagrees grossly
with its neighbours is never used (brdc2800.15n, PRN 10); orbits against published vectors,
consecutive records, the almanac (moved from test_simulator.py)."""

from __future__ import annotations

import numpy as np
import pytest

from icl_sumo.gnss.ephemeris import Almanac, Ephemeris, kepler_positions
from icl_sumo.gnss.time import gps_s_to_utc, utc_to_gps_s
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


# -- satellite positions -------------------------------------------------------------------
def _el(d):
    return {k: np.array([v], float) for k, v in d.items()}


def test_kepler_matches_published_vectors():
    # szymon2024/gps-labs gps_lab02 (IS-GPS-200 example, full precision)
    ex1 = dict(Crs=134.75, DeltaN=4.12374319903e-9, M0=-2.23037324521, Cuc=7.25500285625e-6,
               e=1.61300709005e-2, Cus=8.00378620625e-6, sqrtA=5153.71900558, toe_tow_s=424800.0,
               Cic=7.07805156708e-8, Omega0=-2.84371723002, Cis=2.6635825634e-7, i0=0.967821256634,
               Crc=226.75, omega=-1.2251476939, OmegaDot=-7.73246494535e-9, IDOT=2.60367988229e-10)  # fmt: skip
    p1, _ = kepler_positions(_el(ex1), np.array([30.0]))
    assert np.linalg.norm(p1[0] - [22151566.575334515, 13275548.286060918, 7260529.645377433]) < 1e-3
    # georinex test_keplerian (ASCE appendix example; inputs printed to 9 digits -> ~0.1 m)
    ex2 = dict(toe_tow_s=410400, e=4.27323824e-3, sqrtA=5.15353571e3, Cic=9.8720193e-8, Crc=282.28125,
               Cis=-3.9115548e-8, Crs=-132.71875, Cuc=-6.60121440e-6, Cus=5.31412661e-6, DeltaN=4.3123e-9,
               Omega0=2.29116688, omega=-0.88396725, i0=0.97477102, OmegaDot=-8.025691e-9,
               IDOT=-4.23946e-10, M0=2.24295542)  # fmt: skip
    p2, _ = kepler_positions(_el(ex2), np.array([4.03272930e5 - 410400]))
    assert np.linalg.norm(p2[0] - [-5.67841101e6, -2.49239629e7, 7.05651887e6]) < 1.0


def test_consecutive_records_agree_and_header(eph):
    assert eph.klobuchar_alpha is not None and eph.klobuchar_alpha[0] == pytest.approx(1.490e-8)
    diffs = []
    for p in np.unique(eph.prn):
        idx = np.flatnonzero((eph.prn == p) & eph.healthy)
        idx = idx[np.argsort(eph.ref_gps_s[idx])]
        for a, b in zip(idx[:-1], idx[1:]):
            dt = eph.ref_gps_s[b] - eph.ref_gps_s[a]
            if 0 < dt <= 7300:
                tm = np.array([eph.ref_gps_s[a] + dt / 2])
                pa, ca, _ = eph._states_at(np.array([a]), tm)
                pb, cb, _ = eph._states_at(np.array([b]), tm)
                diffs.append((np.linalg.norm(pa - pb), abs(ca[0] - cb[0]) * 299792458.0))
    d = np.array(diffs)
    assert len(d) > 300 and d[:, 0].max() < 10.0 and np.median(d[:, 0]) < 1.0 and d[:, 1].max() < 5.0


def test_almanac_reads_and_orbits_are_gps_like():
    alm = Almanac.from_yuma(data_file("gnss/yuma_20160331.alm"))
    assert len(np.unique(alm.prn)) == 31
    st = alm.sat_states(float(np.median(alm.ref_gps_s)))
    r = np.linalg.norm(st.ecef_m, axis=1)
    assert np.all((r > 25.9e6) & (r < 27.2e6))
    assert gps_s_to_utc(alm.ref_gps_s[0]).year == 2016
