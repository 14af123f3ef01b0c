"""Exact reference RBPF for cooperative map matching: one EKF per particle and vehicle.

This is the filter as the paper describes it (Algorithm 2): particles ``bias_m[P, S]``
over the common pseudo-range errors, and for every particle ``p`` and member vehicle
``i`` a 6-state EKF ``X = [x, vx, y, vy, b, bdot]`` fed the pseudo-ranges corrected by
the particle, ``pr_i - C_p``. All ``P * V`` EKFs are one batch of pseudo-receivers for
:func:`icl_sumo.gnss.solution.kf_predict` / :func:`~icl_sumo.gnss.solution.kf_update`.

Per step: predict (the common errors' Gauss-Markov or random-walk prediction,
:func:`~icl_sumo.estimation.rbpf.predict_bias`, with the per-satellite 1-sigma and
correlation time of the budget; the EKFs' motion model), update every member's EKF,
log-weight += innovation log-likelihood (if ``use_residual``) + road log-likelihood of the
member's position (:func:`~icl_sumo.estimation.mapmatch.road_measurement`, the lateral
model of ``road_settings``), normalise, estimate, resample (systematic) when ESS <
threshold; the EKF states follow their particles' ancestors.

With road conditioning (the default) the position is the EKF's less the member's **fix
error**, a 2-D state per particle and member with the fast filter's model
(:class:`~icl_sumo.estimation.rbpf.PairStore`, docs/design.md): the EKFs take the
carrier-smoothed pseudo-ranges as white noise, as the receivers do, so the error of an
EKF's position is taken to have ``fix_cov_scale`` times the covariance its receiver
reports (the fix's, as the fast filter; the EKF's own when no fix is given), floored at
``min_cross_sigma_m`` (``R``), and to decorrelate with ``fix_error_tau_s``
(its mean decays by ``rho = exp(-dt / tau)``, its covariance relaxes to ``R``; a change of
satellites renews it). The road conditions that state, not the EKF (which keeps the GNSS
alone, as a receiver's fix does), per particle with its own gain (the fast filter shares
one gain per pair). A member standing still
(:func:`~icl_sumo.estimation.rbpf.pairs.standing_members` at its fix) enters in ratio
form, ``log L_now - log L_last`` per particle (its likelihood at its last update stored per
particle and member), and its fix-error state is kept unconditioned while it stands.
Without conditioning the road likelihood is that of the EKF's position with its own
covariance, re-applied at every update. After
resampling, recovery (:mod:`icl_sumo.estimation.rbpf.recovery`'s moves, the same maths and
draws): the Metropolis-Hastings move when every member stands with its direction unknown,
a change of ``C`` shifting each member's EKF mean by its bias-to-state map, and the
importance-weighted bursts of a filter whose fit collapsed. The EKFs predict with a motion
model (:mod:`icl_sumo.gnss.motion`; the receivers' constant velocity by default).

On its first step the filter draws its particles from the prior times the first epoch's
pseudo-range residual likelihood (:func:`~icl_sumo.estimation.rbpf.condition_prior`, the
same start as the fast filter). A vehicle joining the filter starts, for every particle,
from the WLS fix of ``pr - C_p`` (as a receiver starts from its first fix; no EKF update
that epoch); a vehicle not passed in a step keeps its EKFs for ``road.state_memory_s`` and
resumes them, predicted over its gap, when it returns (then it leaves the filter). Random
numbers are drawn in the same order and shapes as a one-filter
:class:`icl_sumo.estimation.rbpf.FastRbpfBank`, so the two filters see the same prior,
prediction, resampling and recovery uniforms.

It is slow (``P * V`` EKFs with ``S x S`` innovation matrices per step): it exists to
check the fast filter and for the benchmark.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Hashable, Sequence

import numpy as np
from scipy.special import logsumexp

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
    FixInput,
    Recovery,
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
from .rbpf.inputs import satellite_bits
from .rbpf.pairs import (
    fix_error_covariance,
    fix_error_decay,
    fix_share,
    held_map_prediction,
    held_map_variance,
    held_map_variances,
    likelihood_map_sigma,
    map_error_decay,
    rescaled_covariance,
    standing_members,
)
from .rbpf.recovery import (
    jump_log_weight,
    mean_map_inverse,
    move_accepted,
    move_draws,
    prior_log_ratio,
    proposal_steps,
)
from .rbpf.resampling import systematic_draws
from .rbpf.road import NUMERICAL_MIN_SIGMA_M, heading_unknown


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
        self.mean = np.zeros((self.n_particles, 0, 6))  # [P, M, 6] the stored members' EKFs
        self.cov = np.zeros((self.n_particles, 0, 6, 6))
        self.log_z = np.zeros((self.n_particles, 0))  # [P, M] a standing member's last road log-likelihood, else 0
        # [P, M, 2], [P, M, 2, 2] the members' fix-error states (road conditioning): the
        # error of each EKF's position, its covariance, and R, the covariance it relaxes to
        # (fix_cov_scale times the EKF's own, floored) as of the last update
        self.fe_mu = np.zeros((self.n_particles, 0, 2))
        self.fe_cov = np.zeros((self.n_particles, 0, 2, 2))
        self.fe_r = np.zeros((self.n_particles, 0, 2, 2))
        self.fe_m = np.zeros(0)  # [M] the variance of the map's offset each member's state holds (0: none) [m^2]
        self.sats = np.zeros(0, np.uint64)  # [M] bit mask of each member's satellites at its last update
        self.standing = np.zeros(0, bool)  # [M] the member stood still at its last update
        self.t_last = np.zeros(0)  # [M] the time of its last update [s]
        self.recovery = Recovery(config)  # the moves' and bursts' counts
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
        fix: FixInput | None = None,
    ) -> ExactStep:
        """Advance to ``t_s`` with the members' pseudo-ranges: :meth:`predict`, then :meth:`update`.

        ``vehicle_ids[V]``, ``prn[S]``, ``pr_m[V, S]`` (NaN = not measured),
        ``sat_ecef_m[S, 3]``, ``sigma_m[V, S]`` (noise std for the EKFs), ``valid[V, S]``;
        ``fix``: the same vehicles' fixes, in order (standing members, recovery: :meth:`update`).
        """
        self.predict(t_s, prn)
        return self.update(vehicle_ids, pr_m, sat_ecef_m, sigma_m, valid, fix=fix)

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
        its position: the steady-state effect of a constant bias, the fast filter's model),
        and that particle's stored road likelihoods (the ratio form's denominators, as the
        fast filter's stored pairs follow their ancestors), and its members' fix-error
        states (unshifted: the fix error is not the common error). ``sat_ecef_m[S, 3]``,
        ``sigma_m[M, S]`` (the stored members'; default 1 m) of this epoch.
        """
        anc = np.asarray(ancestor, dtype=int)
        new = np.asarray(bias_m, float)
        delta = new - self.bias_m[anc]  # [P, S]
        mean, cov = self.mean[anc], self.cov[anc]  # [P, M, 6], [P, M, 6, 6]
        if mean.shape[1]:
            m_map = bias_state_maps(self.frame, mean[:, :, [IX, IY]].mean(axis=0), sat_ecef_m, sigma_m)
            mean = shifted_means(mean, m_map, delta)
        self.bias_m = new
        self.mean, self.cov, self.log_z = mean, cov, self.log_z[anc]
        self.fe_mu, self.fe_cov, self.fe_r = self.fe_mu[anc], self.fe_cov[anc], self.fe_r[anc]
        self.log_w = np.full(self.n_particles, -np.log(self.n_particles))

    def update(
        self,
        vehicle_ids: Sequence[Hashable],
        pr_m: np.ndarray,
        sat_ecef_m: np.ndarray,
        sigma_m: np.ndarray,
        valid: np.ndarray | None = None,
        heading_deg: np.ndarray | None = None,
        fix: FixInput | None = None,
        fix_rows: np.ndarray | None = None,
    ) -> ExactStep:
        """The members' EKF updates, weights, estimate, resampling and recovery after :meth:`predict`.

        ``heading_deg[V]``: the members' directions of travel for the lane query (NaN:
        unknown; the fast filter's :attr:`FixInput.heading_deg`); None: ``fix``'s, else
        from each member's weighted-mean EKF velocity when faster than
        ``heading_min_speed_mps`` (one direction per vehicle, as the grouped lane query
        takes it). ``fix``: the vehicles' fixes as the fast filter takes them and
        ``fix_rows[V]`` the members' rows in it (default ``0..V-1``): with them the
        members standing still (:func:`.rbpf.pairs.standing_members`) enter in ratio form,
        the lane query gets their velocities, and recovery runs (its proposal is made at
        the fixes); without them no member stands and there is no recovery.
        """
        cfg = self.config
        ids = list(vehicle_ids)
        pr, ok, sig = self._measurements(ids, pr_m, sigma_m, valid)
        v = pr.shape[0]
        rows = np.arange(v) if fix_rows is None else np.asarray(fix_rows, int)
        if self._first and cfg.use_residual and v:
            self._condition_first(pr, sat_ecef_m, sig, ok)
        prev = self._stored_rows(ids)
        mean, cov, ll, log_z_prev = self._gnss_update(prev, np.where(ok, pr, 0.0), sat_ecef_m, sig, ok)
        kept = prev >= 0
        conditioning = cfg.road.enabled and cfg.road.conditioning
        standing = (standing_members(rows, fix, cfg.road.standing_speed_mps) if (fix is not None and conditioning)
                    else np.zeros(v, bool))
        sats = satellite_bits(ok, self.prn)
        fix_cov = None if fix is None or fix.cov_xy_m2 is None else np.asarray(fix.cov_xy_m2, float)[rows]
        m_now = self._map_variances(fix, rows, mean)
        fe_mu, fe_cov, fe_r = self._fix_errors(prev, cov, sats, fix_cov, self._map_decay(prev, fix, rows), m_now)
        head, vel = self._directions(heading_deg, fix, rows, mean, kept)
        # the members' positions under each particle: the EKF's minus its fix error (with
        # conditioning; without, the EKF's with its own covariance, as the fast filter's fix)
        pos = mean[:, :, [IX, IY]]
        cxy = cov[:, :, [IX, IY]][:, :, :, [IX, IY]]
        mu_post, cov_post = fe_mu, fe_cov
        log_z = np.zeros((self.n_particles, v))
        fit, oneway = np.nan, np.zeros(v, bool)
        if cfg.road.enabled and v:
            meas = self._road(pos - fe_mu, fe_cov, head, vel) if conditioning else self._road(pos, cxy, head, vel)
            fit = float(logsumexp(self.log_w + meas.log_lik.sum(axis=1))) / v  # under the weights before the update
            oneway = self._oneway(meas)
            if conditioning:  # a standing member: the ratio to its last update's likelihood
                ll += (meas.log_lik - log_z_prev).sum(axis=1)
                mu_post, cov_post = conditioned_fix_errors(fe_mu, fe_cov, meas)
                log_z = np.where(standing[None, :], meas.log_lik, 0.0)
            else:
                ll += meas.log_lik.sum(axis=1)
        # stored: the EKFs (the GNSS alone), a standing member's fix error unconditioned
        # (the parent of its conditioning), a moving one's conditioned
        st = standing[None, :, None]
        self._store(ids, mean, cov, log_z, standing, np.where(st, fe_mu, mu_post),
                    np.where(st[..., None], fe_cov, cov_post), fe_r, sats, m_now)
        self.log_w = normalise_log_weights(self.log_w + ll)
        ess = float(effective_sample_size(self.log_w))
        if conditioning and m_now is not None:  # the states hold fix error + map offset: the fix error's share
            a = fix_share(fe_r, m_now[None, :])
            xy, cov_xy, bias = self._estimate(pos - np.einsum("pvij,pvj->pvi", a, mu_post),
                                              fe_r - a @ (fe_r + m_now[None, :, None, None] * np.eye(2) - cov_post) @ a)
        elif conditioning:
            xy, cov_xy, bias = self._estimate(pos - mu_post, cov_post)
        else:
            xy, cov_xy, bias = self._estimate(pos, cxy)
        resampled = self._resample_if_needed()
        if fix is not None and v and Recovery.wanted(cfg):
            sig_all = self._stored_sigmas(sig)
            self._move(fix, rows, sat_ecef_m, sig_all, standing & heading_unknown(cfg, rows, fix) & ~oneway, head, vel)
            self._inject(fix, rows, sat_ecef_m, sig_all, fit)
        return ExactStep(xy, bias, ess, bool(resampled), cov_xy)

    # -- the update's parts -------------------------------------------------------------
    def _measurements(self, ids: list, pr_m, sigma_m, valid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(pr[V, S], ok[V, S], sigma[V, S])`` of an update, checked against the satellites."""
        pr = np.atleast_2d(np.asarray(pr_m, float))
        v, s = pr.shape
        if len(ids) != v or len(self.prn) != s:
            raise IclError("exact RBPF: vehicle_ids/prn do not match pr_m's shape [V, S]")
        ok = np.isfinite(pr) if valid is None else (np.asarray(valid, bool) & np.isfinite(pr))
        return pr, ok, np.broadcast_to(np.asarray(sigma_m, float), (v, s))

    def _condition_first(self, pr, sat_ecef_m, sig, ok) -> None:
        """The first step's particles from prior x residual likelihood of its epoch (as the fast filter)."""
        wls = wls_fix(pr, sat_ecef_m, self.frame, sigma_m=sig, valid=ok)
        fi = fix_input_from_receiver(wls, self.prn, pr_m=pr, sat_ecef_m=sat_ecef_m, frame=self.frame, sigma_m=sig,
                                     valid=ok)
        a = fi.resid_a.sum(axis=0)
        b = np.einsum("vst,vt->s", fi.resid_a, fi.resid_nu_m)
        self.bias_m = condition_prior(self.bias_m[None], self._prior, a[None], b[None])[0]

    def _gnss_update(self, prev: np.ndarray, pr0, sat_ecef_m, sig, ok):
        """The members' EKFs predicted and updated with ``pr - C_p`` (a stored member,
        ``prev[V]`` its stored column (:meth:`_stored_rows`), kept for ``state_memory_s``
        since its last update, predicted over the time since it), a new member started
        from its WLS fix. Returns ``(mean [P, V, 6], cov [P, V, 6, 6], ll [P], log_z_prev
        [P, V])``: ``ll`` the innovation
        log-likelihood (``use_residual``, else 0), ``log_z_prev`` a member's stored road
        likelihood when it stood at its last update (the ratio's denominator), else 0."""
        cfg = self.config
        p, (v, s) = self.n_particles, pr0.shape
        kept = prev >= 0
        mean, cov = np.empty((p, v, 6)), np.empty((p, v, 6, 6))
        ll, log_z_prev = np.zeros(p), np.zeros((p, v))
        if kept.any():
            kv, src = np.flatnonzero(kept), prev[kept]
            nk = len(kv)
            dt = np.repeat((self._t_s - self.t_last[src])[None, :], p, axis=0).ravel()
            m, c = kf_predict(self.mean[:, src].reshape(-1, 6), self.cov[:, src].reshape(-1, 6, 6), dt, self.motion)
            prc = (pr0[None, kv, :] - self.bias_m[:, None, :]).reshape(p * nk, s)
            okn = np.broadcast_to(ok[None, kv], (p, nk, s)).reshape(p * nk, s)
            sgn = np.broadcast_to(sig[None, kv], (p, nk, s)).reshape(p * nk, s)
            up = kf_update(m, c, prc, sat_ecef_m, self.frame, sgn, okn)
            mean[:, kv] = up.mean.reshape(p, nk, 6)
            cov[:, kv] = up.cov.reshape(p, nk, 6, 6)
            if cfg.use_residual:
                ll += up.loglik.reshape(p, nk).sum(axis=1)
            log_z_prev[:, kv] = np.where(self.standing[src][None, :], self.log_z[:, src], 0.0)
        if (~kept).any():
            nv = np.flatnonzero(~kept)
            mean[:, nv], cov[:, nv] = self._init_members(pr0[nv], sat_ecef_m, sig[nv], ok[nv])
        return mean, cov, ll, log_z_prev

    def _map_variances(self, fix, rows: np.ndarray, mean: np.ndarray) -> np.ndarray | None:
        """``M [V]`` the map's variance the members' states hold (the fast filter's
        :func:`.rbpf.pairs.held_map_variances`, this filter's members at their fixes, or
        at the EKFs' mean positions without fixes), or None when they hold none."""
        if held_map_variance(self.config) <= 0.0 or not self.config.road.conditioning:
            return None
        v = mean.shape[1]
        if fix is not None:
            xy = np.asarray(fix.xy_m, float)[rows]
        else:
            xy = np.einsum("p,pvk->vk", np.exp(self.log_w), mean[:, :, [IX, IY]])
        return held_map_variances(self.config, np.zeros(v, int), xy, self.lane_map)

    def _map_decay(self, prev: np.ndarray, fix, rows: np.ndarray) -> np.ndarray | None:
        """``rho_map [V]`` of the map's offset the members' states hold (the fast filter's
        :func:`.rbpf.pairs.map_error_decay`, by the distance driven since their last
        update), or None when the states do not hold it."""
        if held_map_variance(self.config) <= 0.0:
            return None
        kept = prev >= 0
        rho = np.zeros(prev.size)
        if fix is not None and kept.any():
            age = self._t_s - self.t_last[prev[kept]]
            rho[kept] = map_error_decay(age, rows[kept], fix, self.config)
        return rho

    def _fix_errors(self, prev: np.ndarray, cov: np.ndarray, sats: np.ndarray, fix_cov: np.ndarray | None = None,
                    rho_map: np.ndarray | None = None, m_now: np.ndarray | None = None):
        """The members' fix-error states predicted to this update: ``(mu [P, V, 2], cov [P,
        V, 2, 2], R [P, V, 2, 2])``, the fast filter's model (:meth:`.rbpf.PairStore.predicted`)
        per particle. ``R`` is the covariance of the EKF's position error,
        ``fix_cov_scale`` times the covariance its receiver reports, ``fix_cov[V, 2, 2]``
        (the members' fixes: what the setting was measured against, and the fast filter's
        ``R``), else times the EKF's own (``cov[P, V, 6, 6]``, this update's), floored at
        ``min_cross_sigma_m`` (:func:`.rbpf.pairs.fix_error_covariance`). The two differ
        in a run: the receivers update at every GNSS epoch (10 Hz), the filters' EKFs at
        every update (2 Hz), and both take the carrier-smoothed pseudo-ranges, correlated
        over minutes, as white noise, so the receivers report a smaller covariance for an
        error about as large. A stored
        member's state decays as its fix error decorrelates, ``rho = exp(-dt /
        fix_error_tau_s)`` over the time since its last update (0 when its satellites
        changed, ``sats[V]`` against the stored masks): ``mu <- rho mu``, its covariance
        relaxes to ``R`` relative to ``R`` then (:func:`.rbpf.pairs.rescaled_covariance`);
        a new member starts at ``mu = 0``, ``cov = R``. With ``rho_map[V]`` the states hold
        the map's offset too, of variance ``m_now[V]`` (:func:`.rbpf.pairs.held_map_prediction`):
        a new member starts at ``R + M I``, a stored one decays by ``gamma``."""
        p, v = cov.shape[:2]
        reported = cov[:, :, [IX, IY]][:, :, :, [IX, IY]] if fix_cov is None else np.broadcast_to(fix_cov, (p, v, 2, 2))
        r_now = fix_error_covariance(reported, self.config)
        held = rho_map is not None and m_now is not None
        mu, fcov = np.zeros((p, v, 2)), r_now + (m_now[None, :, None, None] * np.eye(2) if held else 0.0)
        kept = prev >= 0
        if kept.any():
            kv, src = np.flatnonzero(kept), prev[kept]
            rho = fix_error_decay(self._t_s - self.t_last[src], self.sats[src] == sats[kv], self.config)  # [nk]
            flat = (p * kv.size, 2, 2)
            args = (self.fe_cov[:, src].reshape(flat), self.fe_r[:, src].reshape(flat), r_now[:, kv].reshape(flat))
            if held:
                gamma, c = held_map_prediction(*args, np.tile(self.fe_m[src], p), np.tile(m_now[kv], p),
                                               np.tile(rho, p), np.tile(rho_map[kv], p))
                fcov[:, kv] = c.reshape(p, kv.size, 2, 2)
                mu[:, kv] = np.einsum("pvij,pvj->pvi", gamma.reshape(p, kv.size, 2, 2), self.fe_mu[:, src])
            else:
                mu[:, kv] = rho[None, :, None] * self.fe_mu[:, src]
                fcov[:, kv] = rescaled_covariance(*args, np.tile(rho, p)).reshape(p, kv.size, 2, 2)
        return mu, fcov, r_now

    def _stored_rows(self, ids: list) -> np.ndarray:
        """``[V]`` each member's column in the stored states (-1: new, or kept longer than
        ``state_memory_s``)."""
        old = {k: j for j, k in enumerate(self.members)}
        prev = np.array([old.get(k, -1) for k in ids], dtype=int)
        if prev.size and self._t_s is not None:
            age = self._t_s - self.t_last[np.maximum(prev, 0)] if len(self.t_last) else np.zeros(prev.size)
            prev = np.where((prev >= 0) & (age <= self.config.road.state_memory_s), prev, -1)
        return prev

    def _store(self, ids: list, mean, cov, log_z, standing, fe_mu, fe_cov, fe_r, sats, fe_m=None) -> None:
        """Store this update's members (first, in their order) and after them the stored
        members that missed it, for ``state_memory_s`` since their last update."""
        now = self._t_s
        here = set(ids)
        rest = [j for j, k in enumerate(self.members)
                if k not in here and now - self.t_last[j] <= self.config.road.state_memory_s]
        self.members = ids + [self.members[j] for j in rest]
        self.mean = np.concatenate([mean, self.mean[:, rest]], axis=1)
        self.cov = np.concatenate([cov, self.cov[:, rest]], axis=1)
        self.log_z = np.concatenate([log_z, self.log_z[:, rest]], axis=1)
        self.fe_mu = np.concatenate([fe_mu, self.fe_mu[:, rest]], axis=1)
        self.fe_cov = np.concatenate([fe_cov, self.fe_cov[:, rest]], axis=1)
        self.fe_r = np.concatenate([fe_r, self.fe_r[:, rest]], axis=1)
        self.fe_m = np.r_[np.zeros(len(ids)) if fe_m is None else np.asarray(fe_m, float), self.fe_m[rest]]
        self.sats = np.r_[np.asarray(sats, np.uint64), self.sats[rest]]
        self.standing = np.r_[np.asarray(standing, bool), self.standing[rest]]
        self.t_last = np.r_[np.full(len(ids), now), self.t_last[rest]]

    def _stored_sigmas(self, sig) -> np.ndarray:
        """``[M, S]`` the stored members' pseudo-range sigmas: this update's (its members
        are the first rows), 1 m for those that missed it."""
        m, (v, s) = len(self.members), sig.shape
        return np.concatenate([sig, np.ones((m - v, s))], axis=0)

    def _directions(self, heading_deg, fix, rows, mean, kept):
        """The lane query's directions: ``(heading [P, V] or None, vel [1, V, 2] or None)``
        (as the fast filter's :func:`.rbpf.road.measure_road` takes them)."""
        cfg = self.config
        if not cfg.road.use_heading:
            return None, None
        p, v = mean.shape[:2]
        vel = None
        if fix is not None and fix.vel_mps is not None:
            vel = np.nan_to_num(np.asarray(fix.vel_mps, float)[rows])[None, :, :]
        if heading_deg is None and fix is not None and fix.heading_deg is not None:
            heading_deg = np.asarray(fix.heading_deg, float)[rows]
        if heading_deg is not None:
            head = np.asarray(heading_deg, float).reshape(v)
        elif vel is not None:
            return None, vel
        else:
            ve = np.einsum("p,pvk->vk", np.exp(self.log_w), mean[:, :, [IVX, IVY]])
            fast = np.hypot(ve[:, 0], ve[:, 1]) > cfg.road.heading_min_speed_mps
            head = np.where(fast & kept, np.degrees(np.arctan2(ve[:, 0], ve[:, 1])) % 360.0, np.nan)
        return np.broadcast_to(head[None, :], (p, v)), vel

    def _road(self, xy_m, cov_m2, head, vel):
        """The road measurement of every particle's member positions ``xy_m[P, V, 2]`` with
        their covariances ``cov_m2[P, V, 2, 2]`` (with road conditioning: of the fix-error
        states, floored there, and the likelihood's floor only numerical, as the fast
        filter's :func:`.rbpf.road.measure_road`)."""
        cfg = self.config
        v = xy_m.shape[1]
        settings = road_settings(cfg)
        if cfg.road.conditioning:
            settings["min_sigma_m"] = NUMERICAL_MIN_SIGMA_M
            settings["map_sigma_m"] = likelihood_map_sigma(cfg)  # (0 when the states hold the map's error)
        return road_measurement(self.lane_map, xy_m[:, :, 0], xy_m[:, :, 1], cov_m2, heading_deg=head, vel_mps=vel,
                                group=np.arange(v)[None, :], **settings)

    def _oneway(self, meas) -> np.ndarray:
        """``[V]`` members matched to a one-way street under every particle (one direction to match)."""
        one = np.asarray(self.lane_map.oneway, bool) if hasattr(self.lane_map, "oneway") else None
        if meas.lane is None or one is None:
            return np.zeros(meas.log_lik.shape[1], bool)
        lane = np.asarray(meas.lane)
        return np.where(lane >= 0, one[np.maximum(lane, 0)], False).all(axis=0)

    def _estimate(self, pos, cxy):
        """``(xy [V, 2], cov_xy [V, 2, 2], bias [S])``: the weighted means of the particles'
        positions ``pos[P, V, 2]`` and the positions' covariance (the particles' spread
        plus the mean of their covariances ``cxy[P, V, 2, 2]``)."""
        w = np.exp(self.log_w)
        xy = np.einsum("p,pvk->vk", w, pos)
        dev = pos - xy[None]
        cov_xy = np.einsum("p,pvi,pvj->vij", w, dev, dev) + np.einsum("p,pvij->vij", w, cxy)
        return xy, cov_xy, w @ self.bias_m

    def _resample_if_needed(self) -> bool:
        """Systematic resampling when ESS < threshold; the EKF states and stored road likelihoods follow."""
        p = self.n_particles
        if effective_sample_size(self.log_w) >= self.config.resample_ess_fraction * p:
            return False
        idx = draw_ancestors(self.log_w[None], self.rng)[0]
        self._take(idx)
        self.log_w = np.full(p, -np.log(p))
        return True

    def _take(self, idx: np.ndarray) -> None:
        self.bias_m, self.mean, self.cov, self.log_z = self.bias_m[idx], self.mean[idx], self.cov[idx], self.log_z[idx]
        self.fe_mu, self.fe_cov, self.fe_r = self.fe_mu[idx], self.fe_cov[idx], self.fe_r[idx]

    # -- recovery (the fast filter's moves, :mod:`.rbpf.recovery`) -----------------------
    def _move(self, fix, rows, sat_ecef_m, sig_all, ambiguous, head, vel) -> None:
        """The Metropolis-Hastings move of :meth:`.rbpf.Recovery.move` when every member
        of this update stands still with its direction unknown (``ambiguous[V]``): target
        ``N(C; 0, diag(prior_sigma^2)) prod_i L_i(C)``, ``L_i`` member i's road likelihood
        of its stored EKF less its stored (unconditioned) fix error; proposal ``C' = C + G+ d`` (the same steps and
        draws); under ``C'`` each member's EKF mean moves by its bias-to-state map (as
        :meth:`import_particles`). Accepted particles take ``C'``, the moved means and
        their likelihoods (the next ratio's denominators)."""
        cfg = self.config
        v, s, p = len(rows), len(self.prn), self.n_particles
        if cfg.recovery.fraction <= 0 or s == 0 or not np.all(ambiguous):
            return
        ginv = self._map_inverse(fix, rows)
        z, u_kind, u_pick, u, u_acc = move_draws(self.rng, 1, p)
        d = proposal_steps(cfg, self.lane_map, np.asarray(fix.xy_m, float)[rows], np.zeros(1, int), z, u_kind, u_pick)
        cur = self.bias_m
        prop = cur + d[0] @ ginv.T  # [P, S]
        m_map = bias_state_maps(self.frame, self._member_xy(v), sat_ecef_m, sig_all[:v])
        moved = shifted_means(self.mean[:, :v], m_map, prop - cur)
        xy = moved[:, :, [IX, IY]]
        if cfg.road.conditioning:  # (standing members, hence the move, need conditioning)
            meas = self._road(xy - self.fe_mu[:, :v], self.fe_cov[:, :v], head, vel)
        else:
            meas = self._road(xy, self.cov[:, :v][:, :, [IX, IY]][:, :, :, [IX, IY]], head, vel)
        log_ratio = prior_log_ratio(prop, cur, self._prior) + (meas.log_lik - self.log_z[:, :v]).sum(axis=1)
        take, acc = move_accepted(cfg.recovery.fraction, u[0], u_acc[0], log_ratio)
        self.bias_m = np.where(acc[:, None], prop, cur)
        self.mean[:, :v] = np.where(acc[:, None, None], moved, self.mean[:, :v])
        self.log_z[:, :v] = np.where(acc[:, None], meas.log_lik, self.log_z[:, :v])
        self.recovery.moves += int(take.sum())
        self.recovery.accepted += int(acc.sum())

    def _inject(self, fix, rows, sat_ecef_m, sig_all, fit: float) -> None:
        """The burst of :meth:`.rbpf.Recovery.inject` when the fit collapsed for
        ``recovery.updates`` updates: the lowest-weight ``burst_fraction`` of the particles
        become ``C_a + G+ d`` (ancestors ``a`` systematic by weight, ``d ~ N(0,
        burst_sigma_m^2 I_2)``), with the jump model's importance weight; they take their
        ancestors' EKFs shifted by each member's bias-to-state map, their stored
        likelihoods and fix-error states."""
        cfg = self.config
        p, s = self.n_particles, len(self.prn)
        # a filter of fewer members than recovery.burst_min_members does not burst (as the fast one's)
        members = np.zeros(1, int) if len(rows) >= cfg.recovery.burst_min_members else np.zeros(0, int)
        burst = self.recovery.bursting(1, members, np.array([fit]))
        m = int(round(cfg.recovery.burst_fraction * p))
        if not burst[0] or m == 0 or s == 0:
            return
        ginv = self._map_inverse(fix, rows)
        u = self.rng.random(1)
        d = self.rng.standard_normal((m, 2))
        lw = self.log_w
        slots = np.argsort(lw, kind="stable")[:m]  # the lowest weights
        anc = systematic_draws(lw[None], np.array([m]), u)
        shift = (d * cfg.recovery.burst_sigma_m) @ ginv.T  # [m, S]
        m_map = bias_state_maps(self.frame, self._member_xy(len(self.members)), sat_ecef_m, sig_all)
        self.bias_m[slots] = self.bias_m[anc] + shift
        self.mean[slots] = shifted_means(self.mean[anc], m_map, shift)
        self.cov[slots], self.log_z[slots] = self.cov[anc], self.log_z[anc]
        self.fe_mu[slots], self.fe_cov[slots], self.fe_r[slots] = self.fe_mu[anc], self.fe_cov[anc], self.fe_r[anc]
        log_iw = jump_log_weight(cfg.recovery.jump_probability, m / p)
        self.log_w = self.log_w.copy()
        self.log_w[slots] = logsumexp(lw) - np.log(p) + log_iw
        self.log_w = normalise_log_weights(self.log_w)

    def _map_inverse(self, fix, rows) -> np.ndarray:
        """``[S, 2]`` the minimum-norm inverse of the members' mean bias-to-position map (at their fixes)."""
        v = len(rows)
        return mean_map_inverse(fix, np.zeros(v, int), np.asarray(rows, int), 1, len(self.prn), np.zeros(1, int))[0]

    def _member_xy(self, n: int) -> np.ndarray:
        """``[n, 2]`` the first ``n`` stored members' weighted-mean EKF positions (where their maps are taken)."""
        return np.einsum("p,pvk->vk", np.exp(self.log_w), self.mean[:, :n][:, :, [IX, IY]])


def bias_state_maps(frame, xy_m: np.ndarray, sat_ecef_m: np.ndarray, sigma_m=None) -> np.ndarray:
    """``[M, 3, S]`` the bias-to-state maps (x, y and clock rows of the WLS map) of
    receivers at ``xy_m[M, 2]`` (on the ground), ``sigma_m[M, S]`` their pseudo-range
    sigmas (default 1 m): how much a constant bias moves each one's EKF in steady state."""
    v = xy_m.shape[0]
    sat = broadcast_satellites(sat_ecef_m, v)
    _rho, _u, hxy, _b, _lon, _lat, _ = receiver_geometry(frame, xy_m[:, 0], xy_m[:, 1],
                                                         np.full(v, frame.ground_height_m), sat)
    sig = np.broadcast_to(np.asarray(1.0 if sigma_m is None else sigma_m, float), hxy.shape[:2])
    return np.nan_to_num(bias_to_state_map(hxy, sig, np.ones(hxy.shape[:2], bool)))


def shifted_means(mean: np.ndarray, m_map: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """EKF means ``mean[P, M, 6]`` after the particles' common errors changed by
    ``delta[P, S]``: x, y and clock move by ``-m_map[M, 3, S] @ delta`` (a copy)."""
    shift = np.einsum("vks,ps->pvk", m_map, delta)  # [P, M, 3]
    out = np.array(mean, float, copy=True)
    out[:, :, IX] -= shift[..., 0]
    out[:, :, IY] -= shift[..., 1]
    out[:, :, IB] -= shift[..., 2]
    return out


def conditioned_fix_errors(mu: np.ndarray, cov: np.ndarray, meas) -> tuple[np.ndarray, np.ndarray]:
    """Fix-error states ``mu[P, V, 2]``, ``cov[P, V, 2, 2]`` conditioned, per particle, on
    their positions being inside their lanes (``meas`` the road measurement of ``xy -
    mu`` with ``cov``): the position moves by ``meas.shift_m``, so ``mu -= shift_m``;
    ``cov += cov n n^T cov (ratio - 1)/s^2``. The fast filter's update
    (:func:`..state_kernels.condition_pairs`) with each particle's own gain instead of
    the weighted mean of them (its shared covariance)."""
    mu_post = mu - meas.shift_m
    ph = np.einsum("pvij,pvj->pvi", cov, meas.normal)  # [P, V, 2]
    coef = (meas.var_ratio - 1.0) / meas.sigma_m**2
    out = cov + np.einsum("pvi,pvj->pvij", ph, ph) * coef[..., None, None]
    return mu_post, 0.5 * (out + np.swapaxes(out, -1, -2))
