"""The fast filter's stage ``icl_sumo.estimation.rbpf.resampling``: systematic resampling of many
filters at once and the resampling stage of a bank. Small hand-made arrays, no lane map (split
from tests/estimation/test_rbpf_stages.py)."""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from icl_sumo.experiment.synthetic import small_bank_state, small_pair_states
from icl_sumo.estimation.rbpf import RESAMPLERS, PairStore, draw_ancestors, normalise_log_weights, resample_filters, systematic_draws, systematic_indices
from icl_sumo.estimation.rbpf.resampling import effective_sample_size, systematic_resample


_state = small_bank_state


_pair_states = small_pair_states


def test_systematic_draws_equal_the_one_filter_draws_row_by_row():
    rng = np.random.default_rng(2)
    lw = normalise_log_weights(rng.normal(0, 2, (5, 30)))
    np.testing.assert_allclose(logsumexp(lw, axis=1), 0.0, atol=1e-12)  # weights sum to 1
    n = np.array([3, 0, 30, 1, 7])
    u = rng.random(5)
    flat = systematic_draws(lw, n, u)
    assert flat.size == n.sum()
    for f, part in enumerate(np.split(flat, np.cumsum(n)[:-1])):
        np.testing.assert_array_equal(part, systematic_indices(lw[f], n[f], u[f]))
    assert "systematic" in RESAMPLERS
    a = draw_ancestors(lw, np.random.default_rng(3))
    np.testing.assert_array_equal(a, RESAMPLERS["systematic"](lw, np.random.default_rng(3).random(5)))
    assert (np.diff(a, axis=1) >= 0).all() and a.min() >= 0 and a.max() < 30


def test_resampling_only_the_degenerate_filters_keeps_counts_and_moves_the_stored_states():
    st, rng = _state(n_filters=3, p=8)
    lw = np.zeros((3, 8))
    lw[1, 2] = 50.0  # filter 1: all weight on particle 2
    st.log_w = normalise_log_weights(lw)
    bias = st.bias_m.copy()
    store = PairStore(8)
    store.rows = np.array([1, 0, 1])
    store.states = _pair_states([10, 11, 12], 8)
    mu0 = store.states.mu.copy()
    mask = resample_filters(st, store, 0.5, rng)
    assert mask.tolist() == [False, True, False]
    assert st.bias_m.shape == bias.shape  # particle counts kept
    assert np.array_equal(st.bias_m[1], np.repeat(bias[1, 2][None], 8, axis=0))
    assert np.array_equal(st.bias_m[[0, 2]], bias[[0, 2]])
    np.testing.assert_allclose(np.exp(st.log_w).sum(axis=1), 1.0)
    assert np.allclose(st.log_w[1], -np.log(8))
    assert np.array_equal(store.states.mu[0], np.repeat(mu0[0, 2][None], 8, axis=0))  # filter 1's pairs follow
    assert np.array_equal(store.states.mu[2], np.repeat(mu0[2, 2][None], 8, axis=0))
    assert np.array_equal(store.states.mu[1], mu0[1])  # filter 0's pair untouched



def test_normalised_weights_sum_to_one_and_ess_spans_one_to_p():
    log_w = normalise_log_weights(np.array([[0.0, 0.0, 0.0, 0.0], [0.0, -np.inf, -np.inf, -np.inf],
                                            [700.0, 701.0, 699.0, 700.5]]))  # no overflow at large logs
    np.testing.assert_allclose(np.exp(log_w).sum(axis=1), 1.0)
    ess = effective_sample_size(log_w)
    np.testing.assert_allclose(ess[:2], [4.0, 1.0])
    assert 1.0 < ess[2] < 4.0


def test_systematic_resampling_keeps_each_particle_in_proportion_to_its_weight():
    rng = np.random.default_rng(5)
    w = np.array([0.5, 0.25, 0.125, 0.125, 0.0])
    log_w = np.log(np.where(w > 0, w, 1e-300))[None].repeat(2000, axis=0)
    idx = systematic_resample(normalise_log_weights(log_w), rng.random(2000))
    assert idx.shape == (2000, 5) and np.all(np.diff(idx, axis=1) >= 0)  # sorted per row
    counts = np.stack([(idx == k).sum(axis=1) for k in range(5)], axis=1)
    # systematic: each count is floor or ceil of P w, and the mean is P w (unbiased)
    assert np.all(np.abs(counts - 5 * w) < 1.0) and counts[:, 4].max() == 0
    np.testing.assert_allclose(counts.mean(axis=0), 5 * w, atol=0.05)
    # seeded: the same uniforms give the same ancestors
    a = draw_ancestors(log_w[:3], np.random.default_rng(9))
    np.testing.assert_array_equal(a, draw_ancestors(log_w[:3], np.random.default_rng(9)))
    assert set(RESAMPLERS) == {"systematic"}
