"""GNSS error models and the simulator (GPS time: test_time.py; orbits: test_ephemeris.py)."""

import numpy as np
import pytest

from icl_sumo.errors import DataError
from icl_sumo.gnss.config import GnssConfig
from icl_sumo.gnss.ephemeris import Ephemeris
from icl_sumo.gnss.config import ReceiverConfig
from icl_sumo.gnss.receiver import ReceiverBank
from icl_sumo.gnss.solution import wls_fix
from icl_sumo.gnss.simulator import GnssSimulator
from icl_sumo.network.geo import GeoFrame
from icl_sumo.settings import data_file

FRAME = GeoFrame.ann_arbor()


@pytest.fixture(scope="module")
def eph():
    return Ephemeris.from_rinex(data_file("gnss/brdc2800.15n"))


def sim(eph, seed=1, **kw):
    return GnssSimulator(GnssConfig(**kw), FRAME, np.random.SeedSequence(seed), ephemeris=eph)


# -- the ephemeris seen by the simulator (the orbits themselves: test_ephemeris.py) ------------------
def test_uncovered_time_is_data_error(eph):
    with pytest.raises(DataError, match=r"covers 2015-10-06T22:00:01Z .. 2015-10-08T01:59:01Z.*gnss.start_utc"):
        sim(eph, start_utc="2016-01-01T00:00:00Z")


# -- simulator + receivers ---------------------------------------------------------------------
def test_zero_noise_fixes_reproduce_truth(eph):
    s = sim(eph, zero_noise=True)
    bank = ReceiverBank(FRAME, ReceiverConfig(kind="ekf"))
    ids = ["v0", "v1", "v2"]
    x0 = s.ref_xy_m + np.array([[0, 0], [800, -300], [-2000, 1500.0]])
    vel = np.array([[10.0, 0], [0, -8.0], [5, 5.0]])
    for k in range(50):
        t = 0.1 * k
        xy = x0 + vel * t
        ep = s.epoch(t, ids, xy[:, 0], xy[:, 1])
        fw = wls_fix(ep.observed.pr_m, ep.observed.sat_ecef_m, FRAME, sigma_m=ep.observed.sigma_m, valid=ep.observed.valid)
        # the EKF told the truth is noise-free (1 mm sigma) must track it exactly
        fe = bank.step(t, ids, ep.observed.pr_m, ep.observed.sat_ecef_m, ep.observed.valid, 1e-3 * ep.observed.sigma_m)
        assert np.abs(fw.xy_m - xy).max() < 1e-3 and np.abs(fw.clock_m - ep.truth.clock_m).max() < 1e-3
    assert np.abs(fe.xy_m - xy).max() < 1e-3 and np.abs(fe.clock_m - ep.truth.clock_m).max() < 1e-3
    assert np.abs(fe.vel_mps - vel).max() < 1e-2


def test_seeded_reproducibility(eph):
    def run(seed):
        s = sim(eph, seed=seed)
        out = []
        for k in range(5):
            ep = s.epoch(0.1 * k, ["a", "b"], s.ref_xy_m[0] + np.array([0, 10.0]), np.full(2, s.ref_xy_m[1]))
            out.append(ep.observed.pr_m)
        return np.stack(out)

    a, b, c = run(3), run(3), run(4)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


def test_a_vehicles_errors_do_not_depend_on_the_other_vehicles(eph):
    # common random numbers: a vehicle's pseudo-ranges are the same whoever else is in the
    # batch, in whatever order, and whenever others join or leave
    def track(batches):
        s = sim(eph, seed=5)
        out = []
        for k, ids in enumerate(batches):
            x = s.ref_xy_m[0] + 30.0 * np.arange(len(ids))
            x[ids.index("a")] = s.ref_xy_m[0]
            ep = s.epoch(0.1 * k, ids, x, np.full(len(ids), s.ref_xy_m[1]))
            out.append(ep.observed.pr_m[ids.index("a")])
        return np.stack(out)

    alone = track([["a"]] * 6)
    crowd = track([["a", "b"], ["c", "a", "b"], ["a"], ["d", "e", "a"], ["a", "b"], ["f", "a"]])
    assert np.array_equal(alone, crowd)
    # ... while two vehicles at one place still get errors of their own
    s = sim(eph, seed=5)
    ep = s.epoch(0.0, ["a", "b"], np.full(2, s.ref_xy_m[0]), np.full(2, s.ref_xy_m[1]))
    assert np.abs(ep.truth.noncommon_m[0] - ep.truth.noncommon_m[1]).min() > 0


def test_errors_of_nearby_receivers_are_correlated(eph):
    # error of the 60-s mean fix (white noise and most multipath average out), over seeds
    e1, e2 = [], []
    for seed in range(30):
        s = sim(eph, seed=seed)
        x = s.ref_xy_m[0] + np.array([0.0, 500.0])
        y = np.full(2, s.ref_xy_m[1])
        errs = []
        for t in np.arange(0.0, 60.0, 2.0):
            ep = s.epoch(t, ["a", "b"], x, y)
            f = wls_fix(ep.observed.pr_m, ep.observed.sat_ecef_m, FRAME, sigma_m=ep.observed.sigma_m)
            errs.append(f.xy_m - ep.truth.truth_xy_m)
        err = np.mean(errs, axis=0)
        e1.append(err[0])
        e2.append(err[1])
    e1, e2 = np.array(e1), np.array(e2)
    corr = [np.corrcoef(e1[:, k], e2[:, k])[0, 1] for k in range(2)]
    assert min(corr) > 0.7, corr
    # common errors only: the two fixes move together to the centimetre
    s = sim(eph, seed=0, noncommon_scale=0.0)
    ep = s.epoch(0.0, ["a", "b"], s.ref_xy_m[0] + np.array([0.0, 500.0]), np.full(2, s.ref_xy_m[1]))
    f = wls_fix(ep.observed.pr_m, ep.observed.sat_ecef_m, FRAME, sigma_m=ep.observed.sigma_m)
    err = f.xy_m - ep.truth.truth_xy_m
    assert np.linalg.norm(err[0] - err[1]) < 0.02 < np.linalg.norm(err[0])


def test_real_geometry_dop(eph):
    s = sim(eph, zero_noise=True)
    ep = s.epoch(0.0, ["a"], [s.ref_xy_m[0]], [s.ref_xy_m[1]])
    f = wls_fix(ep.observed.pr_m, ep.observed.sat_ecef_m, FRAME)
    assert 6 <= f.n_sats[0] <= 14 and 0.5 < f.hdop[0] < 2.5 and f.vdop[0] > f.hdop[0] * 0.8


def test_rising_and_setting_satellites(eph):
    s = sim(eph)
    sets = [tuple(s.epoch(t, [], [], []).observed.prn) for t in np.arange(0.0, 3600.0, 30.0)]
    k = next(i for i in range(1, len(sets)) if sets[i] != sets[i - 1])
    t_change = 30.0 * k
    bank = ReceiverBank(FRAME, ReceiverConfig(kind="ekf"))
    s = sim(eph, seed=5)
    seen = set()
    errs = []
    for t in np.arange(t_change - 60.0, t_change + 30.0, 1.0):
        ep = s.epoch(t, ["a", "b"], s.ref_xy_m[0] + np.array([0, 300.0]), np.full(2, s.ref_xy_m[1]))
        seen.add(tuple(ep.observed.prn))
        assert np.all(np.isfinite(ep.observed.pr_m)) and ep.observed.pr_m.shape == (2, ep.observed.prn.size)
        fe = bank.step(t, ["a", "b"], ep.observed.pr_m, ep.observed.sat_ecef_m, ep.observed.valid, ep.observed.sigma_m)
        assert np.all(np.isfinite(fe.xy_m))
        errs.append(np.linalg.norm(fe.xy_m - ep.truth.truth_xy_m, axis=1))
    assert len(seen) >= 2
    assert np.max(errs) < 30.0
