"""The ``raw`` mechanism: each vehicle's own GNSS fix, the baseline of every table."""

from __future__ import annotations

import numpy as np

from .mechanism import MechanismEstimate, StepContext


def raw_covariance(cov_xy_m2, bias_to_xy, common_sigma_m=None) -> np.ndarray:
    """``[V, 2, 2]`` the covariance of each vehicle's own fix: the receiver's ``cov_xy_m2[V,
    2, 2]`` plus, with the common errors' budget ``common_sigma_m[S]``, ``G diag(sigma^2)
    G^T`` (``bias_to_xy[V, 2, S]``, NaN columns: satellites a receiver does not use)."""
    cov = np.asarray(cov_xy_m2, float)
    if common_sigma_m is None or np.size(common_sigma_m) == 0:
        return cov
    g = np.nan_to_num(np.asarray(bias_to_xy, float))
    return cov + (g * np.square(np.asarray(common_sigma_m, float))[None, None, :]) @ np.swapaxes(g, 1, 2)


class RawMechanism:
    """The vehicle's own receiver fix; no filter, no cooperation.

    Its covariance is the receiver's own (the non-common errors it weighs its
    pseudo-ranges by) plus, where the observation carries the receivers' error budget of
    the common errors (:attr:`GnssObservation.common_sigma_m`), what that budget does to
    the position: ``G diag(sigma^2) G^T`` with ``G`` the fix's bias-to-position map (the
    UERE-style covariance a receiver reports). Without the budget, the common errors are
    not in it (and its 95 % ellipse rarely holds the truth).
    """

    name = "raw"

    def step(self, ctx: StepContext) -> MechanismEstimate:
        xy = np.asarray(ctx.inputs.fix.xy_m, float).reshape(-1, 2)
        v, s = len(xy), len(ctx.fix.prn)
        budget = getattr(ctx.inputs.gnss, "common_sigma_m", None)
        cov = raw_covariance(ctx.inputs.fix.cov_xy_m2, ctx.fix.bias_to_xy, budget)
        return MechanismEstimate(xy[:, 0].copy(), xy[:, 1].copy(), np.full(v, np.nan), np.full((v, s), np.nan),
                                 np.ones(v, int), cov_xy_m2=cov)
