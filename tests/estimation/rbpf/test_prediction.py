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
    cfg = estimation_config(bias_tau_s=10.0, random_walk_sigma_mps=0.0)
    before = st.bias_m.copy()
    predict(st, 2.0, cfg, rng)
    predict(st, -1.0, cfg, rng)  # a negative dt is no time
    np.testing.assert_allclose(st.bias_m, before * np.exp(-0.2))
    assert st.t_s == 2.0 and st.dt_s == 0.0
    noisy = predict_bias(before, 4.0, estimation_config(bias_tau_s=0.0, random_walk_sigma_mps=0.5),
                         np.random.default_rng(1))
    assert np.std(noisy - before) == pytest.approx(1.0, rel=0.3)  # sigma sqrt(dt)

