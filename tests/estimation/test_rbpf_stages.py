"""The stages of the fast filter (``icl_sumo.estimation.rbpf``) through their public
interfaces: the bank's state, resampling, the pair store, prediction, fusion, recovery and
estimates, on small hand-made arrays (no lane map)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import logsumexp

from icl_sumo.errors import IclError
from icl_sumo.estimation.rbpf import (
    RESAMPLERS,
    BankState,
    FixInput,
    PairStates,
    PairStore,
    Recovery,
    aligned_columns,
    common_error_moments,
    draw_ancestors,
    floor_covariance,
    fuse,
    normalise_log_weights,
    prior_draws,
    resample_filters,
    systematic_draws,
    systematic_indices,
)
from icl_sumo.estimation.rbpf.prediction import predict, predict_bias
from icl_sumo.estimation.rbpf.road import inverse_order, order_and_spans, update_blocks
from icl_sumo.estimation.config import ComputeConfig, RecoveryConfig, RoadConfig
from icl_sumo.experiment.synthetic import estimation_config


def _state(n_filters=3, p=8, prn=(3, 7, 11), seed=0):
    st = BankState(p, 5.0)
    rng = np.random.default_rng(seed)
    st.set_satellites(list(prn), None, rng)
    st.set_filters([f"f{i}" for i in range(n_filters)], None, rng)
    return st, rng


def _fix(v=3, s=3, seed=1, keys=None, vel=None):
    rng = np.random.default_rng(seed)
    g = rng.normal(0.0, 1.0, (v, 2, s))
    return FixInput(np.arange(1, s + 1), rng.normal(0.0, 50.0, (v, 2)), np.tile(np.eye(2), (v, 1, 1)), g,
                    vel_mps=vel, vehicle_key=keys)


def _pair_states(keys, p, t_s=0.0, seed=0):
    rng = np.random.default_rng(seed)
    k = len(keys)
    return PairStates(np.asarray(keys, np.uint64), rng.normal(size=(k, p, 2)), np.tile(np.eye(2), (k, 1, 1)),
                      rng.normal(size=(k, p)), np.zeros(k, bool), np.full(k, t_s), np.zeros(k, np.uint64))


# ---------------------------------------------------------------------------------------
# the bank's state: keys, satellite columns, filters
# ---------------------------------------------------------------------------------------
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


# ---------------------------------------------------------------------------------------
# prediction
# ---------------------------------------------------------------------------------------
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


# ---------------------------------------------------------------------------------------
# resampling
# ---------------------------------------------------------------------------------------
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


# ---------------------------------------------------------------------------------------
# the pair store
# ---------------------------------------------------------------------------------------
def test_pair_states_keep_compacts_in_place_to_the_rows_take_copies():
    ps = _pair_states(np.arange(6) + 100, 5)
    idx = np.array([0, 2, 5])
    want = ps.take(idx)
    kept = ps.keep(idx)
    for field in ("key", "mu", "cov", "log_z", "standing", "t_s", "sats"):
        np.testing.assert_array_equal(getattr(kept, field), getattr(want, field), err_msg=field)


def test_store_prunes_renewed_and_expired_pairs_and_keeps_the_rest_in_order():
    store = PairStore(4)
    store.rows = np.array([0, 0, 1, 2, 1])
    store.states = _pair_states([1, 2, 1, 3, 4], 4, t_s=0.0)
    store.states.t_s[3] = -5.0  # older than the memory
    mu = store.states.mu.copy()
    renewed = _pair_states([2, 1], 4)
    store.prune(np.array([0, 1]), renewed, t_s=1.0, memory_s=3.0)  # (0, 2) and (1, 1) renewed, (2, 3) expired
    assert store.rows.tolist() == [0, 1] and store.states.key.tolist() == [1, 4]
    np.testing.assert_array_equal(store.states.mu, mu[[0, 4]])
    store.prune(np.array([0, 1]), renewed, t_s=1.0, memory_s=3.0)  # idempotent
    assert len(store) == 2


def test_store_carries_pairs_through_splits_and_drops_those_of_ended_filters():
    store = PairStore(3)
    store.rows = np.array([0, 1, 2])
    store.states = _pair_states([7, 8, 9], 3)
    mu = store.states.mu.copy()
    store.carry(np.array([2, 0, 0, -1]))  # new rows: 0 <- old 2, 1 and 2 <- old 0 (a split), 3 fresh; old 1 ends
    order = np.lexsort((store.states.key, store.rows))
    assert store.rows[order].tolist() == [0, 1, 2] and store.states.key[order].tolist() == [9, 7, 7]
    np.testing.assert_array_equal(store.states.mu[order], mu[[2, 0, 0]])


def test_store_predicts_decayed_states_and_starts_new_pairs_from_the_fix():
    cfg = estimation_config(fix_error_tau_s=2.0, fix_cov_scale=1.0, road=RoadConfig(min_cross_sigma_m=0.1, state_memory_s=5.0),
                            compute=ComputeConfig(store_float32=False))
    p = 4
    fix = _fix(v=3, keys=np.array([10, 11, 12], np.uint64), vel=np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 0.0]]))
    store = PairStore(p)
    stored = _pair_states([10, 11], p, t_s=0.0)
    store.rows, store.states = np.array([0, 0]), stored
    got = store.predicted(np.array([0, 0, 0]), np.array([0, 1, 2]), fix, 1.0, cfg)
    rho = np.exp(-0.5)
    # vehicle 0 and 1: the same satellites as stored? the stored mask is 0, the fix's is not: renewed (rho 0)
    np.testing.assert_array_equal(got.mu, np.zeros((3, p, 2)))
    same = PairStates(stored.key, stored.mu, stored.cov, stored.log_z, stored.standing, stored.t_s,
                      got.sats[:2].copy())
    store.states = same
    got = store.predicted(np.array([0, 0, 0]), np.array([0, 1, 2]), fix, 1.0, cfg)
    np.testing.assert_allclose(got.mu[:2], rho * stored.mu)
    r = floor_covariance(np.asarray(fix.cov_xy_m2)[:2], 0.1)
    np.testing.assert_allclose(got.cov[:2], rho**2 * stored.cov + (1 - rho**2) * r)
    np.testing.assert_array_equal(got.mu[2], np.zeros((p, 2)))  # a new pair
    np.testing.assert_allclose(got.cov[2], floor_covariance(np.eye(2), 0.1))
    assert got.standing.tolist() == [True, False, True] and got.t_s.tolist() == [1.0] * 3
    assert got.key.tolist() == [10, 11, 12]


def test_store_update_puts_the_new_pairs_first_then_the_kept_ones():
    store = PairStore(3)
    store.rows = np.array([0, 1])
    store.states = _pair_states([5, 6], 3)
    kept_mu = store.states.mu[1].copy()
    new = _pair_states([5, 9], 3, t_s=2.0, seed=4)
    mu_s, cov_s, log_z_s = store.begin_update(np.array([0, 0]), new, 2.0, 10.0, float32=True)
    assert mu_s.shape == (3, 3, 2) and mu_s.dtype == np.float32 and log_z_s.dtype == np.float32
    np.testing.assert_array_equal(mu_s[2], kept_mu.astype(np.float32))  # (1, 6) kept in the tail
    mu_s[:2], cov_s[:2], log_z_s[:2] = new.mu, new.cov, new.log_z
    store.end_update(np.array([0, 0]), new, mu_s, cov_s, log_z_s)
    assert store.rows.tolist() == [0, 0, 1] and store.states.key.tolist() == [5, 9, 6]
    assert store.states.t_s.tolist() == [2.0, 2.0, 0.0]


def test_store_follows_ancestors_and_copies_particles():
    store = PairStore(4)
    store.rows = np.array([0, 1, 1])
    store.states = _pair_states([1, 2, 3], 4)
    mu = store.states.mu.copy()
    store.follow(np.array([1]), np.array([[3, 3, 0, 1]]))
    np.testing.assert_array_equal(store.states.mu[1:], mu[1:][:, [3, 3, 0, 1]])
    np.testing.assert_array_equal(store.states.mu[0], mu[0])
    mu = store.states.mu.copy()
    store.copy_particles(np.array([0]), np.array([[2, 2]]), np.array([[0, 0]]))
    np.testing.assert_array_equal(store.states.mu[0], mu[0][[0, 1, 0, 3]])


# ---------------------------------------------------------------------------------------
# the order of an update
# ---------------------------------------------------------------------------------------
def test_update_order_groups_pairs_by_filter_and_blocks_into_runs():
    cfg = estimation_config(compute=ComputeConfig(update_block_points=8))
    fix = _fix(v=4)
    pf = np.array([2, 0, 1, 0, 2, 1])
    pv = np.array([0, 1, 2, 3, 1, 0])
    order, spans = order_and_spans(cfg, 4, pf, pv, fix)
    assert order is not None
    spf = pf[order]
    starts = np.flatnonzero(np.r_[True, spf[1:] != spf[:-1]])
    assert len(starts) == 3  # each filter one run
    for f in range(3):  # each filter's pairs in the order given
        assert pv[order][spf == f].tolist() == pv[pf == f].tolist()
    assert spans[0][0] == 0 and spans[-1][1] == 3 and all(a[1] == b[0] for a, b in zip(spans, spans[1:]))
    assert len(spans) == len(update_blocks(np.sort(pf, kind="stable"), pv[np.argsort(pf, kind="stable")], fix,
                                           np.array([0, 2, 4]), 4, 8))
    assert order_and_spans(cfg, 4, spf, pv[order], fix)[0] is None  # in the update's order: nothing copied
    np.testing.assert_array_equal(inverse_order(order)[order], np.arange(6))


# ---------------------------------------------------------------------------------------
# fusion
# ---------------------------------------------------------------------------------------
def test_fusion_draws_from_the_sources_before_the_call_with_equal_weights():
    st, rng = _state(n_filters=3, p=6)
    st.bias_m = np.arange(3 * 6 * 3, dtype=float).reshape(3, 6, 3)  # every particle distinct
    st.log_w[2] = normalise_log_weights(np.r_[10.0, np.zeros(5)])
    before = st.bias_m.copy()
    lw2 = st.log_w[2].copy()
    # filter 0 takes 2 of its own and 4 of filter 1's; filter 1 all of filter 0's (as they were)
    fuse(st, PairStore(6), [0, 0, 1], [0, 1, 0], [2, 4, 6], rng)
    def from_(rows, f):  # which of ``rows`` are particles of filter f before the call
        return [tuple(r) in {tuple(x) for x in before[f]} for r in rows]

    assert all(from_(st.bias_m[0][:2], 0)) and all(from_(st.bias_m[0][2:], 1))  # stacked in triple order
    assert all(from_(st.bias_m[1], 0))  # filter 0's set as it was, not its fused one
    assert np.allclose(st.log_w[:2], -np.log(6)) and np.array_equal(st.log_w[2], lw2)
    assert np.array_equal(st.bias_m[2], before[2])  # not named: unchanged
    with pytest.raises(IclError, match="sum to the particle count"):
        fuse(st, PairStore(6), [0], [1], [5], rng)


# ---------------------------------------------------------------------------------------
# recovery
# ---------------------------------------------------------------------------------------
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
    assert Recovery.wanted(cfg) and not Recovery.wanted(estimation_config(
        recovery=RecoveryConfig(fraction=0.0, burst_fraction=0.0)))


# ---------------------------------------------------------------------------------------
# estimates
# ---------------------------------------------------------------------------------------
def test_common_error_moments_are_the_weighted_mean_and_covariance():
    rng = np.random.default_rng(6)
    bias = rng.normal(size=(2, 50, 3))
    lw = normalise_log_weights(rng.normal(size=(2, 50)))
    mean, cov = common_error_moments(bias, lw)
    for f in range(2):
        w = np.exp(lw[f])
        np.testing.assert_allclose(mean[f], w @ bias[f])
        np.testing.assert_allclose(cov[f], np.cov(bias[f].T, aweights=w, bias=True))
