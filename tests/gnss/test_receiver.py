"""The receiver bank (EKF / WLS per vehicle, vehicles coming and going) on synthetic satellite geometry
(the fixes and filter steps themselves: test_solution.py)."""

import numpy as np
import pytest

from icl_sumo.gnss.config import ReceiverConfig
from icl_sumo.gnss.receiver import ReceiverBank
from icl_sumo.experiment.synthetic import SKY_XY_M, sky_satellites, true_pseudoranges
from icl_sumo.network.geo import GeoFrame

FRAME = GeoFrame.ann_arbor()
CENTRE_XY = np.array(SKY_XY_M)
SATS = sky_satellites(FRAME)


def true_pr(xy, clock_m, sats=SATS):
    return true_pseudoranges(xy, clock_m, sats, FRAME)


def test_kf_beats_wls_for_constant_velocity():
    rng = np.random.default_rng(7)
    dt, n_steps = 0.1, 600
    vel = np.array([12.0, -5.0])
    xy0 = CENTRE_XY.copy()
    bank_e = ReceiverBank(FRAME, ReceiverConfig(kind="ekf"))
    bank_w = ReceiverBank(FRAME, ReceiverConfig(kind="wls"))
    err_e, err_w = [], []
    sig = np.full((1, 8), 3.0)
    for k in range(n_steps):
        t = k * dt
        xy = (xy0 + vel * t)[None]
        clk = np.array([300.0 + 50.0 * t])
        pr = true_pr(xy, clk) + rng.normal(0, 3.0, (1, 8))
        fe = bank_e.step(t, ["veh0"], pr, SATS, None, sig)
        fw = bank_w.step(t, ["veh0"], pr, SATS, None, sig)
        if k > 100:
            err_e.append(np.linalg.norm(fe.xy_m[0] - xy[0]))
            err_w.append(np.linalg.norm(fw.xy_m[0] - xy[0]))
    rms_e, rms_w = np.sqrt(np.mean(np.square(err_e))), np.sqrt(np.mean(np.square(err_w)))
    assert rms_e < 0.5 * rms_w, (rms_e, rms_w)
    assert np.allclose(fe.vel_mps[0], vel, atol=1.0)


def test_bank_adds_and_drops_vehicles():
    bank = ReceiverBank(FRAME)
    xy = np.array([[5000.0, 4000.0], [5100.0, 4000.0]])
    f = bank.step(0.0, ["a", "b"], true_pr(xy, np.zeros(2)), SATS)
    assert len(bank) == 2 and np.abs(f.xy_m - xy).max() < 1e-3
    assert f.bias_to_xy.shape == (2, 2, 8) and np.all(np.isfinite(f.hdop))
    f = bank.step(0.1, ["b", "c"], true_pr(xy[::-1], np.zeros(2)), SATS)
    assert len(bank) == 2 and set(bank._index) == {"b", "c"}
    assert np.abs(f.xy_m - xy[::-1]).max() < 1e-2


def test_bad_kind_is_config_error():
    from icl_sumo.errors import ConfigError

    with pytest.raises(ConfigError, match="ekf"):
        ReceiverBank(FRAME, ReceiverConfig(kind="magic"))
