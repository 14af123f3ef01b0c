"""The fast filter's stage ``icl_sumo.estimation.rbpf.recovery``: recovery: redrawing the lowest
weights when the fit stays low. Small hand-made arrays, no lane map (split from
tests/estimation/test_rbpf_stages.py)."""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from icl_sumo.estimation.rbpf import PairStore, Recovery, normalise_log_weights
from icl_sumo.estimation.config import RecoveryConfig
from icl_sumo.experiment.synthetic import estimation_config, small_bank_state, small_fix_input


_state = small_bank_state


_fix = small_fix_input


def test_recovery_redraws_the_lowest_weights_by_the_ambiguous_share():
    cfg = estimation_config(recovery=RecoveryConfig(fraction=0.5, burst_fraction=0.25, trigger=1e-3, updates=2,
                                                     sigma_m=3.0))
    p = 20
    st, rng = _state(n_filters=2, p=p)
    st.log_w = normalise_log_weights(np.tile(np.arange(p, dtype=float), (2, 1)))
    bias = st.bias_m.copy()
    fix = _fix(v=3)
    pf, pv = np.array([0, 0, 0, 0]), np.array([0, 1, 2, 0])
    rec = Recovery(cfg)
    fit = np.array([0.0, np.nan])  # a good fit: no burst
    burst = rec.inject(st, PairStore(p), pf, pv, fix, fit, np.array([True, True, False, False]), rng)
    assert not burst.any() and rec.bursts == 0
    m = round(0.5 * 0.5 * p)  # half the members ambiguous
    changed = np.flatnonzero((st.bias_m[0] != bias[0]).any(axis=1))
    assert changed.tolist() == list(range(m))  # the lowest weights
    assert np.array_equal(st.bias_m[1], bias[1])  # no members: untouched
    np.testing.assert_allclose(logsumexp(st.log_w, axis=1), 0.0, atol=1e-12)


def test_recovery_bursts_after_the_fit_stays_low_and_counts_them():
    cfg = estimation_config(recovery=RecoveryConfig(fraction=0.0, burst_fraction=0.25, trigger=0.5, updates=2))
    p = 16
    st, rng = _state(n_filters=2, p=p)
    fix = _fix(v=2)
    pf, pv = np.array([0, 1]), np.array([0, 1])
    rec = Recovery(cfg)
    low = np.array([np.log(0.1), 0.0])  # filter 0 fits no lane
    amb = np.zeros(2, bool)
    assert not rec.inject(st, PairStore(p), pf, pv, fix, low, amb, rng).any()
    bias = st.bias_m.copy()
    burst = rec.inject(st, PairStore(p), pf, pv, fix, low, amb, rng)
    assert burst.tolist() == [True, False] and rec.bursts == 1 and rec.low_fit.tolist() == [0, 0]
    assert int((st.bias_m[0] != bias[0]).any(axis=1).sum()) == round(0.25 * p)
    assert np.array_equal(st.bias_m[1], bias[1])
    assert Recovery.wanted(cfg) and not Recovery.wanted(estimation_config(recovery=RecoveryConfig(fraction=0.0, burst_fraction=0.0)))
