"""The fast filter's stage ``icl_sumo.estimation.rbpf.estimates``: the estimates of a bank:
weighted moments of the common errors. Small hand-made arrays, no lane map (split from
tests/estimation/test_rbpf_stages.py)."""

from __future__ import annotations

import numpy as np

from icl_sumo.estimation.rbpf import common_error_moments, normalise_log_weights


def test_common_error_moments_are_the_weighted_mean_and_covariance():
    rng = np.random.default_rng(6)
    bias = rng.normal(size=(2, 50, 3))
    lw = normalise_log_weights(rng.normal(size=(2, 50)))
    mean, cov = common_error_moments(bias, lw)
    for f in range(2):
        w = np.exp(lw[f])
        np.testing.assert_allclose(mean[f], w @ bias[f])
        np.testing.assert_allclose(cov[f], np.cov(bias[f].T, aweights=w, bias=True))

