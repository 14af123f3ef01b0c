"""The compiled passes over the members' particle states equal their numpy references."""

import numpy as np
import pytest

from icl_sumo.estimation.state_kernels import (
    gather_particles,
    gather_particles_numpy,
    pair_slots,
    predicted_states,
    predicted_states_numpy,
)


def test_gather_particles_equals_numpy_reference():
    rng = np.random.default_rng(3)
    k, p, r = 40, 50, 7
    mu = rng.standard_normal((k, p, 2))
    log_z = rng.standard_normal((k, p))
    pairs = rng.choice(k, 25, replace=False)
    anc_row = rng.integers(0, r, 25)
    anc = rng.integers(0, p, (r, p))
    a_mu, a_z = mu.copy(), log_z.copy()
    gather_particles_numpy(a_mu, a_z, pairs, anc_row, anc)
    b_mu, b_z = mu.copy(), log_z.copy()
    gather_particles(b_mu, b_z, pairs, anc_row, anc)
    np.testing.assert_array_equal(b_mu, a_mu)
    np.testing.assert_array_equal(b_z, a_z)
    untouched = np.setdiff1d(np.arange(k), pairs)
    np.testing.assert_array_equal(b_mu[untouched], mu[untouched])
    # a pair's new particle p is its old particle anc[p]
    i = 3
    np.testing.assert_array_equal(b_mu[pairs[i]], mu[pairs[i]][anc[anc_row[i]]])
    # a non-contiguous array takes the numpy path, with the same result
    c_mu = np.asfortranarray(mu)
    c_z = log_z.copy()
    gather_particles(c_mu, c_z, pairs, anc_row, anc)
    np.testing.assert_array_equal(c_mu, a_mu)
    gather_particles(b_mu, b_z, np.zeros(0, int), np.zeros(0, int), anc)  # nothing to do


def test_condition_pairs_equals_numpy_reference():
    """The compiled conditioning, storage and pair estimates equal the numpy form to
    rounding, for standing and moving members, with and without a lane."""
    from icl_sumo.estimation.mapmatch import RoadMeasurement
    from icl_sumo.estimation.state_kernels import condition_pairs, condition_pairs_numpy

    rng = np.random.default_rng(11)
    f, k, p = 6, 30, 64
    w_f = rng.dirichlet(np.ones(p), size=f)
    pf = np.sort(rng.integers(0, f, k))
    mu = 0.5 * rng.standard_normal((k, p, 2))
    a = rng.standard_normal((k, 2, 2))
    cov = a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(2)
    h = rng.uniform(0, 2 * np.pi, (k, p))
    normal = np.stack([-np.cos(h), np.sin(h)], axis=-1)
    meas = RoadMeasurement(log_lik=rng.uniform(-7, 0, (k, p)), shift_m=0.3 * rng.standard_normal((k, p, 2)),
                           normal=normal, var_ratio=rng.uniform(1e-6, 1.0, (k, p)), sigma_m=rng.uniform(0.2, 3.0, (k, p)),
                           gain_per_m=np.zeros((k, p)), lane=rng.integers(-1, 5, (k, p)))
    meas.var_ratio[:, :5] = 1.0  # at the floor: no conditioning
    gc = rng.standard_normal((k, p, 2))
    standing = rng.random(k) < 0.4
    got = condition_pairs(w_f, pf, mu, cov, meas, gc, standing)
    want = condition_pairs_numpy(w_f, pf, mu, cov, meas, gc, standing)
    for name, g, w in zip(("mu_store", "cov_store", "log_z_store", "err", "pcov"), got, want):
        np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-13, err_msg=name)
    mu_s, cov_s, log_z_s, err, pcov = got
    # a standing member stores its predicted state and this update's likelihood
    np.testing.assert_array_equal(mu_s[standing], mu[standing])
    np.testing.assert_array_equal(cov_s[standing], cov[standing])
    np.testing.assert_array_equal(log_z_s[standing], meas.log_lik[standing])
    assert np.all(log_z_s[~standing] == 0.0)
    # conditioning on a lane never widens the state; the position's covariance is the
    # conditioned state's plus the particles' spread (positive semi-definite), symmetric
    np.testing.assert_array_equal(pcov, np.swapaxes(pcov, 1, 2))
    for q in range(k):
        assert np.all(np.linalg.eigvalsh(cov[q] - cov_s[q]) >= -1e-12)
        if not standing[q]:
            assert np.all(np.linalg.eigvalsh(pcov[q] - cov_s[q]) >= -1e-12)


def test_state_kernels_refuse_indices_out_of_range():
    """The compiled loops do not check bounds; their wrappers do."""
    import pytest

    mu, log_z = np.zeros((4, 5, 2)), np.zeros((4, 5))
    anc = np.zeros((2, 5), int)
    with pytest.raises(ValueError, match="out of range"):
        gather_particles(mu, log_z, np.array([4]), np.array([0]), anc)
    with pytest.raises(ValueError, match="out of range"):
        gather_particles(mu, log_z, np.array([0]), np.array([0]), np.full((2, 5), 5))
    with pytest.raises(ValueError, match="out of range"):
        gather_particles(mu, log_z, np.array([0]), np.array([0]), np.zeros((2, 6), int))


def test_compact_rows_equals_the_fancy_index_and_works_in_place():
    from icl_sumo.estimation.state_kernels import compact_rows

    rng = np.random.default_rng(4)
    for shape in ((50, 7, 2), (50, 7), (50,)):
        a = rng.standard_normal(shape)
        for src in (np.sort(rng.choice(50, 20, replace=False)), np.arange(50), np.arange(0), np.array([49])):
            b = a.copy()
            want = a[src]
            got = compact_rows(b, src)
            np.testing.assert_array_equal(got, want)
            assert np.shares_memory(got, b) or got.size == 0  # no copy: a view of the compacted array
    a = rng.standard_normal((10, 3))
    for src in (np.array([3, 1]), np.array([2, 2]), np.array([0, 11])):  # not increasing, repeated, out of range
        if src.max() < 10:
            np.testing.assert_array_equal(compact_rows(a.copy(), src), a[src])
        else:
            with pytest.raises(IndexError):
                compact_rows(a.copy(), src)


def test_predicted_states_equal_the_numpy_reference_to_the_bit():
    """The compiled gather-and-decay of the stored states against its numpy form, for
    float32 and float64 stores, new pairs (src = -1), a zero decay and standing pairs."""
    rng = np.random.default_rng(5)
    for dtype in (np.float32, np.float64):
        mu_src = rng.normal(size=(30, 17, 2)).astype(dtype)
        log_z_src = rng.normal(size=(30, 17)).astype(dtype)
        src = rng.integers(-1, 30, size=50)
        rho = rng.random(50)
        rho[::7] = 0.0
        use_z = rng.random(50) < 0.4
        got = predicted_states(mu_src, log_z_src, src, rho, use_z)
        want = predicted_states_numpy(mu_src, log_z_src, src, rho, use_z)
        for g, w in zip(got, want):
            assert g.dtype == np.float64
            np.testing.assert_array_equal(g, w)
        assert np.all(got[0][src < 0] == 0.0) and np.all(got[1][src < 0] == 0.0)
        assert np.all(got[1][(src >= 0) & ~use_z] == 0.0)
    with pytest.raises(ValueError, match="predicted_states"):
        predicted_states(mu_src, log_z_src, np.array([30]), np.ones(1), np.ones(1, bool))


def test_pair_slots_equal_numpy_fancy_indexing():
    rng = np.random.default_rng(2)
    sh = rng.normal(size=(6, 11, 4, 2))
    frow = rng.integers(0, 6, 40)
    slot = rng.integers(0, 4, 40)
    np.testing.assert_array_equal(pair_slots(sh, frow, slot), sh[frow, :, slot])
    assert pair_slots(sh, frow[:0], slot[:0]).shape == (0, 11, 2)
    with pytest.raises(ValueError, match="pair_slots"):
        pair_slots(sh, np.array([6]), np.array([0]))
