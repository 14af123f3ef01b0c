"""The fast filter's stage ``icl_sumo.estimation.rbpf.prediction``: the prediction of the common
errors (Gauss-Markov decay) and the bank's clock. Small hand-made arrays, no lane map (split
from tests/estimation/test_rbpf_stages.py)."""

from __future__ import annotations

import numpy as np
import pytest


from icl_sumo.estimation.rbpf.prediction import predict, predict_bias
from icl_sumo.experiment.synthetic import estimation_config, small_bank_state


_state = small_bank_state


def test_prediction_decays_the_common_errors_and_advances_the_clock():
    st, rng = _state()
    cfg = estimation_config(dynamics="random_walk", bias_tau_s=10.0, random_walk_sigma_mps=0.0)
    before = st.bias_m.copy()
    predict(st, 2.0, cfg, rng)
    predict(st, -1.0, cfg, rng)  # a negative dt is no time
    np.testing.assert_allclose(st.bias_m, before * np.exp(-0.2))
    assert st.t_s == 2.0 and st.dt_s == 0.0
    noisy = predict_bias(before, 4.0, estimation_config(dynamics="random_walk", bias_tau_s=0.0, random_walk_sigma_mps=0.5),
                         np.random.default_rng(1))
    assert np.std(noisy - before) == pytest.approx(1.0, rel=0.3)  # sigma sqrt(dt)



def test_the_gauss_markov_prediction_keeps_each_satellite_at_its_budget_width():
    """Particles drawn from each satellite's budget (1, 2, 4 m) and predicted for 20 min at
    2 Hz with that budget's Gauss-Markov process (tau 300 s, 1,800 s, 1e5 s) keep their
    width (the exact discretisation is stationary); the paper's random walk spreads them
    by sigma sqrt(t) (0.1 m/sqrt(s): +3.5 m over 20 min), the Gauss-Markov step relaxes a
    column towards 0 with its own time constant."""
    rng = np.random.default_rng(4)
    sig, tau = np.array([1.0, 2.0, 4.0]), np.array([300.0, 1800.0, 1e5])
    c = sig * rng.standard_normal((4000, 3))
    gm, rw = c.copy(), c.copy()
    cfg_gm, cfg_rw = estimation_config(), estimation_config(dynamics="random_walk")
    for _ in range(2400):
        gm = predict_bias(gm, 0.5, cfg_gm, rng, sig, tau)
        rw = predict_bias(rw, 0.5, cfg_rw, rng, sig, tau)
    np.testing.assert_allclose(gm.std(axis=0), sig, rtol=0.05)
    assert np.all(rw.std(axis=0) > np.sqrt(sig**2 + 0.1**2 * 1200.0) * 0.95)
    one = predict_bias(np.full((1, 3), 3.0), 300.0, cfg_gm, np.random.default_rng(0), np.zeros(3), tau)
    np.testing.assert_allclose(one[0], 3.0 * np.exp(-300.0 / tau))  # the mean relaxes, no noise at sigma 0
