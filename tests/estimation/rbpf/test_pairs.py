"""The fast filter's stage ``icl_sumo.estimation.rbpf.pairs``: the stored road-conditioned member
states (pairs) of the filters. Small hand-made arrays, no lane map (split from
tests/estimation/test_rbpf_stages.py)."""

from __future__ import annotations

import numpy as np

from icl_sumo.estimation.rbpf import PairStates, PairStore, floor_covariance
from icl_sumo.estimation.config import ComputeConfig, RoadConfig
from icl_sumo.experiment.synthetic import estimation_config, small_fix_input, small_pair_states


_fix = small_fix_input


_pair_states = small_pair_states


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
    cfg = estimation_config(fix_error_tau_s=2.0, fix_cov_scale=1.0,
                            road=RoadConfig(min_cross_sigma_m=0.1, state_memory_s=5.0),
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

