"""Estimates of a bank: each filter's weighted mean and covariance of the common errors
(:func:`common_error_moments`), the (filter, member) pairs' position errors
(:func:`pair_estimates`), and the members' corrected positions (:func:`corrected_positions`).

Vehicle ``i``'s position under particle ``p`` is its fix minus ``G_i C_p`` (and, with
road conditioning, minus its fix-error estimate); the projection is linear, so the
position of the weighted-mean common error is the weighted mean of the particles'
positions.
"""

from __future__ import annotations

import numpy as np

from ..state_kernels import pair_moments
from .inputs import FixInput
from .pairs import PairStates
from .road import inverse_order


def common_error_moments(bias_m: np.ndarray, log_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean ``[F, S]`` and covariance ``[F, S, S]`` of the particles ``bias_m[F,
    P, S]`` with normalised log-weights ``log_w[F, P]``."""
    w = np.exp(log_w)
    mean = np.einsum("fp,fps->fs", w, bias_m)
    d = bias_m - mean[:, None, :]
    cov = np.swapaxes(d * w[:, :, None], 1, 2) @ d  # batched matmul (3-operand einsum is ~6x slower)
    return mean, cov


def pair_estimates(order: np.ndarray, w: np.ndarray, gc: np.ndarray, states: PairStates) -> tuple[np.ndarray, np.ndarray]:
    """``(error_m[K, 2], cov_m2[K, 2, 2])`` of pairs taken in ``order[K]`` (their weights
    ``w[K, P]``, ``G_i C_p`` ``gc[K, P, 2]`` and fix-error ``states``), in the caller's
    order: the weighted mean of ``G_i C_p + mu`` and its spread plus the states'
    covariance (:func:`..state_kernels.pair_moments`)."""
    err, cov = pair_moments(w, gc, states.mu, states.cov)
    inv = inverse_order(order)
    return err[inv], cov[inv]


def corrected_positions(bias_m: np.ndarray, pair_filter, pair_vehicle, fix: FixInput) -> np.ndarray:
    """``xy_i - G_i @ C_hat_f`` for pairs ``(f, i)``: ``[K, 2]`` network metres.

    ``bias_m[F, S]`` is a per-filter common-error estimate (e.g. from
    :func:`common_error_moments`); the projection is linear, so this equals the weighted
    mean of the particles' positions.
    """
    pf = np.asarray(pair_filter, int)
    pv = np.asarray(pair_vehicle, int)
    g = np.asarray(fix.bias_to_xy, float)[pv]
    return np.asarray(fix.xy_m, float)[pv] - np.einsum("kds,ks->kd", g, np.asarray(bias_m)[pf])
