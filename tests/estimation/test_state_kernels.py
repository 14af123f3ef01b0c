"""The compiled gather of the members' particle states equals the numpy reference."""

import numpy as np

from icl_sumo.estimation.state_kernels import gather_particles, gather_particles_numpy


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
