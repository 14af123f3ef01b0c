"""Exact reference RBPF for cooperative map matching: one EKF per particle and vehicle.

This is the filter as the paper describes it (Algorithm 2): particles ``bias_m[P, S]``
over the common pseudo-range errors, and for every particle ``p`` and member vehicle
``i`` a 6-state EKF ``X = [x, vx, y, vy, b, bdot]`` fed the pseudo-ranges corrected by
the particle, ``pr_i - C_p``. All ``P * V`` EKFs are one batch of pseudo-receivers for
:func:`icl_sumo.gnss.solution.kf_predict` / :func:`~icl_sumo.gnss.solution.kf_update`.

Per step: predict (random walk of ``C``, EKF prediction), update every EKF, log-weight +=
innovation log-likelihood (if ``use_residual``) + road log-likelihood of the EKF's
posterior position (if ``use_road``), normalise, estimate, resample (systematic) when ESS
< threshold; the EKF states follow their particles' ancestors. The EKFs predict with a
motion model (:mod:`icl_sumo.gnss.motion`; the receivers' constant velocity by default).

On its first step the filter draws its particles from the prior times the first epoch's
pseudo-range residual likelihood (:func:`~icl_sumo.estimation.rbpf.condition_prior`, the
same start as the fast filter). A vehicle joining the filter starts, for every particle, from the WLS fix of ``pr - C_p``
(as a receiver starts from its first fix; no EKF update that epoch); a vehicle not passed
in a step leaves the filter. Random numbers are drawn in the same order and shapes as a
one-filter :class:`icl_sumo.estimation.rbpf.FastRbpfBank`, so the two filters see the same
prior, random walk and resampling uniforms.

It is slow (``P * V`` EKFs with ``S x S`` innovation matrices per step): it exists to
check the fast filter and for the benchmark.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Hashable, Sequence

import numpy as np

from ..errors import IclError
from ..gnss.config import ReceiverConfig
from ..gnss.motion import ConstantVelocity
from ..gnss.solution import (
    IB,
    IVX,
    IVY,
    IX,
    IY,
    bias_to_state_map,
    broadcast_satellites,
    kf_init_from_fix,
    kf_predict,
    kf_update,
    receiver_geometry,
    wls_fix,
)
from .config import EstimationConfig
from .mapmatch import road_measurement, road_settings
from .rbpf import (
    aligned_columns,
    condition_prior,
    draw_ancestors,
    effective_sample_size,
    fix_input_from_receiver,
    predict_bias,
    prior_draws,
    prior_sigmas,
    normalise_log_weights,
)


@dataclass(frozen=True)
class ExactStep:
    """One step of :class:`ExactRbpf` for the ``V`` vehicles passed in (their order).

    xy_m: ``[V, 2]`` weighted-mean positions; bias_m: ``[S]`` weighted-mean common error;
    ess: ESS after the update (before resampling); resampled: bool; cov_xy_m2: ``[V, 2, 2]``
    the positions' covariance (the particles' spread plus their EKFs' mean covariance).
    """

    xy_m: np.ndarray
    bias_m: np.ndarray
    ess: float
    resampled: bool
    cov_xy_m2: np.ndarray | None = None


class ExactRbpf:
    """One RBPF with an EKF per particle and member vehicle (the reference)."""

    def __init__(
        self,
        config: EstimationConfig,
        lane_map,
        frame,
        rng: np.random.Generator,
        receiver: ReceiverConfig | None = None,
        motion=None,
    ) -> None:
        self.config = config
        self.lane_map = lane_map
        self.frame = frame
        self.rng = rng
        self.receiver = receiver or ReceiverConfig()
        self.motion = motion if motion is not None else ConstantVelocity.from_config(self.receiver)
        self.n_particles = int(config.n_particles)
        self.prn = np.zeros(0, dtype=int)
        self.bias_m: np.ndarray | None = None  # [P, S]
        self.log_w = np.full(self.n_particles, -np.log(self.n_particles))
        self.members: list[Hashable] = []
        self.mean = np.zeros((self.n_particles, 0, 6))
        self.cov = np.zeros((self.n_particles, 0, 6, 6))
        self._t_s: float | None = None
        self._first = True
        self._dt = 0.0

    # -- structure --------------------------------------------------------------------
    def _set_satellites(self, prn: np.ndarray) -> None:
        if self.bias_m is None or np.array_equal(prn, self.prn):
            self.prn = prn
            return
        self.bias_m = aligned_columns(self.bias_m, self.prn, prn, self._prior, self.rng)[0]  # as the fast bank's
        self.prn = prn

    def _init_members(self, pr_m: np.ndarray, sat_ecef_m, sigma_m, valid) -> tuple[np.ndarray, np.ndarray]:
        """Per-particle EKF starts for ``V_new`` vehicles: ``[P, V_new, 6]``, ``[P, V_new, 6, 6]``."""
        p, s = self.bias_m.shape
        v = pr_m.shape[0]
        pr = (pr_m[None, :, :] - self.bias_m[:, None, :]).reshape(p * v, s)
        sig = np.broadcast_to(sigma_m, (v, s))
        ok = np.broadcast_to(valid, (v, s))
        sig_n = np.broadcast_to(sig[None], (p, v, s)).reshape(p * v, s)
        ok_n = np.broadcast_to(ok[None], (p, v, s)).reshape(p * v, s)
        fix = wls_fix(pr, sat_ecef_m, self.frame, sigma_m=sig_n, valid=ok_n)
        if not np.all(np.isfinite(fix.xy_m)):
            raise IclError("exact RBPF: a joining vehicle has fewer than 3 valid satellites; fix: pass only vehicles with a fix")
        m0, c0 = kf_init_from_fix(
            fix, vel_sigma_mps=self.receiver.init_vel_sigma_mps, drift_sigma_mps=self.receiver.init_drift_sigma_mps
        )
        return m0.reshape(p, v, 6), c0.reshape(p, v, 6, 6)

    # -- the step ---------------------------------------------------------------------
    def step(
        self,
        t_s: float,
        vehicle_ids: Sequence[Hashable],
        prn: Sequence[int],
        pr_m: np.ndarray,
        sat_ecef_m: np.ndarray,
        sigma_m: np.ndarray,
        valid: np.ndarray | None = None,
    ) -> ExactStep:
        """Advance to ``t_s`` with the members' pseudo-ranges: :meth:`predict`, then :meth:`update`.

        ``vehicle_ids[V]``, ``prn[S]``, ``pr_m[V, S]`` (NaN = not measured),
        ``sat_ecef_m[S, 3]``, ``sigma_m[V, S]`` (noise std for the EKFs), ``valid[V, S]``.
        """
        self.predict(t_s, prn)
        return self.update(vehicle_ids, pr_m, sat_ecef_m, sigma_m, valid)

    def predict(self, t_s: float, prn: Sequence[int], prior_sigma_m=None, prior_tau_s=None) -> None:
        """The satellites of ``t_s`` (a new one's column from the prior), and the common
        errors predicted to ``t_s``; on the first call the particles are drawn from the prior.
        ``prior_sigma_m[S]``: each satellite's prior 1-sigma (None: ``estimation.prior_sigma_m``;
        as :meth:`FastRbpfBank.set_satellites`); ``prior_tau_s[S]`` their correlation times."""
        cfg = self.config
        prn = np.asarray(prn, dtype=int).ravel()
        p = self.n_particles
        self._prior = prior_sigmas(prn, prior_sigma_m, cfg.prior_sigma_m)
        self._tau = prior_sigmas(prn, prior_tau_s, cfg.common_tau_s)
        # satellites, then (first step) the prior: same order as the fast bank
        self._set_satellites(prn)
        self._first = self.bias_m is None
        if self._first:
            self.bias_m = prior_draws(self._prior, (p, len(prn)), self.rng)  # a new filter of the fast bank
        self._dt = 0.0 if self._t_s is None else float(t_s) - self._t_s
        self._t_s = float(t_s)
        self.bias_m = predict_bias(self.bias_m, self._dt, cfg, self.rng, self._prior, self._tau)

    def import_particles(self, bias_m: np.ndarray, ancestor: np.ndarray, sat_ecef_m: np.ndarray, sigma_m=None) -> None:
        """ICL fusion: particles ``bias_m[P, S]`` replace the predicted set, with equal weights.

        Each new particle takes the EKF states of the member vehicles from one of this
        filter's own particles, ``ancestor[P]``, shifted for the difference of the common
        errors by each member's bias-to-state map (x, y and clock rows of the WLS map at
        its position: the steady-state effect of a constant bias, the fast filter's model).
        ``sat_ecef_m[S, 3]``, ``sigma_m[V_members, S]`` (default 1 m) of this epoch.
        """
        anc = np.asarray(ancestor, dtype=int)
        new = np.asarray(bias_m, float)
        delta = new - self.bias_m[anc]  # [P, S]
        mean, cov = self.mean[anc], self.cov[anc]  # [P, V, 6], [P, V, 6, 6]
        v = mean.shape[1]
        if v:
            xy = mean[:, :, [IX, IY]].mean(axis=0)  # [V, 2]: the map is the same for all particles
            sat = broadcast_satellites(sat_ecef_m, v)
            _rho, _u, hxy, _b, _lon, _lat, _ = receiver_geometry(self.frame, xy[:, 0], xy[:, 1],
                                                                 np.full(v, self.frame.ground_height_m), sat)
            sig = np.broadcast_to(np.asarray(1.0 if sigma_m is None else sigma_m, float), hxy.shape[:2])
            m_map = np.nan_to_num(bias_to_state_map(hxy, sig, np.ones(hxy.shape[:2], bool)))  # [V, 3, S]
            shift = np.einsum("vks,ps->pvk", m_map, delta)  # [P, V, 3]
            mean = mean.copy()
            mean[:, :, IX] -= shift[..., 0]
            mean[:, :, IY] -= shift[..., 1]
            mean[:, :, IB] -= shift[..., 2]
        self.bias_m = new
        self.mean, self.cov = mean, cov
        self.log_w = np.full(self.n_particles, -np.log(self.n_particles))

    def update(
        self,
        vehicle_ids: Sequence[Hashable],
        pr_m: np.ndarray,
        sat_ecef_m: np.ndarray,
        sigma_m: np.ndarray,
        valid: np.ndarray | None = None,
        heading_deg: np.ndarray | None = None,
    ) -> ExactStep:
        """The members' EKF updates, weights, estimate and resampling after :meth:`predict`.

        ``heading_deg[V]``: the members' directions of travel for the lane query (NaN:
        unknown; the fast filter's :attr:`FixInput.heading_deg`); None: from each member's
        weighted-mean EKF velocity when faster than ``heading_min_speed_mps`` (one
        direction per vehicle, as the grouped lane query takes it).
        """
        cfg = self.config
        ids = list(vehicle_ids)
        prn = self.prn
        pr = np.atleast_2d(np.asarray(pr_m, float))
        v, s = pr.shape
        if len(ids) != v or len(prn) != s:
            raise IclError("exact RBPF: vehicle_ids/prn do not match pr_m's shape [V, S]")
        ok = np.isfinite(pr) if valid is None else (np.asarray(valid, bool) & np.isfinite(pr))
        sig = np.broadcast_to(np.asarray(sigma_m, float), (v, s))
        pr0 = np.where(ok, pr, 0.0)
        p = self.n_particles
        first, dt = self._first, self._dt

        if first and cfg.use_residual and v:
            # start from prior x residual likelihood of the first epoch (as the fast filter)
            wls = wls_fix(pr, sat_ecef_m, self.frame, sigma_m=sig, valid=ok)
            fi = fix_input_from_receiver(wls, prn, pr_m=pr, sat_ecef_m=sat_ecef_m, frame=self.frame, sigma_m=sig, valid=ok)
            a = fi.resid_a.sum(axis=0)
            b = np.einsum("vst,vt->s", fi.resid_a, fi.resid_nu_m)
            self.bias_m = condition_prior(self.bias_m[None], self._prior, a[None], b[None])[0]

        # members: keep (predict + update) or start
        old = {k: j for j, k in enumerate(self.members)}
        prev = np.array([old.get(k, -1) for k in ids], dtype=int)
        kept = prev >= 0
        mean = np.empty((p, v, 6))
        cov = np.empty((p, v, 6, 6))
        ll = np.zeros(p)
        if kept.any():
            kv = np.flatnonzero(kept)
            m = self.mean[:, prev[kv]].reshape(-1, 6)
            c = self.cov[:, prev[kv]].reshape(-1, 6, 6)
            m, c = kf_predict(m, c, dt, self.motion)
            nk = len(kv)
            prc = (pr0[None, kv, :] - self.bias_m[:, None, :]).reshape(p * nk, s)
            okn = np.broadcast_to(ok[None, kv], (p, nk, s)).reshape(p * nk, s)
            sgn = np.broadcast_to(sig[None, kv], (p, nk, s)).reshape(p * nk, s)
            up = kf_update(m, c, prc, sat_ecef_m, self.frame, sgn, okn)
            mean[:, kv] = up.mean.reshape(p, nk, 6)
            cov[:, kv] = up.cov.reshape(p, nk, 6, 6)
            if cfg.use_residual:
                ll += up.loglik.reshape(p, nk).sum(axis=1)
        if (~kept).any():
            nv = np.flatnonzero(~kept)
            m0, c0 = self._init_members(pr0[nv], sat_ecef_m, sig[nv], ok[nv])
            mean[:, nv] = m0
            cov[:, nv] = c0
        self.members = ids
        self.mean, self.cov = mean, cov

        # the road: the likelihood of every particle's posterior position and (road
        # conditioning) each member's EKF conditioned on being inside its lane
        if cfg.road.enabled and v:
            cxy = cov[:, :, [IX, IY]][:, :, :, [IX, IY]]
            head = None
            if cfg.road.use_heading:
                if heading_deg is not None:
                    head = np.asarray(heading_deg, float).reshape(v)
                else:
                    vel = np.einsum("p,pvk->vk", np.exp(self.log_w), mean[:, :, [IVX, IVY]])
                    fast = np.hypot(vel[:, 0], vel[:, 1]) > cfg.road.heading_min_speed_mps
                    head = np.where(fast & kept, np.degrees(np.arctan2(vel[:, 0], vel[:, 1])) % 360.0, np.nan)
                head = np.broadcast_to(head[None, :], (p, v))
            meas = road_measurement(self.lane_map, mean[:, :, IX], mean[:, :, IY], cxy, heading_deg=head,
                                    group=np.arange(v)[None, :], **road_settings(cfg))
            ll += meas.log_lik.sum(axis=1)
            if cfg.road.conditioning:
                # state of a lateral offset: h = n on (x, y); mean += P h (m - d)/s^2 (the
                # position shift), P += P h h^T P (ratio - 1)/s^2
                h = np.zeros((p, v, 6))
                h[..., IX], h[..., IY] = meas.normal[..., 0], meas.normal[..., 1]
                ph = np.einsum("pvij,pvj->pvi", cov, h)  # [P, V, 6]
                mean = mean + ph * meas.gain_per_m[..., None]
                coef = (meas.var_ratio - 1.0) / meas.sigma_m**2
                cov = cov + np.einsum("pvi,pvj->pvij", ph, ph) * coef[..., None, None]
                cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
                self.mean, self.cov = mean, cov
        self.log_w = normalise_log_weights(self.log_w + ll)
        ess = float(effective_sample_size(self.log_w))

        # estimate
        w = np.exp(self.log_w)
        pos = mean[:, :, [IX, IY]]
        xy = np.einsum("p,pvk->vk", w, pos)
        dev = pos - xy[None]
        cov_xy = np.einsum("p,pvi,pvj->vij", w, dev, dev) + np.einsum("p,pvij->vij", w, cov[:, :, [IX, IY]][:, :, :, [IX, IY]])
        bias = w @ self.bias_m

        # resample
        resampled = ess < cfg.resample_ess_fraction * p
        if resampled:
            idx = draw_ancestors(self.log_w[None], self.rng)[0]
            self.bias_m = self.bias_m[idx]
            self.mean = self.mean[idx]
            self.cov = self.cov[idx]
            self.log_w = np.full(p, -np.log(p))
        return ExactStep(xy, bias, ess, bool(resampled), cov_xy)
