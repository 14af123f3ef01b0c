"""The constant-velocity motion model of the vehicle filter ``X = [x, vx, y, vy, b, bdot]``."""

from __future__ import annotations

import numpy as np
import pytest

from icl_sumo.gnss.clock import clock_process_noise
from icl_sumo.gnss.config import ReceiverConfig
from icl_sumo.gnss.motion import ConstantVelocity
from icl_sumo.gnss.solution import IB, IBD, IVX, IVY, IX, IY

MODEL = ConstantVelocity(accel_psd_m2_s3=2.5, clock_h0=2e-19, clock_h_2=2e-20)


def test_transition_moves_position_by_velocity_and_bias_by_drift():
    x = np.zeros(6)
    x[[IX, IVX, IY, IVY, IB, IBD]] = [10.0, 3.0, -5.0, -1.0, 100.0, 0.5]
    moved = MODEL.transition(2.0) @ x
    assert moved[[IX, IY, IB]].tolist() == [16.0, -7.0, 101.0]
    assert moved[[IVX, IVY, IBD]].tolist() == [3.0, -1.0, 0.5]
    assert MODEL.transition(np.array([0.1, 0.2, 0.3])).shape == (3, 6, 6)
    np.testing.assert_array_equal(MODEL.transition(0.0), np.eye(6))


def test_transition_and_noise_compose_over_consecutive_steps():
    dt1, dt2 = 0.4, 1.1
    a1, a2, a12 = MODEL.transition(np.array([dt1, dt2, dt1 + dt2]))
    np.testing.assert_allclose(a2 @ a1, a12)
    q1, q2, q12 = MODEL.noise(np.array([dt1, dt2, dt1 + dt2]))
    np.testing.assert_allclose(a2 @ q1 @ a2.T + q2, q12, rtol=1e-12, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(q12) > 0)


def test_noise_blocks_are_the_acceleration_psd_and_the_clock_model():
    q = MODEL.noise(0.5)
    axis = 2.5 * np.array([[0.5**3 / 3, 0.5**2 / 2], [0.5**2 / 2, 0.5]])
    np.testing.assert_allclose(q[np.ix_([IX, IVX], [IX, IVX])], axis)
    np.testing.assert_allclose(q[np.ix_([IY, IVY], [IY, IVY])], axis)
    np.testing.assert_allclose(q[np.ix_([IB, IBD], [IB, IBD])], clock_process_noise(0.5, 2e-19, 2e-20))
    assert q[IX, IY] == 0.0 and q[IX, IB] == 0.0  # axes and clock independent


def test_from_config_takes_the_receivers_settings():
    cfg = ReceiverConfig()
    model = ConstantVelocity.from_config(cfg)
    assert (model.accel_psd_m2_s3, model.clock_h0, model.clock_h_2) == (cfg.accel_psd_m2_s3, cfg.clock_h0,
                                                                          cfg.clock_h_2)
    with pytest.raises(Exception):
        model.accel_psd_m2_s3 = 3.0  # frozen
