"""The two-state receiver clock model (bias, drift) from Allan-variance parameters."""

from __future__ import annotations

import numpy as np
import pytest

from icl_sumo.constants import C_MPS
from icl_sumo.gnss.clock import clock_process_noise, clock_psd

H0_S, H_2 = 2e-19, 2e-20  # a typical TCXO (Brown & Hwang, Table 9.2)


def _transition(dt_s):
    return np.array([[1.0, dt_s], [0.0, 1.0]])


def test_psd_of_a_tcxo():
    sb, sd = clock_psd(H0_S, H_2)
    assert sb == pytest.approx(C_MPS**2 * 1e-19) and sb == pytest.approx(0.008988, rel=1e-3)
    assert sd == pytest.approx(C_MPS**2 * 4e-20 * np.pi**2) and sd == pytest.approx(0.03548, rel=1e-3)


def test_process_noise_composes_over_consecutive_intervals():
    # the covariance of (bias, drift) over dt1 + dt2 is that over dt1 carried by F(dt2) plus that over dt2
    dt1, dt2 = 0.3, 1.7
    q1, q2, q12 = clock_process_noise(np.array([dt1, dt2, dt1 + dt2]), H0_S, H_2)
    f = _transition(dt2)
    np.testing.assert_allclose(f @ q1 @ f.T + q2, q12, rtol=1e-12)
    assert np.all(np.linalg.eigvalsh(q12) > 0) and np.allclose(q12, q12.T)


def test_process_noise_matches_a_simulated_clock():
    # Euler steps of b' = d + w_b, d' = w_d over 1 s: the sample covariance of (b, d)
    rng = np.random.default_rng(11)
    sb, sd = clock_psd(H0_S, H_2)
    n, steps, h = 40_000, 100, 0.01
    b = np.zeros(n)
    d = np.zeros(n)
    for _ in range(steps):
        b += d * h + rng.normal(0.0, np.sqrt(sb * h), n)
        d += rng.normal(0.0, np.sqrt(sd * h), n)
    np.testing.assert_allclose(np.cov(np.stack([b, d])), clock_process_noise(1.0, H0_S, H_2), rtol=0.05)


def test_shape_follows_dt_and_zero_interval_has_no_noise():
    assert clock_process_noise(np.ones((3, 4)), H0_S, H_2).shape == (3, 4, 2, 2)
    assert np.all(clock_process_noise(0.0, H0_S, H_2) == 0.0)


# moved from test_receiver.py
def test_clock_process_noise_matches_the_allan_model():
    """S_b = c^2 h0 / 2, S_d = 2 pi^2 c^2 h_-2: a TCXO's 1 s bias variance is ~0.009 m^2."""
    c = 299792458.0
    q = clock_process_noise(np.array([1.0, 2.0]), 2e-19, 2e-20)
    sb, sd = c**2 * 2e-19 / 2, c**2 * 2 * np.pi**2 * 2e-20
    assert q.shape == (2, 2, 2)
    assert np.isclose(q[0, 0, 0], sb + sd / 3) and np.isclose(q[1, 1, 1], 2 * sd)
    assert np.allclose(q[..., 0, 1], q[..., 1, 0])
