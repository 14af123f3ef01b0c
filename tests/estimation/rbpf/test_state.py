"""The fast filter's stage ``icl_sumo.estimation.rbpf.state``: the bank's particle sets: satellite
columns keyed by PRN, filters by key, prior draws. Small hand-made arrays, no lane map (split
from tests/estimation/test_rbpf_stages.py)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import logsumexp

from icl_sumo.experiment.synthetic import small_bank_state
from icl_sumo.errors import IclError
from icl_sumo.estimation.rbpf import aligned_columns, normalise_log_weights, prior_draws
from icl_sumo.estimation.rbpf.state import prior_sigmas


_state = small_bank_state


def test_state_columns_follow_their_satellites_and_new_ones_wait_for_conditioning():
    st, rng = _state()
    before = st.bias_m.copy()
    st.set_satellites([7, 5, 3], np.array([np.nan, 2.0, -1.0]), rng)  # 11 sets, 5 rises
    assert st.prn.tolist() == [7, 5, 3]
    assert np.array_equal(st.bias_m[:, :, 0], before[:, :, 1]) and np.array_equal(st.bias_m[:, :, 2], before[:, :, 0])
    assert st.prior_sigma_m.tolist() == [5.0, 2.0, 5.0]  # not a positive number: the default
    assert st.rise_wait[:, 1].all() and not st.rise_wait[:, [0, 2]].any()
    assert np.allclose(logsumexp(st.log_w, axis=1), 0.0)
    with pytest.raises(IclError, match="duplicate PRNs"):
        st.set_satellites([7, 7], None, rng)


def test_state_filters_copy_their_parents_and_new_ones_start_fresh():
    st, rng = _state(n_filters=2)
    st.fresh[:] = False
    st.log_w[0] = normalise_log_weights(np.arange(st.n_particles, dtype=float))
    par = st.set_filters(["f0", "g", "f0b"], [0, -1, 0], rng)
    assert par.tolist() == [0, -1, 0] and st.keys == ["f0", "g", "f0b"] and st.row_of("g") == 1
    assert st.row_of("f1") == -1
    assert np.array_equal(st.bias_m[0], st.bias_m[2]) and np.array_equal(st.log_w[0], st.log_w[2])
    assert st.fresh.tolist() == [False, True, False]
    assert np.allclose(np.exp(st.log_w[1]), 1.0 / st.n_particles)
    assert st.set_filters(["g", "new"], None, rng).tolist() == [1, -1]  # by key: g keeps its row's particles
    with pytest.raises(IclError, match="duplicate filter keys"):
        st.set_filters(["a", "a"], None, rng)
    with pytest.raises(IclError, match="out of range"):
        st.set_filters(["a"], [5], rng)


def test_aligned_columns_draw_new_columns_like_a_prior_draw_of_their_shape():
    bias = np.arange(12.0).reshape(2, 3, 2)
    sig = np.array([1.0, 2.0, 3.0])
    out, src, new = aligned_columns(bias, [4, 9], [9, 1, 2], sig, np.random.default_rng(5))
    assert src.tolist() == [1, -1, -1] and new.tolist() == [False, True, True]
    assert np.array_equal(out[..., 0], bias[..., 1])
    np.testing.assert_array_equal(out[..., 1:], prior_draws(sig[1:], (2, 3, 2), np.random.default_rng(5)))



def test_prior_sigmas_take_the_positive_given_values_and_refuse_a_wrong_count():
    np.testing.assert_array_equal(prior_sigmas([1, 2, 3], None, 5.0), [5.0, 5.0, 5.0])
    np.testing.assert_array_equal(prior_sigmas([1, 2, 3], [2.0, np.nan, -1.0], 5.0), [2.0, 5.0, 5.0])
    with pytest.raises(IclError, match=r"^2 prior sigmas for 3 satellites; fix: one per satellite$"):
        prior_sigmas([1, 2, 3], [1.0, 2.0], 5.0)


def test_duplicate_satellites_keys_and_bad_parents_are_refused():
    st, rng = _state()
    with pytest.raises(IclError, match=r"duplicate PRNs in the step's satellite list \[3, 3\]"):
        st.set_satellites([3, 3], None, rng)
    with pytest.raises(IclError, match="duplicate filter keys"):
        st.set_filters(["a", "a"], None, rng)
    with pytest.raises(IclError, match="one parent per key"):
        st.set_filters(["a", "b"], [0], rng)
    with pytest.raises(IclError, match="parent row out of range"):
        st.set_filters(["a"], [3], rng)
    assert st.keys == ["f0", "f1", "f2"]  # a refused call changes nothing
