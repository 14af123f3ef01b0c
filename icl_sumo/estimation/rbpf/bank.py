"""Fast Rao-Blackwellized particle filters for cooperative map matching, batched.

Many RBPFs run at once (decentralized CMM: one per connected vehicle; centralized: one
per connected component). Filter ``f`` holds ``P`` particles over the common pseudo-range
errors of the visible satellites, ``bias_m[f, p, s]`` [m], and normalised log-weights
``log_w[f, p]``. Satellite columns are keyed by PRN and shared by all filters of a bank,
so particles are plain common-error vectors that can be exchanged between filters (ICL
fusion) without any alignment.

The vehicle states are not carried per particle. This is the *steady-state projection*
(DESIGN.md): conditioned on particle ``p``, vehicle ``i``'s Kalman-filter position is its
own receiver fix minus the effect of the bias hypothesis,

    xy_i(p) = xy_i - G_i @ C_p,        cov = cov_xy_i,

with ``G_i = bias_to_xy[i]`` (2 x S), the map of a constant pseudo-range bias onto the
position of the vehicle's own filter. The fix of a vehicle is computed once per step (by
its own receiver) and shared by every filter the vehicle belongs to. Vehicles therefore
join, leave or stop without any per-filter state: a filter's members are just the
``(filter, vehicle)`` pairs given to :meth:`FastRbpfBank.update` that step.

Weights (log space, per filter, summed over members):

- road likelihood (:mod:`.mapmatch`): log max(P(inside lane | xy_i(p), cov_xy_i), floor);
- optionally the pseudo-range residual likelihood, the part of the innovation likelihood
  that the projection keeps: with ``A_i = W_i - W_i H_i (H_i^T W_i H_i)^-1 H_i^T W_i``
  (``W = diag(1/sigma^2)``, ``H`` the geometry for x, y, clock) and any pre-fit residual
  ``nu_i`` (innovation), ``log L = -1/2 (nu_i - C_p)^T A_i (nu_i - C_p)``. ``A_i``
  annihilates the geometry's column space, so this only sees the part of ``C`` that does
  not move the vehicle's position. Members' quadratics add up, so the cost per filter is
  ``P * S^2`` whatever the member count.

Resampling is systematic, per filter, when ESS < ``resample_ess_fraction * P``.

Random numbers are drawn in a fixed order (new satellites, new filters, random walk,
resampling) with fixed shapes, so that a bank of one filter consumes the generator exactly
like :class:`icl_sumo.estimation.rbpf_exact.ExactRbpf`; seeded runs are bit-reproducible.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Hashable, Sequence

import numpy as np
from scipy.special import logsumexp

from ...errors import IclError
from ...gnss.solution import IB, IX, IY, kf_update
from ..config import EstimationConfig
from ..mapmatch import (
    RoadMeasurement,
    road_log_likelihood,
    road_measurement,
    road_settings,
)
from ..state_kernels import (
    compact_rows,
    condition_pairs,
    condition_pairs_numpy,
    gather_particles,
    pair_moments,
    pair_slots,
    predicted_states,
)

#: With road conditioning the cross-lane floor ``min_cross_sigma_m`` bounds the members'
#: fix-error state (:func:`floor_covariance`, so the state absorbs it); the likelihood's
#: own floor is then only numerical.
NUMERICAL_MIN_SIGMA_M = 0.05


# ---------------------------------------------------------------------------------------
# inputs
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FixInput:
    """The step's per-vehicle receiver fixes, columns in the order of ``prn``.

    Attributes
    ----------
    prn: ``[S]`` int, satellites of the step (union over the vehicles).
    xy_m: ``[V, 2]`` each vehicle's own fix, network metres.
    cov_xy_m2: ``[V, 2, 2]`` its position covariance (non-common errors only).
    bias_to_xy: ``[V, 2, S]`` d(fix position)/d(common bias) (zero column = not tracked).
    resid_a: ``[V, S, S]`` optional residual information matrix ``A_i`` (1/m^2).
    resid_nu_m: ``[V, S]`` optional pre-fit residual (innovation) ``nu_i`` [m].
    vel_mps: ``[V, 2]`` optional velocity of the fix (network x/y, m/s; NaN = unknown),
        for the direction-of-travel test of the road likelihood.
    vehicle_key: ``[V]`` uint64 a key per vehicle that stays the same from epoch to epoch
        (a hash of its id), so that a filter finds its members' road-conditioned states
        again; None = the row index (only for a fixed set of vehicles: road conditioning
        refuses it when the number of vehicles changes, and cannot tell when one vehicle
        takes another's row, so pass keys whenever vehicles come and go).
    heading_deg: ``[V]`` optional direction of travel (0 = north, clockwise; NaN =
        unknown) for the lane query; without it the direction is that of ``vel_mps`` when
        the vehicle is fast enough. The runner gives each vehicle the last direction it
        knew, so a car queued after driving keeps its direction.
    prior_sigma_m: ``[S]`` optional 1-sigma prior of each satellite's common error (the
        receivers' error budget, :attr:`GnssObservation.common_sigma_m`); None: the scalar
        ``estimation.prior_sigma_m``.
    """

    prn: np.ndarray
    xy_m: np.ndarray
    cov_xy_m2: np.ndarray
    bias_to_xy: np.ndarray
    resid_a: np.ndarray | None = None
    resid_nu_m: np.ndarray | None = None
    vel_mps: np.ndarray | None = None
    vehicle_key: np.ndarray | None = None
    heading_deg: np.ndarray | None = None
    prior_sigma_m: np.ndarray | None = None

    @property
    def keys(self) -> np.ndarray:
        """``[V]`` uint64 vehicle keys (:attr:`vehicle_key`, or the row index)."""
        if self.vehicle_key is None:
            return np.arange(self.n_vehicles, dtype=np.uint64)
        return np.asarray(self.vehicle_key, dtype=np.uint64)

    @property
    def n_vehicles(self) -> int:
        return int(np.asarray(self.xy_m).shape[0])

    def take(self, idx: np.ndarray) -> "FixInput":
        """The fixes of vehicles ``idx`` (same satellites)."""
        idx = np.asarray(idx, int)
        return FixInput(
            self.prn,
            np.asarray(self.xy_m)[idx],
            np.asarray(self.cov_xy_m2)[idx],
            np.asarray(self.bias_to_xy)[idx],
            None if self.resid_a is None else np.asarray(self.resid_a)[idx],
            None if self.resid_nu_m is None else np.asarray(self.resid_nu_m)[idx],
            None if self.vel_mps is None else np.asarray(self.vel_mps)[idx],
            self.keys[idx],
            None if self.heading_deg is None else np.asarray(self.heading_deg)[idx],
            self.prior_sigma_m,
        )


def residual_information(h_xyb: np.ndarray, sigma_m: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """``A = W - W H (H^T W H)^+ H^T W`` per vehicle, ``[V, S, S]`` (1/m^2).

    ``h_xyb[V, S, k]``: geometry columns for the solved unknowns (x, y, clock; for the
    6-state EKF ``h[..., [0, 2, 4]]``); ``sigma_m[V, S]``: pseudo-range std; ``valid[V,
    S]``: used satellites (others get zero weight). Pseudo-inverse, so a vehicle with too
    few satellites gives a (near) zero matrix instead of failing.
    """
    h = np.asarray(h_xyb, float)
    w = 1.0 / np.square(np.asarray(sigma_m, float))
    if valid is not None:
        w = np.where(np.asarray(valid, bool), w, 0.0)
    wh = w[..., :, None] * h  # [V, S, k]
    n = np.swapaxes(h, -1, -2) @ wh  # [V, k, k]
    ninv = np.linalg.pinv(n)
    a = -(wh @ ninv @ np.swapaxes(wh, -1, -2))
    idx = np.arange(h.shape[-2])
    a[..., idx, idx] += w
    return 0.5 * (a + np.swapaxes(a, -1, -2))


# ---------------------------------------------------------------------------------------
# small vectorised helpers (shared with the exact filter)
# ---------------------------------------------------------------------------------------
def normalise_log_weights(log_w: np.ndarray) -> np.ndarray:
    """Subtract the log-sum-exp over the last axis (particles). ``[..., P]``."""
    return log_w - logsumexp(log_w, axis=-1, keepdims=True)


def effective_sample_size(log_w: np.ndarray) -> np.ndarray:
    """ESS = 1 / sum w^2 of normalised log-weights ``[..., P]`` -> ``[...]`` in [1, P]."""
    w = np.exp(log_w)
    return 1.0 / np.sum(w * w, axis=-1)


def systematic_resample(log_w: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Systematic resampling of many filters at once.

    ``log_w[F, P]`` normalised log-weights, ``u[F]`` uniforms in [0, 1). Returns ancestor
    indices ``[F, P]`` (sorted within each row). One flat ``searchsorted`` over the rows
    offset by their index.
    """
    f, p = log_w.shape
    cw = np.cumsum(np.exp(log_w), axis=1)
    cw /= cw[:, -1:]
    off = np.arange(f, dtype=float)[:, None]
    pos = (np.asarray(u, float)[:, None] + np.arange(p)) / p
    idx = np.searchsorted((cw + off).ravel(), (pos + off).ravel(), side="right")
    idx = idx.reshape(f, p) - (np.arange(f) * p)[:, None]
    return np.clip(idx, 0, p - 1)


def systematic_indices(log_w: np.ndarray, n: int, u: float) -> np.ndarray:
    """``n`` systematic draws (sorted particle indices) from one filter's normalised
    log-weights ``log_w[P]`` with the uniform ``u`` in [0, 1)."""
    cw = np.cumsum(np.exp(np.asarray(log_w, float)))
    cw /= cw[-1]
    pos = (float(u) + np.arange(int(n))) / max(int(n), 1)
    return np.clip(np.searchsorted(cw, pos, side="right"), 0, len(cw) - 1)


def _systematic_draws(log_w: np.ndarray, n: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``n[F]`` systematic draws from each of the filters' normalised log-weights ``log_w[F,
    P]`` with the uniforms ``u[F]``, flat ``[sum n]`` (filter by filter, each sorted): row
    by row what :func:`systematic_indices` gives, without a loop over the filters (a
    comparison count instead of a search, so no row offsets round the cumulative sums)."""
    f, p = log_w.shape
    cw = np.cumsum(np.exp(log_w), axis=1)
    cw /= cw[:, -1:]
    n = np.asarray(n, int)
    t = np.repeat(np.arange(f), n)
    k = np.arange(t.size) - np.repeat(np.cumsum(n) - n, n)
    pos = (np.asarray(u, float)[t] + k) / np.maximum(n, 1)[t]
    idx = np.empty(t.size, dtype=np.int64)
    for b0 in range(0, t.size, 4096):  # [block, P] comparisons stay small
        sl = slice(b0, b0 + 4096)
        idx[sl] = (cw[t[sl]] <= pos[sl, None]).sum(axis=1)  # searchsorted(side="right")
    return np.clip(idx, 0, p - 1)


def predict_bias(bias_m: np.ndarray, dt_s: float, config, rng: np.random.Generator) -> np.ndarray:
    """The common-error prediction shared by the fast and the exact filter, ``[..., S]``."""
    dt = max(float(dt_s), 0.0)
    out = bias_m
    if config.bias_tau_s > 0.0 and out.size:
        out = out * np.exp(-dt / config.bias_tau_s)
    sig = config.random_walk_sigma_mps * np.sqrt(dt)
    if sig > 0.0 and out.size:
        out = out + sig * rng.standard_normal(out.shape)
    return out


def prior_sigmas(prn: np.ndarray, prior_sigma_m, default_m: float) -> np.ndarray:
    """``[S]`` the prior 1-sigma of satellites ``prn[S]``: ``prior_sigma_m[S]`` (e.g. the
    receivers' error budget) where it is a positive number, else ``default_m``
    (``estimation.prior_sigma_m``); None: ``default_m`` for all."""
    out = np.full(np.size(prn), float(default_m))
    if prior_sigma_m is not None:
        given = np.asarray(prior_sigma_m, float).ravel()
        if given.size != out.size:
            raise IclError(f"{given.size} prior sigmas for {out.size} satellites; fix: one per satellite")
        ok = np.isfinite(given) & (given > 0.0)
        out[ok] = given[ok]
    return out


def condition_prior(bias_m: np.ndarray, prior_sigma_m, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Turn prior draws into draws from prior x residual likelihood (a Gaussian).

    ``bias_m[n, P, S]`` were drawn as ``prior_sigma * z`` (z standard normal;
    ``prior_sigma_m`` a scalar or ``[S]``); ``a[n, S, S]`` and ``b[n, S]`` are the summed
    residual information ``sum_i A_i`` and ``sum_i A_i nu_i`` of each filter's members. The
    posterior is ``N(mu, Sigma)`` with ``Sigma^-1 = diag(1 / sigma^2) + a`` and ``mu = Sigma
    b``; returns ``mu + L z`` with ``L L^T = Sigma``. Used when a filter starts, so that its
    particles are spread only along the directions the pseudo-ranges cannot see (the ones
    the road constraints resolve), instead of collapsing onto one prior draw at the first
    residual update.
    """
    sig = np.broadcast_to(np.asarray(prior_sigma_m, float), np.shape(bias_m)[-1:])  # [S] (a scalar: one for all)
    z = np.asarray(bias_m, float) / sig
    s = z.shape[-1]
    prec = np.asarray(a, float) + np.eye(s) / np.square(sig)
    cov = np.linalg.inv(prec)
    cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
    mu = np.einsum("nst,nt->ns", cov, np.asarray(b, float))
    chol = np.linalg.cholesky(cov)
    return mu[:, None, :] + np.einsum("nst,npt->nps", chol, z)


def condition_new_columns(bias_m: np.ndarray, new: np.ndarray, prior_sigma_m, a: np.ndarray,
                          b: np.ndarray) -> np.ndarray:
    """Redraw the columns ``new[S]`` of particles ``bias_m[n, P, S]`` (drawn as ``prior_sigma *
    z``) from their conditional given the particle's other columns ``o``: with the residual
    information of each filter's members summed, ``a[n, S, S]`` and ``b[n, S]``, and the
    prior ``N(0, diag(prior_sigma^2))`` (``prior_sigma_m``: a scalar or ``[S]``), the new
    columns are ``N(m, L^-1)`` with ``L = a_nn + diag(1 / sigma_n^2)``, ``m = L^-1 (b_n -
    a_no C_o)``; returns ``m + chol(L^-1) z`` (the same z: no new random numbers). Used when
    a satellite rises: the particles' positions then stay where the residuals put them
    instead of moving by a prior draw.
    """
    out = np.array(bias_m, float)
    n = np.asarray(new, bool)
    if not n.any():
        return out
    o = ~n
    sig = np.broadcast_to(np.asarray(prior_sigma_m, float), n.shape)[n]  # [N] (a scalar: the same for all)
    z = out[..., n] / sig  # [n, P, N]
    ann = a[:, n][:, :, n] + np.eye(int(n.sum())) / np.square(sig)  # [n, N, N]
    ano = a[:, n][:, :, o]  # [n, N, O]
    cov = np.linalg.inv(ann)
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    rhs = b[:, n][:, None, :] - np.einsum("fno,fpo->fpn", ano, out[..., o])  # [n, P, N]
    mean = np.einsum("fmn,fpn->fpm", cov, rhs)
    chol = np.linalg.cholesky(cov)
    out[..., n] = mean + np.einsum("fmn,fpn->fpm", chol, z)
    return out


def floor_covariance(cov_m2: np.ndarray, min_sigma_m: float) -> np.ndarray:
    """2 x 2 covariances ``[..., 2, 2]`` with their smallest eigenvalue raised to at least
    ``min_sigma_m^2`` (by adding a multiple of the identity: the directions stay)."""
    c = np.asarray(cov_m2, float)
    tr = c[..., 0, 0] + c[..., 1, 1]
    det = c[..., 0, 0] * c[..., 1, 1] - c[..., 0, 1] * c[..., 1, 0]
    lam_min = 0.5 * tr - np.sqrt(np.maximum(0.25 * tr * tr - det, 0.0))
    add = np.maximum(min_sigma_m * min_sigma_m - lam_min, 0.0)
    return c + add[..., None, None] * np.eye(2)


def align_columns(old_prn: np.ndarray, new_prn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each new PRN: index of its old column (or -1), and the mask of new PRNs."""
    old = {int(k): i for i, k in enumerate(np.asarray(old_prn).tolist())}
    src = np.array([old.get(int(k), -1) for k in np.asarray(new_prn).tolist()], dtype=int)
    return src, src < 0


@dataclass(frozen=True)
class PairStates:
    """The road-conditioned fix errors of ``K`` (filter, member) pairs.

    key: ``[K]`` uint64 member keys; mu: ``[K, P, 2]`` per particle the estimate of the
    member's fix error (its position under particle p is ``xy_i - G_i C_p - mu[p]``) [m];
    cov: ``[K, 2, 2]`` its covariance, shared by the pair's particles (the fast form's
    shared gain) [m^2]; log_z: ``[K, P]`` for a member that stood still at its last update,
    the log road likelihood of that update (the denominator of its next likelihood ratio),
    else 0; standing: ``[K]`` bool, the member stands still (stored: stood at its last
    update; its ``mu, cov`` are then the unconditioned parent); t_s: ``[K]`` time of the
    pair's last update (the bank's clock) [s]; sats: ``[K]`` uint64 bit mask of the
    member's satellites then (a change renews its fix error). The bank's stored states
    keep ``mu`` and ``log_z`` in float32 with ``estimation.store_float32``.
    """

    key: np.ndarray
    mu: np.ndarray
    cov: np.ndarray
    log_z: np.ndarray
    standing: np.ndarray
    t_s: np.ndarray
    sats: np.ndarray

    def take(self, idx: np.ndarray) -> "PairStates":
        return PairStates(self.key[idx], self.mu[idx], self.cov[idx], self.log_z[idx], self.standing[idx],
                          self.t_s[idx], self.sats[idx])

    def keep(self, idx: np.ndarray) -> "PairStates":
        """:meth:`take` of increasing rows ``idx``, the large arrays compacted in place
        (:func:`.state_kernels.compact_rows`: this object's arrays are changed; no copy of
        their size). For the bank's own stored states, which nothing else holds."""
        return PairStates(self.key[idx], compact_rows(self.mu, idx), self.cov[idx], compact_rows(self.log_z, idx),
                          self.standing[idx], self.t_s[idx], self.sats[idx])

    @staticmethod
    def empty(n_particles: int) -> "PairStates":
        return PairStates(np.zeros(0, np.uint64), np.zeros((0, n_particles, 2)), np.zeros((0, 2, 2)),
                          np.zeros((0, n_particles)), np.zeros(0, bool), np.zeros(0), np.zeros(0, np.uint64))


def _pair_hash(rows: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """``[K]`` uint64 hash of (filter row, member key) pairs, for sorted lookups (equality
    of row and key is checked after the lookup, so a collision cannot mix pairs up)."""
    with np.errstate(over="ignore"):
        return np.asarray(keys, np.uint64) ^ (np.asarray(rows, np.int64).astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15))


def _lookup_pairs(rows_a, keys_a, rows_q, keys_q) -> np.ndarray:
    """For each query pair ``(rows_q[Q], keys_q[Q])`` the index of the same pair in
    ``(rows_a[A], keys_a[A])``, or -1."""
    out = np.full(len(rows_q), -1, dtype=np.int64)
    if len(rows_a) == 0 or len(rows_q) == 0:
        return out
    ha = _pair_hash(rows_a, keys_a)
    order = np.argsort(ha, kind="stable")
    hs = ha[order]
    hq = _pair_hash(rows_q, keys_q)
    pos = np.minimum(np.searchsorted(hs, hq), len(hs) - 1)
    cand = order[pos]
    ok = (hs[pos] == hq) & (np.asarray(rows_a)[cand] == np.asarray(rows_q)) & (np.asarray(keys_a)[cand] == np.asarray(keys_q))
    out[ok] = cand[ok]
    return out


def satellite_mask(fix: "FixInput") -> np.ndarray:
    """``[V]`` uint64 bit mask of each vehicle's satellites (the non-zero columns of its
    bias-to-position map; bit ``prn % 64``)."""
    g = np.nan_to_num(np.asarray(fix.bias_to_xy, float))
    used = np.any(g != 0.0, axis=1)  # [V, S]
    bits = np.left_shift(np.uint64(1), (np.asarray(fix.prn, np.int64) % 64).astype(np.uint64))  # [S]
    return np.bitwise_or.reduce(np.where(used, bits[None, :], np.uint64(0)), axis=1) if used.shape[1] else \
        np.zeros(used.shape[0], np.uint64)


def _reorder_states(states: "PairStates", pair_filter: np.ndarray, rows: np.ndarray, anc: np.ndarray) -> None:
    """In place: pairs of filter ``rows[r]`` take their particles' states from ancestors
    ``anc[r, P]``."""
    if len(rows) == 0 or len(pair_filter) == 0:
        return
    pos = np.full(int(max(rows.max(), pair_filter.max())) + 1, -1, dtype=int)
    pos[rows] = np.arange(len(rows))
    k = np.flatnonzero(pos[pair_filter] >= 0)
    gather_particles(states.mu, states.log_z, k, pos[pair_filter[k]], anc)


# ---------------------------------------------------------------------------------------
# the bank
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BankStep:
    """Result of one :meth:`FastRbpfBank.step`.

    bias_m: ``[F, S]`` weighted-mean common error per filter (after the update).
    bias_cov_m2: ``[F, S, S]`` its weighted covariance.
    ess: ``[F]`` effective sample size after the update, before resampling.
    resampled: ``[F]`` bool, filters resampled this step.
    pair_error_m: ``[K, 2]`` per (filter, member) pair of the step (in the order given),
        the weighted mean of the members' road-conditioned fix-error estimates (zero
        without road conditioning): the pair's position is ``xy_i - G_i C_hat - this``.
    pair_cov_m2: ``[K, 2, 2]`` the covariance of that position (the particles' spread
        plus the conditioned fix-error covariance; without conditioning the fix's own).
    """

    bias_m: np.ndarray
    bias_cov_m2: np.ndarray
    ess: np.ndarray
    resampled: np.ndarray
    pair_error_m: np.ndarray | None = None
    pair_cov_m2: np.ndarray | None = None


class FastRbpfBank:
    """``F`` fast RBPFs over one satellite set, updated with one array computation.

    Parameters
    ----------
    config: :class:`EstimationConfig` (particles, prior, random walk, floor, ...).
    lane_map: object with ``nearest(x_m, y_m, max_dist_m=)`` (:class:`LaneMap`).
    rng: the bank's own generator.
    """

    def __init__(self, config: EstimationConfig, lane_map, rng: np.random.Generator) -> None:
        self.config = config
        self.lane_map = lane_map
        self.rng = rng
        self.n_particles = int(config.n_particles)
        self.keys: list[Hashable] = []
        self.prn = np.zeros(0, dtype=int)
        self.prior_sigma_m = np.zeros(0)  # [S] the prior 1-sigma of each column's common error [m]
        self.bias_m = np.zeros((0, self.n_particles, 0))
        self.log_w = np.zeros((0, self.n_particles))
        self._index: dict[Hashable, int] = {}
        self._fresh = np.zeros(0, dtype=bool)  # rows started from the prior, not yet updated
        self._dt_s = 0.0  # of the last predict
        self._t_s = 0.0  # the bank's clock: the sum of its predictions' dt [s]
        # road conditioning: the stored (filter, member) pairs (filter rows in the current
        # numbering: set_filters carries them over), with the members' fix-error estimate
        # per particle and its covariance (shared by the pair's particles); pairs missing
        # from an update stay for estimation.state_memory_s
        self._stored_row = np.zeros(0, dtype=int)  # [K'] filter row of each stored pair
        self._stored = PairStates.empty(self.n_particles)
        self._n_keyless = -1  # vehicles of the last keyless fix input (their row index is their key)
        self.last_pairs: tuple[np.ndarray, np.ndarray] | None = None  # the last update's pair estimates
        self.fit = np.zeros(0)  # [F] the last update's log road likelihood per member (recovery trigger)
        self._ambiguous = np.zeros(0, dtype=bool)  # [K] the last update's pairs matched to both directions
        self._rise_wait = np.zeros((0, 0), dtype=bool)  # [F, S] columns drawn from the prior at a rise, not yet conditioned
        self.bursts = 0  # recovery bursts so far (filters whose fit collapsed)
        self._low_fit = np.zeros(0, dtype=int)  # [F] consecutive updates with a collapsed fit

    # -- structure ------------------------------------------------------------------------
    @property
    def n_filters(self) -> int:
        return len(self.keys)

    def row_of(self, key: Hashable) -> int:
        """Row of filter ``key``, or -1 if the bank has no such filter."""
        return self._index.get(key, -1)

    def set_satellites(self, prn: Sequence[int], prior_sigma_m=None) -> None:
        """Make the particle columns the satellites ``prn`` (in that order).

        ``prior_sigma_m[S]``: each satellite's prior 1-sigma now (the receivers' error
        budget, :attr:`FixInput.prior_sigma_m`); None (or a value that is not a positive
        number): ``estimation.prior_sigma_m``. Kept PRNs keep their columns; a new PRN's
        column is drawn from its prior ``N(0, prior_sigma^2)`` for every filter and particle
        (one draw of shape ``[F, P, n_new]``); PRNs no longer listed are dropped. At the next :meth:`update`
        whose fixes carry the residual terms, those draws become draws from the new
        satellite's conditional distribution given the particle's other columns
        (:func:`condition_new_columns`), so that a satellite that rises does not move the
        particles' positions by a prior draw.
        """
        prn = np.asarray(prn, dtype=int).ravel()
        if len(np.unique(prn)) != len(prn):
            raise IclError(f"duplicate PRNs in the step's satellite list {prn.tolist()}; fix: pass each satellite once")
        self.prior_sigma_m = prior_sigmas(prn, prior_sigma_m, self.config.prior_sigma_m)
        if np.array_equal(prn, self.prn):
            return
        src, new = align_columns(self.prn, prn)
        f, p = self.bias_m.shape[:2]
        out = np.empty((f, p, len(prn)))
        out[:, :, ~new] = self.bias_m[:, :, src[~new]]
        wait = np.zeros((f, len(prn)), dtype=bool)
        if self._rise_wait.shape == (f, len(self.prn)):
            wait[:, ~new] = self._rise_wait[:, src[~new]]  # still waiting from an earlier rise
        if new.any():
            out[:, :, new] = self.prior_sigma_m[new] * self.rng.standard_normal((f, p, int(new.sum())))
            wait[:, new] = True
        self._rise_wait = wait
        self.bias_m = out
        self.prn = prn

    def set_filters(self, keys: Sequence[Hashable], parents: Sequence[int] | None = None) -> None:
        """Make the bank's filters ``keys`` (in that order).

        ``parents[j]``: row (in the current bank) whose particles and weights the new
        filter ``j`` copies, or -1 for a fresh filter drawn from the prior. Default: a key
        already present keeps its own particles, a new key starts from the prior. New
        filters' particles come from one draw of shape ``[n_new, P, S]``.
        """
        keys = list(keys)
        if len(set(keys)) != len(keys):
            raise IclError("duplicate filter keys; fix: give every filter a distinct key")
        if parents is None:
            parents = [self._index.get(k, -1) for k in keys]
        par = np.asarray(parents, dtype=int).reshape(-1)
        if len(par) != len(keys):
            raise IclError("set_filters: one parent per key is required")
        if np.any(par >= self.n_filters):
            raise IclError("set_filters: parent row out of range")
        p, s = self.n_particles, len(self.prn)
        bias = np.empty((len(keys), p, s))
        log_w = np.empty((len(keys), p))
        old = par >= 0
        bias[old] = self.bias_m[par[old]]
        log_w[old] = self.log_w[par[old]]
        n_new = int((~old).sum())
        if n_new:
            sig = self.prior_sigma_m if self.prior_sigma_m.shape == (s,) else self.config.prior_sigma_m
            bias[~old] = sig * self.rng.standard_normal((n_new, p, s))
            log_w[~old] = -np.log(p)
        fresh = np.zeros(len(keys), dtype=bool)
        fresh[old] = self._fresh[par[old]] if len(self._fresh) else False
        fresh[~old] = True
        wait = np.zeros((len(keys), s), dtype=bool)  # a fresh filter's columns are all prior draws alike
        if self._rise_wait.shape == (self.n_filters, s):
            wait[old] = self._rise_wait[par[old]]
        self._rise_wait = wait
        self._carry_stored(par)
        self.keys = keys
        self._index = {k: i for i, k in enumerate(keys)}
        self.bias_m = bias
        self.log_w = log_w
        self._fresh = fresh

    def _carry_stored(self, par: np.ndarray) -> None:
        """Renumber the stored pairs for the new filters ``par[F_new]`` (their parent rows):
        a pair follows its filter to every new filter copied from it (a split gives it to
        each); pairs of filters without a successor are dropped."""
        if len(self._stored_row) == 0:
            return
        order = np.argsort(par, kind="stable")
        ps = par[order]
        lo = np.searchsorted(ps, self._stored_row, side="left")
        cnt = np.searchsorted(ps, self._stored_row, side="right") - lo
        src = np.repeat(np.arange(len(self._stored_row)), cnt)
        within = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        self._stored_row = order[np.repeat(lo, cnt) + within]
        if src.size == len(self._stored.key) and np.array_equal(src, np.arange(src.size)):
            return  # every pair follows its filter once, in order: renumbered, no copy
        # (pairs dropped only: compacted in place; a split copies)
        self._stored = self._stored.keep(src) if src.size < 2 or np.all(src[1:] > src[:-1]) else self._stored.take(src)

    # -- filter steps ---------------------------------------------------------------------
    def predict(self, dt_s: float) -> None:
        """``C <- a C + sigma_rw * sqrt(dt) * N(0, 1)`` (one draw ``[F, P, S]``).

        ``a = 1`` (random walk, the paper's model) unless ``bias_tau_s > 0``, then
        ``a = exp(-dt / tau)``: directions the roads do not constrain relax back to the
        prior mean instead of drifting without bound.
        """
        self.bias_m = predict_bias(self.bias_m, dt_s, self.config, self.rng)
        self._dt_s = max(float(dt_s), 0.0)
        self._t_s += self._dt_s

    def pair_log_likelihood(self, pair_filter: np.ndarray, pair_vehicle: np.ndarray, fix: FixInput) -> np.ndarray:
        """Road log-likelihood of every (filter, member) pair and particle, ``[K, P]``.

        One lane-map query for all ``K * P`` corrected positions, grouped by vehicle: all
        particle positions of one vehicle (over every filter it is in) lie within metres of
        its fix, so the lane map finds their candidate lanes once per vehicle
        (``LaneMap.nearest_grouped``, the same answer as ``nearest``).
        """
        cfg = self.config
        pf = np.asarray(pair_filter, dtype=int).ravel()
        pv = np.asarray(pair_vehicle, dtype=int).ravel()
        # pairs in vehicle order: the lane map then sees each vehicle's points as one block
        o = np.argsort(pv, kind="stable")
        pf, pv = pf[o], pv[o]
        xy = np.asarray(fix.xy_m, float)[pv][:, None, :] - self._pair_shift(pf, pv, fix)
        cov = np.asarray(fix.cov_xy_m2, float)[pv][:, None, :, :]
        vel = None
        if cfg.use_heading and fix.vel_mps is not None:
            vel = np.nan_to_num(np.asarray(fix.vel_mps, float)[pv][:, None, :])
        lp = road_log_likelihood(
            self.lane_map,
            xy[..., 0],
            xy[..., 1],
            cov,
            vel_mps=vel,
            group=pv[:, None],
            **road_settings(cfg),
        )
        out = np.empty_like(lp)
        out[o] = lp
        return out

    @staticmethod
    def _shift_width(pf: np.ndarray) -> int:
        """The padded width of :meth:`_pair_shift` for pairs ``pf`` (their largest member
        count), or 0 for the plain gather (when padding would waste more than it saves)."""
        k = len(pf)
        if k == 0:
            return 0
        cnt = np.unique(pf, return_counts=True)[1]
        m = int(cnt.max())
        return 0 if cnt.size * m > 4 * k else m

    def _pair_shift(self, pf: np.ndarray, pv: np.ndarray, fix: FixInput, width: int | None = None) -> np.ndarray:
        """``G_i @ C_{f,p}`` for pairs ``(f, i)``: ``[K, P, 2]`` (m).

        One batched matmul per filter over its members' stacked ``G`` (padded to the
        largest member count), ``[F', P, S] @ [F', S, 2 M]``, instead of gathering the
        ``[K, P, S]`` particles of every pair; the plain gather when padding would waste
        more than it saves. ``width`` (:meth:`_shift_width` of a larger set of pairs): that
        form and padding instead of this set's own, so that a block of an update gets
        each pair's shift from the same matrix shapes, hence the same bits, as the whole.
        """
        g = np.asarray(fix.bias_to_xy, float)[pv]  # [K, 2, S]
        k, s = len(pf), g.shape[-1]
        rows, frow = np.unique(pf, return_inverse=True)
        order = np.argsort(frow, kind="stable")
        cnt = np.bincount(frow, minlength=len(rows))
        slot = np.empty(k, dtype=int)
        slot[order] = np.arange(k) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        m = self._shift_width(pf) if width is None else int(width)
        if m == 0 or k == 0:
            return self.bias_m[pf] @ np.swapaxes(g, 1, 2)
        if m < int(cnt.max()):
            raise ValueError(f"_pair_shift: width {m} is less than a filter's {int(cnt.max())} members")
        gp = np.zeros((len(rows), m, 2, s))
        gp[frow, slot] = g
        sh = self.bias_m[rows] @ gp.reshape(len(rows), 2 * m, s).transpose(0, 2, 1)  # [F', P, 2M]
        sh = sh.reshape(len(rows), self.n_particles, m, 2)
        return pair_slots(sh, frow, slot)  # [K, P, 2]: sh[frow, :, slot]

    def update(self, pair_filter, pair_vehicle, fix: FixInput, states: "PairStates | None" = None) -> np.ndarray:
        """Weight every filter by its members' likelihoods; returns ESS ``[F]``.

        ``pair_filter[K]`` (rows of this bank) and ``pair_vehicle[K]`` (rows of ``fix``)
        list the members of each filter this step; a filter without pairs keeps its
        weights. ``fix.prn`` must equal the bank's satellites (call
        :meth:`set_satellites` first). With road conditioning, ``states`` are the pairs'
        predicted fix-error states (:meth:`pair_states`; made here if None); the
        conditioned states are stored for the next update, and :attr:`last_pairs` holds
        the pairs' position estimates of this update.
        """
        cfg = self.config
        pf = np.asarray(pair_filter, dtype=int).ravel()
        pv = np.asarray(pair_vehicle, dtype=int).ravel()
        if pf.shape != pv.shape:
            raise IclError("update: pair_filter and pair_vehicle must have the same length")
        if not np.array_equal(np.asarray(fix.prn, int), self.prn):
            raise IclError("update: the fixes' satellites differ from the bank's; fix: call set_satellites(fix.prn)")
        f = self.n_filters
        self.last_pairs = None
        conditioning = cfg.use_road and cfg.road_conditioning
        if len(pf) and f:
            order, spans = self._order_and_spans(pf, pv, fix)
            if order is None:  # already in the update's order: no copies
                order = np.arange(pf.size)
            else:
                pf, pv = pf[order], pv[order]
                if states is not None:
                    states = states.take(order)
            starts = np.flatnonzero(np.r_[True, pf[1:] != pf[:-1]])
            rows = pf[starts]
            ll = np.zeros((f, self.n_particles))
            has_res = fix.resid_a is not None and fix.resid_nu_m is not None
            conditioned = np.zeros(f, dtype=bool)  # rows whose rising columns were drawn given the residuals now
            if cfg.rising_satellite_draw == "conditional" and has_res and self._rise_wait[rows].any():
                conditioned = self._condition_risen(pf, pv, starts, rows, fix)
            if cfg.use_residual and has_res:
                a_i = np.asarray(fix.resid_a, float)[pv]  # [K, S, S]
                b_i = np.einsum("kst,kt->ks", a_i, np.asarray(fix.resid_nu_m, float)[pv])
                a_f = np.add.reduceat(a_i, starts, axis=0)  # [R, S, S]
                b_f = np.add.reduceat(b_i, starts, axis=0)  # [R, S]
                fresh = self._fresh[rows]
                if fresh.any():  # new filters: draw from prior x residual likelihood instead
                    fr = rows[fresh]
                    self.bias_m[fr] = condition_prior(self.bias_m[fr], self.prior_sigma_m, a_f[fresh], b_f[fresh])
                    self._rise_wait[fr] = False
                # rows drawn from prior x residuals now (fresh, or a rising column) are not
                # weighted by the same residuals again (a filter with a rising column skips
                # this update's residual weight for its other columns too: the marginal over
                # the new column would be the exact weight; residuals are off by default)
                weigh = ~fresh & ~conditioned[rows]
                rows_r, a_f, b_f = rows[weigh], a_f[weigh], b_f[weigh]
                c = self.bias_m[rows_r]  # [R, P, S]
                quad = np.einsum("rps,rps->rp", c @ a_f, c)
                ll[rows_r] += -0.5 * quad + np.einsum("rps,rs->rp", c, b_f)
            self._fresh[rows] = False
            cov_fix = np.asarray(fix.cov_xy_m2, float)[pv]
            unknown = self._heading_unknown(pv, fix)  # [K] matched to the lanes of both directions
            if conditioning:
                if states is None:
                    states = self.pair_states(pf, pv, fix)
                err, pcov, oneway = self._condition(pf, pv, fix, states, starts, rows, ll, spans)
                unknown &= ~oneway  # a one-way street has one direction to match
            else:
                gc = self._pair_shift(pf, pv, fix)  # [K, P, 2] G_i C_p (after the fresh conditioning)
                if cfg.use_road:
                    lp = self.pair_log_likelihood(pf, pv, fix)
                    ll[rows] += np.add.reduceat(lp, starts, axis=0)
                    self._note_fit(np.add.reduceat(lp, starts, axis=0), rows, starts, pf.size)
                else:
                    self.fit = np.full(f, np.nan)
                self.log_w = normalise_log_weights(self.log_w + ll)
                w = np.exp(self.log_w)[pf]
                k = pf.size
                post = PairStates(fix.keys[pv], np.zeros_like(gc), cov_fix, np.zeros((k, self.n_particles)),
                                  np.zeros(k, bool), np.full(k, self._t_s), np.zeros(k, np.uint64))
            inv = np.empty_like(order)
            inv[order] = np.arange(order.size)
            self._ambiguous = unknown[inv]
            if conditioning:
                self.last_pairs = (err[inv], pcov[inv])
            else:
                self.last_pairs = self._pair_estimates(order, w, gc, post)
        return effective_sample_size(self.log_w)

    def _condition(self, pf, pv, fix: FixInput, states: "PairStates", starts, rows, ll, spans):
        """The road part of :meth:`update` for pairs ``(pf[K], pv[K])`` grouped by filter
        (``starts``, ``rows``: each filter's first pair and its row): each member's road
        measurement (``G_i C_p`` and the positions made block by block), the filters' weights (``ll[F, P]``: the other log-likelihoods of this
        update, added here), the members' conditioned states (stored for the next update,
        after them the stored pairs that missed it) and the pairs' estimates. Returns
        ``(err [K, 2], pcov [K, 2, 2], oneway [K])``, ``oneway``: members matched to a
        one-way street.

        The filters are taken in blocks of at most ``update_block_points`` points
        (:meth:`_blocks`; whole filters, neighbours together; ``spans``: each block's
        ``(first, end)`` filter segments, one run of the pairs, :meth:`pair_order`), so that the ``[K, P]``
        measurement is never whole in memory; every number of a filter is the same
        whatever the blocks (its members' lanes are exact, its sums its own)."""
        cfg = self.config
        k, p = pf.size, self.n_particles
        self._prune_stored(pf, states)
        kept = self._stored
        self.log_w = self.log_w.copy()  # changed block by block below: a new array, as before
        n_all = k + len(self._stored_row)
        # the new stored states: this update's pairs, then the kept ones (no concatenation)
        dtype = np.float32 if cfg.store_float32 else np.float64  # the stored states' (their memory: config)
        mu_s, cov_s, log_z_s = np.empty((n_all, p, 2), dtype), np.empty((n_all, 2, 2)), np.empty((n_all, p), dtype)
        mu_s[k:], cov_s[k:], log_z_s[k:] = kept.mu, kept.cov, kept.log_z  # the kept pairs now, then freed
        kept = PairStates(kept.key, None, None, None, kept.standing, kept.t_s, kept.sats)
        self._stored = None
        err, pcov = np.empty((k, 2)), np.empty((k, 2, 2))
        oneway = np.zeros(k, bool)
        one = np.asarray(self.lane_map.oneway, bool) if hasattr(self.lane_map, "oneway") else None
        fit = np.full(self.n_filters, np.nan)
        done = np.zeros(self.n_filters, bool)
        members = np.diff(np.r_[starts, k])
        cond = condition_pairs if cfg.compiled_kernels else condition_pairs_numpy
        width = self._shift_width(pf)  # the whole update's form of G C, for every block
        ends = np.r_[starts[1:], k]
        for a_seg, b_seg in spans:  # each block a run of pairs: views, no copies
            lo, hi = int(starts[a_seg]), int(ends[b_seg - 1])
            idx = slice(lo, hi)
            st_b = states if (lo, hi) == (0, k) else states.take(idx)
            seg = slice(a_seg, b_seg)
            s0, r_b = starts[seg] - lo, rows[seg]
            pf_b, pv_b = pf[idx], pv[idx]
            gc_b = self._pair_shift(pf_b, pv_b, fix, width)  # [k_b, P, 2] G_i C_p (after the fresh conditioning)
            meas = self._road(pf_b, pv_b, fix, gc_b, st_b.mu, st_b.cov)
            # a member standing still since its last update: the ratio to that update's
            # likelihood (log_z), a moving one: a new factor (log_z = 0)
            ll[r_b] += np.add.reduceat(meas.log_lik - st_b.log_z, s0, axis=0)
            # the fit under the weights before this update (as _note_fit)
            fit[r_b] = self._fit_of(r_b, np.add.reduceat(meas.log_lik, s0, axis=0), members[seg])
            self.log_w[r_b] = normalise_log_weights(self.log_w[r_b] + ll[r_b])
            done[r_b] = True
            if meas.lane is not None and one is not None:
                lane = np.asarray(meas.lane)
                oneway[idx] = np.where(lane >= 0, one[np.maximum(lane, 0)], False).all(axis=1)
            # the members' states conditioned on the road, what is stored of them (a
            # standing member's parent, unconditioned, with this update's likelihood for
            # the next ratio; a moving member's conditioned state), and the pairs'
            # estimates, in one pass per pair (the numpy form: the reference)
            # written in place: this update's pairs are the stored rows' head, in their order
            heads = (mu_s[idx], cov_s[idx], log_z_s[idx], err[idx], pcov[idx])
            got = cond(np.exp(self.log_w), pf_b, st_b.mu, st_b.cov, meas, gc_b, st_b.standing, out=heads)
            for a, o in zip(heads, got):
                if o is not a:  # (the numpy form makes its own arrays)
                    a[...] = o
            del meas, got, gc_b
        self.fit = fit
        rest = ~done  # the filters without members: renormalised as every filter is once per update
        self.log_w[rest] = normalise_log_weights(self.log_w[rest] + ll[rest])
        self._stored_row = np.concatenate([pf, self._stored_row])
        self._stored = PairStates(np.concatenate([states.key, kept.key]), mu_s, cov_s, log_z_s,
                                  np.concatenate([states.standing, kept.standing]),
                                  np.concatenate([states.t_s, kept.t_s]), np.concatenate([states.sats, kept.sats]))
        return err, pcov, oneway

    def _blocks(self, pf, pv, fix: FixInput, starts):
        """The filters of an update in blocks for :meth:`_condition`: ``[None]`` (one
        block) when the ``K * P`` points fit ``update_block_points``, else arrays of
        filter segments (indices into ``starts``): filters sorted west to east by their
        members' mean position and cut into runs of about that many points (a block may
        exceed it by one filter's points), so that a
        block's vehicles are neighbours (a vehicle's lane candidates are planned once per
        block it is in). Each array is ascending."""
        k, p = pf.size, self.n_particles
        budget = max(int(self.config.update_block_points), 1)
        if k * p <= budget:
            return [None]
        cnt = np.diff(np.r_[starts, k])
        x = np.add.reduceat(np.asarray(fix.xy_m, float)[pv, 0], starts) / cnt
        o = np.argsort(x, kind="stable")
        cut = np.cumsum(cnt[o]) * p
        n_blocks = int(np.ceil(k * p / budget))
        b = np.minimum((cut - 1) * n_blocks // (k * p), n_blocks - 1)
        return [np.sort(o[b == j]) for j in range(n_blocks) if np.any(b == j)]

    def pair_order(self, pair_filter, pair_vehicle, fix: FixInput) -> np.ndarray | None:
        """The order in which :meth:`update` takes pairs ``(pair_filter[K],
        pair_vehicle[K])``: grouped by filter (each filter's pairs in the order given) and
        the filters block by block (:meth:`_blocks`; ascending within a block), so that
        each block of the update is one run of pairs (views of the arrays, no copies).
        Returns that permutation ``[K]``, or None when the pairs are in it already (then
        nothing is copied). Without road conditioning (no blocks) it only groups them by
        filter. The numbers are the same as for the pairs in the order given as long as
        that order lists each filter's members in the same relative order (every filter's
        sums run over its own members in that order)."""
        return self._order_and_spans(pair_filter, pair_vehicle, fix)[0]

    def _order_and_spans(self, pair_filter, pair_vehicle, fix: FixInput):
        """``(order, spans)``: :meth:`pair_order`, and the update's blocks in that order as
        ``(first, end)`` ranges of its filter segments (the runs of one filter's pairs)."""
        pf = np.asarray(pair_filter, dtype=int).ravel()
        pv = np.asarray(pair_vehicle, dtype=int).ravel()
        order = None if pf.size < 2 or np.all(pf[1:] >= pf[:-1]) else np.argsort(pf, kind="stable")
        spf = pf if order is None else pf[order]
        starts = np.flatnonzero(np.r_[True, spf[1:] != spf[:-1]]) if spf.size else np.zeros(0, int)
        conditioning = self.config.use_road and self.config.road_conditioning  # (only it runs in blocks)
        blocks = self._blocks(spf, pv if order is None else pv[order], fix, starts) if conditioning else [None]
        if blocks[0] is None:
            spans = [(0, starts.size)]
        else:
            ends = np.r_[starts[1:], spf.size]
            seg = np.concatenate(blocks)  # the filters (segments) block after block
            lo, n = starts[seg], ends[seg] - starts[seg]
            within = np.repeat(lo - np.cumsum(np.r_[0, n[:-1]]), n) + np.arange(int(n.sum()))
            order = within if order is None else order[within]
            cut = np.cumsum([0] + [len(b_) for b_ in blocks])
            spans = list(zip(cut[:-1].tolist(), cut[1:].tolist()))
        if order is not None and np.array_equal(order, np.arange(pf.size)):
            order = None
        return order, spans

    def _prune_stored(self, pf: np.ndarray, states: "PairStates") -> None:
        """Drop the stored pairs that this update renews (their states are in ``states``
        now) or that are older than ``state_memory_s``: what is left are the members that
        missed this update, kept for the next ones (:meth:`_condition` stores them after
        this update's pairs). Idempotent."""
        old_row, old = self._stored_row, self._stored
        if not len(old_row):
            return
        keep = (_lookup_pairs(pf, states.key, old_row, old.key) < 0) & (
            self._t_s - old.t_s <= self.config.state_memory_s)
        if not keep.all():
            idx = np.flatnonzero(keep)
            self._stored_row, self._stored = old_row[idx], old.keep(idx)

    def _heading_unknown(self, pv: np.ndarray, fix: FixInput) -> np.ndarray:
        """``[K]`` members whose direction of travel is unknown (matched to the lanes of both
        directions): no heading given and not fast enough, or the heading not used."""
        cfg = self.config
        if not cfg.use_heading:
            return np.ones(pv.size, bool)
        if fix.heading_deg is not None:
            return ~np.isfinite(np.asarray(fix.heading_deg, float)[pv])
        if fix.vel_mps is None:
            return np.ones(pv.size, bool)
        vel = np.nan_to_num(np.asarray(fix.vel_mps, float))[pv]
        return np.hypot(vel[:, 0], vel[:, 1]) <= cfg.heading_min_speed_mps

    def _pair_heading(self, pv: np.ndarray, fix: FixInput) -> np.ndarray | None:
        """``[K, 1]`` the direction of travel of the members (NaN: unknown), or None (then
        the lane query takes it from the velocity, or does not use it)."""
        if not self.config.use_heading or fix.heading_deg is None:
            return None
        return np.asarray(fix.heading_deg, float)[pv][:, None]

    def _condition_risen(self, pf, pv, starts, rows, fix: FixInput) -> np.ndarray:
        """The columns of satellites that rose since a filter's last update redrawn from
        their conditional given each particle's other columns and the members' residuals
        (:func:`condition_new_columns`), per filter of this update for the columns it
        still holds as prior draws. Returns the mask ``[F]`` of the filters redrawn."""
        done = np.zeros(self.n_filters, dtype=bool)
        wait = self._rise_wait[rows]  # [R, S]
        take = wait.any(axis=1)
        if not take.any():
            return done
        a_i = np.asarray(fix.resid_a, float)[pv]
        b_i = np.einsum("kst,kt->ks", a_i, np.asarray(fix.resid_nu_m, float)[pv])
        a_f = np.add.reduceat(a_i, starts, axis=0)
        b_f = np.add.reduceat(b_i, starts, axis=0)
        patterns, which = np.unique(wait[take], axis=0, return_inverse=True)
        which = np.asarray(which).ravel()
        idx = np.flatnonzero(take)
        for j, cols in enumerate(patterns):  # usually one pattern: the satellites that rose together
            sel = idx[which == j]
            r = rows[sel]
            self.bias_m[r] = condition_new_columns(self.bias_m[r], cols, self.prior_sigma_m, a_f[sel], b_f[sel])
            self._rise_wait[r] = False
            done[r] = True
        return done

    def _note_fit(self, road_ll: np.ndarray, rows: np.ndarray, starts: np.ndarray, n_pairs: int) -> None:
        """``self.fit[F]``: per member, the log of the update's road likelihood under the
        filter's particles, ``log sum_p w_p L_p`` with ``L_p`` the product of the members'
        road likelihoods now (how well the particles put the members on their lanes,
        whatever was counted before); NaN for filters without members this update.
        ``road_ll[R, P]``: the members' summed log road likelihoods of the filters ``rows``."""
        fit = np.full(self.n_filters, np.nan)
        fit[rows] = self._fit_of(rows, road_ll, np.diff(np.r_[starts, n_pairs]))
        self.fit = fit

    def _fit_of(self, rows: np.ndarray, road_ll: np.ndarray, members: np.ndarray) -> np.ndarray:
        """``[R]`` the fit (:meth:`_note_fit`) of filters ``rows`` with ``members[R]`` members
        whose summed log road likelihoods are ``road_ll[R, P]``, under the current weights."""
        return logsumexp(self.log_w[rows] + road_ll, axis=1) / members

    # -- the members' road-conditioned fix errors ------------------------------------------
    def _standing(self, pv: np.ndarray, fix: FixInput) -> np.ndarray:
        """``[K]`` members that stand still: their receiver's speed below
        ``estimation.standing_speed_mps`` (unknown speed: not standing)."""
        if fix.vel_mps is None:
            return np.zeros(len(pv), bool)
        vel = np.asarray(fix.vel_mps, float)[pv]
        with np.errstate(invalid="ignore"):
            return np.hypot(vel[:, 0], vel[:, 1]) < self.config.standing_speed_mps

    def pair_states(self, pf: np.ndarray, pv: np.ndarray, fix: FixInput) -> "PairStates":
        """The fix-error states of pairs ``(pf[K], pv[K])`` predicted to now.

        A stored pair (same filter, or the filter it was copied from, and the same member;
        kept for ``state_memory_s`` when the member missed updates) has its state decay as
        the fix error decorrelates over the time since its last update (``rho = exp(-dt /
        fix_error_tau_s)``; ``rho = 0`` when the member's satellites changed, which renews
        its fix error): ``mu <- rho mu``, ``cov <- rho^2 cov + (1 - rho^2) R`` with ``R``
        the fix's own covariance (``fix_cov_scale`` times the reported one, floored at
        ``min_cross_sigma_m``). A new pair starts at ``mu = 0``, ``cov = R``. A member that
        stood still at its last update keeps the log-likelihood of that update (``log_z``)
        for the ratio of its next one.
        """
        cfg = self.config
        pf = np.asarray(pf, int)
        pv = np.asarray(pv, int)
        if fix.vehicle_key is None and len(self._stored_row) and fix.n_vehicles != self._n_keyless:
            raise IclError("road conditioning keeps per-vehicle states between updates: pass FixInput.vehicle_key "
                           "(a stable key per vehicle) when the vehicles change; fix: fix_input_from_receiver(..., "
                           "vehicle_key=...)")
        self._n_keyless = fix.n_vehicles
        key = fix.keys[pv]
        k, p = pf.size, self.n_particles
        r_cov = floor_covariance(cfg.fix_cov_scale * np.asarray(fix.cov_xy_m2, float)[pv], cfg.min_cross_sigma_m)
        sats = satellite_mask(fix)[pv]
        cov = r_cov.copy()
        rho = np.zeros(k)
        st = self._stored
        src = _lookup_pairs(self._stored_row, st.key, pf, key)
        has = src >= 0
        if has.any():
            has[has] = self._t_s - st.t_s[src[has]] <= cfg.state_memory_s
            s_ = src[has]
            age = self._t_s - st.t_s[s_]
            cov[has] = st.cov[s_]
            tau = cfg.fix_error_tau_s
            r = np.exp(-age / tau) if tau > 0 else np.zeros(age.size)
            rho[has] = np.where(st.sats[s_] == sats[has], r, 0.0)
        src = np.where(has, src, -1)
        use_z = st.standing[np.maximum(src, 0)] & has if len(st.standing) else np.zeros(k, bool)  # stood: its ratio
        mu, log_z = predicted_states(st.mu, st.log_z, src, rho, use_z)  # [K, P, 2], [K, P] (zero: a new pair)
        cov = (rho * rho)[:, None, None] * cov + (1.0 - rho * rho)[:, None, None] * r_cov
        return PairStates(key, mu, cov, log_z, self._standing(pv, fix), np.full(k, self._t_s), sats)

    def _road(self, pf, pv, fix: FixInput, gc: np.ndarray, mu: np.ndarray, cov_m2: np.ndarray) -> RoadMeasurement:
        """The road measurement of every pair's particle positions ``xy_i - (gc + mu)``
        (``gc, mu [K, P, 2]``: ``G_i C_p`` and the member's fix error) with the pairs'
        predictive covariance ``cov_m2[K, 2, 2]``, grouped by vehicle for
        the lane map (the pairs' order, stable-sorted by vehicle, given as the lane map's
        row order: no sorted copies, no index arrays of the points' size)."""
        cfg = self.config
        pv = np.asarray(pv, int)
        o = np.argsort(pv, kind="stable")  # vehicle order: each vehicle's pairs (rows of points) as one block
        fxy = np.asarray(fix.xy_m, float)[pv]
        # [K, P] each, contiguous (the lane map reads them without copies), made in place:
        # no [K, P, 2] sum of the two deviations
        x = np.add(gc[..., 0], mu[..., 0])
        np.subtract(fxy[:, 0:1], x, out=x)
        y = np.add(gc[..., 1], mu[..., 1])
        np.subtract(fxy[:, 1:2], y, out=y)
        vel = None
        if cfg.use_heading and fix.vel_mps is not None:
            vel = np.nan_to_num(np.asarray(fix.vel_mps, float)[pv][:, None, :])
        cov = np.asarray(cov_m2, float)[:, None, :, :]
        return road_measurement(self.lane_map, x, y, cov, vel_mps=vel, group=pv[:, None],
                                heading_deg=self._pair_heading(pv, fix), row_order=o,
                                **{**road_settings(cfg), "min_sigma_m": NUMERICAL_MIN_SIGMA_M})

    def _pair_estimates(self, order, w, gc, states: "PairStates") -> tuple[np.ndarray, np.ndarray]:
        """``(error_m[K, 2], cov_m2[K, 2, 2])`` of the pairs in the caller's order."""
        err, cov = pair_moments(w, gc, states.mu, states.cov)
        inv = np.empty_like(order)
        inv[order] = np.arange(order.size)
        return err[inv], cov[inv]

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """Weighted mean ``[F, S]`` and covariance ``[F, S, S]`` of the common errors."""
        w = np.exp(self.log_w)
        mean = np.einsum("fp,fps->fs", w, self.bias_m)
        d = self.bias_m - mean[:, None, :]
        cov = np.swapaxes(d * w[:, :, None], 1, 2) @ d  # batched matmul (3-operand einsum is ~6x slower)
        return mean, cov

    def resample_if_needed(self) -> np.ndarray:
        """Systematic resampling of the filters whose ESS < threshold; returns the mask ``[F]``.

        One uniform per resampled filter (one draw of shape ``[n_resampled]``); the stored
        members' states follow their particles.
        """
        p = self.n_particles
        ess = effective_sample_size(self.log_w)
        mask = ess < self.config.resample_ess_fraction * p
        if mask.any():
            rows = np.flatnonzero(mask)
            idx = systematic_resample(self.log_w[rows], self.rng.random(len(rows)))
            self.bias_m[rows] = np.take_along_axis(self.bias_m[rows], idx[:, :, None], axis=1)
            self.log_w[rows] = -np.log(p)
            _reorder_states(self._stored, self._stored_row, rows, idx)
        return mask

    def fuse(self, dest_row, src_row, count, states=None, pair_filter=None) -> None:
        """ICL fusion: the particles of filters ``dest`` drawn from the sets of ``src``.

        Triples ``(dest_row[T], src_row[T], count[T])``, grouped by destination in the
        order given; each destination's counts sum to ``P``. From each source ``count``
        particles are drawn by systematic resampling on its weights (one uniform per
        triple, one draw of shape ``[T]``), all from the sets as they are *before* this
        call (so the order of the destinations does not matter); a destination's draws are
        stacked in triple order and get equal weights. Filters not named keep their
        particles and weights. ``states`` (:class:`PairStates` of this update's pairs, road
        conditioning, with ``pair_filter[K]`` their filter rows): a new particle takes its
        members' states from one of the destination's own particles (the one drawn, or for
        an imported particle one drawn by the destination's weights: one more uniform per
        destination).
        """
        dest = np.asarray(dest_row, dtype=int).ravel()
        src = np.asarray(src_row, dtype=int).ravel()
        cnt = np.asarray(count, dtype=int).ravel()
        keep = cnt > 0
        dest, src, cnt = dest[keep], src[keep], cnt[keep]
        if dest.size == 0:
            return
        p = self.n_particles
        rows = np.unique(dest)
        if np.any(np.bincount(dest, weights=cnt, minlength=self.n_filters)[rows] != p):
            raise IclError("fuse: the counts of each destination filter must sum to the particle count")
        u = self.rng.random(dest.size)
        cw = np.cumsum(np.exp(self.log_w), axis=1)
        cw /= cw[:, -1:]
        flat = (cw + np.arange(self.n_filters)[:, None]).ravel()
        t = np.repeat(np.arange(dest.size), cnt)  # the triple of each draw
        k = np.arange(t.size) - np.repeat(np.cumsum(cnt) - cnt, cnt)  # draw index within its triple
        pos = (u[t] + k) / cnt[t] + src[t]
        idx = np.clip(np.searchsorted(flat, pos, side="right") - src[t] * p, 0, p - 1)
        drawn = self.bias_m[src[t], idx]  # [sum(cnt), S], in triple order
        order = np.argsort(dest[t], kind="stable")  # group the draws by destination
        new = self.bias_m.copy()
        new[rows] = drawn[order].reshape(rows.size, p, -1)
        if states is not None:
            # each new particle's member states: from one of the destination's own particles
            # (the drawn one, or for an imported particle one drawn by the own weights)
            own = np.where(src[t] == dest[t], idx, -1)[order].reshape(rows.size, p)
            u_own = self.rng.random(rows.size)
            for r_i, d in enumerate(rows):
                miss = own[r_i] < 0
                if miss.any():
                    own[r_i, miss] = systematic_indices(self.log_w[d], int(miss.sum()), u_own[r_i])
            _reorder_states(states, np.asarray(pair_filter, int), rows, own)
            _reorder_states(self._stored, self._stored_row, rows, own)  # and the members that missed this update
        self.bias_m = new
        self.log_w[rows] = -np.log(p)
        self._fresh[rows] = False

    def step(self, dt_s: float, pair_filter, pair_vehicle, fix: FixInput, fusion=None) -> BankStep:
        """Satellites -> predict -> (fusion) -> update -> estimate -> resample. Filters already set.

        ``fusion``: ``(dest_row, src_row, count)`` triples for :meth:`fuse`, applied to the
        predicted sets before this update's likelihoods (ICL).
        """
        cfg = self.config
        self.set_satellites(fix.prn, fix.prior_sigma_m)
        self.predict(dt_s)
        pf = np.asarray(pair_filter, dtype=int).ravel()
        pv = np.asarray(pair_vehicle, dtype=int).ravel()
        # the pairs in the update's order from the start: their states are made in it (no copy)
        order = self.pair_order(pf, pv, fix) if pf.size and self.n_filters else None
        if order is not None:
            pf, pv = pf[order], pv[order]
        states = None
        if cfg.use_road and cfg.road_conditioning and pf.size:
            states = self.pair_states(pf, pv, fix)
            self._prune_stored(pf, states)  # the stored pairs renewed now are done with: before the fusion reorders them
        if fusion is not None:
            self.fuse(*fusion, states=states, pair_filter=pf)
        ess = self.update(pf, pv, fix, states=states)
        mean, cov = self.estimate()
        resampled = self.resample_if_needed()
        if pf.size and (cfg.recovery_fraction > 0 or cfg.recovery_burst_fraction > 0):
            self.inject(pf, pv, fix)
        err, pcov = self.last_pairs if self.last_pairs is not None else (None, None)
        if order is not None:  # back to the caller's order of the pairs
            inv = np.empty_like(order)
            inv[order] = np.arange(order.size)
            err = None if err is None else err[inv]
            pcov = None if pcov is None else pcov[inv]
            self.last_pairs = None if self.last_pairs is None else (err, pcov)
            self._ambiguous = self._ambiguous[inv] if len(self._ambiguous) == order.size else self._ambiguous
        return BankStep(mean, cov, ess, resampled, err, pcov)

    def inject(self, pair_filter, pair_vehicle, fix: FixInput) -> np.ndarray:
        """Recovery from a wrong or lost mode (sensor resetting, Lenser & Veloso 2000, with a
        mixture proposal): in every filter with members, ``recovery_fraction`` times the
        share of its members whose direction of travel is unknown (standing since they
        appeared, on a road of two directions: matched to the lanes of both) of its particles, those with the lowest weights, are
        replaced by draws around its own particles,
        shifted in the position domain: ``C' = C_a + G+ d``, ``a`` drawn by weight, ``d ~
        N(0, recovery_sigma_m^2 I_2)``, ``G+`` the minimum-norm inverse of the members'
        mean bias-to-position map (so every member moves by about ``d``: the shifts that a
        lane-level ambiguity is made of). When a filter's fit (:meth:`_note_fit`) has stayed
        below ``log(recovery_trigger)`` per member for ``recovery_updates`` updates (its
        members' positions no longer fit any lane), a burst replaces
        ``recovery_burst_fraction`` of its particles with shifts of
        ``recovery_burst_sigma_m`` instead. The new particles take their ancestor's member
        states and the filter's mean weight. Returns the mask of filters that burst.
        """
        cfg = self.config
        pf = np.asarray(pair_filter, int)
        pv = np.asarray(pair_vehicle, int)
        f, p, s = self.n_filters, self.n_particles, len(self.prn)
        rows = np.unique(pf)
        if len(self._low_fit) != f:
            self._low_fit = np.zeros(f, dtype=int)
        low = np.zeros(f, bool)
        low[rows] = self.fit[rows] < np.log(cfg.recovery_trigger)
        self._low_fit = np.where(low, self._low_fit + 1, 0)
        burst = self._low_fit >= cfg.recovery_updates
        self._low_fit[burst] = 0
        self.bursts += int(burst.sum())
        # the lane-level ambiguity the steady redraws guard against is that of members whose
        # direction is unknown (standing since they appeared, or heading not used) on a road
        # of two directions: a member of known direction is matched to the lanes of its own
        # direction only, which rules the opposite-lane modes out (the last update's pairs,
        # when they are the ones given)
        if len(self._ambiguous) == pf.size:
            unknown = self._ambiguous.astype(float)
        else:
            unknown = self._heading_unknown(pv, fix).astype(float)
        share = np.zeros(f)
        share[rows] = (np.bincount(pf, weights=unknown, minlength=f) / np.maximum(np.bincount(pf, minlength=f), 1))[rows]
        frac = np.where(burst, cfg.recovery_burst_fraction, cfg.recovery_fraction * share)
        sigma = np.where(burst, cfg.recovery_burst_sigma_m, cfg.recovery_sigma_m)
        m = np.zeros(f, dtype=int)
        m[rows] = np.round(frac[rows] * p).astype(int)
        todo = np.flatnonzero(m > 0)
        if todo.size == 0 or s == 0:
            return burst
        # members' mean map per filter and its minimum-norm inverse
        g = np.nan_to_num(np.asarray(fix.bias_to_xy, float))[pv]  # [K, 2, S]
        gsum = np.zeros((f, 2, s))
        np.add.at(gsum, pf, g)
        gbar = gsum[todo] / np.bincount(pf, minlength=f)[todo][:, None, None]
        ggt = gbar @ np.swapaxes(gbar, 1, 2) + 1e-9 * np.eye(2)
        ginv = np.swapaxes(gbar, 1, 2) @ np.linalg.inv(ggt)  # [T, S, 2]
        # draws: one uniform per filter (ancestors), then the shifts [sum m, 2]
        u = self.rng.random(todo.size)
        d = self.rng.standard_normal((int(m[todo].sum()), 2))
        # all filters at once: draw n of filter t (flat, in filter order) replaces its n-th
        # lowest-weight particle by a shifted copy of its n-th systematic draw
        n_t = m[todo]
        t_of = np.repeat(np.arange(todo.size), n_t)
        k_of = np.arange(t_of.size) - np.repeat(np.cumsum(n_t) - n_t, n_t)
        lw = self.log_w[todo]
        slots = np.argsort(lw, axis=1, kind="stable")[t_of, k_of]  # the lowest weights
        anc = _systematic_draws(lw, n_t, u)  # [sum m]
        shift = np.einsum("ki,ksi->ks", d * sigma[todo][t_of, None], ginv[t_of])  # [sum m, S]
        rows_of = todo[t_of]
        self.bias_m[rows_of, slots] = self.bias_m[rows_of, anc] + shift
        self.log_w[rows_of, slots] = (logsumexp(lw, axis=1) - np.log(p))[t_of]  # the filter's mean weight
        k = np.flatnonzero(np.isin(self._stored_row, todo))
        if k.size:  # the new particles take their ancestors' member states
            t_k = np.searchsorted(todo, self._stored_row[k])  # todo is sorted (flatnonzero)
            # [T, max m] slots and ancestors per filter, padded with the filter's last pair
            # (a repeated assignment of the same value)
            width = int(n_t.max())
            last = np.cumsum(n_t) - 1
            pad = np.minimum(np.arange(width)[None, :], n_t[:, None] - 1) + (last - n_t + 1)[:, None]
            s_k, a_k = slots[pad][t_k], anc[pad][t_k]  # [K', width]
            self._stored.mu[k[:, None], s_k] = self._stored.mu[k[:, None], a_k]
            self._stored.log_z[k[:, None], s_k] = self._stored.log_z[k[:, None], a_k]
        self.log_w[todo] = normalise_log_weights(self.log_w[todo])
        return burst

    # -- positions ------------------------------------------------------------------------
    @staticmethod
    def corrected_positions(bias_m: np.ndarray, pair_filter, pair_vehicle, fix: FixInput) -> np.ndarray:
        """``xy_i - G_i @ C_hat_f`` for pairs ``(f, i)``: ``[K, 2]`` network metres.

        ``bias_m[F, S]`` is a per-filter common-error estimate (e.g. from :meth:`estimate`);
        the projection is linear, so this equals the weighted mean of the particles'
        positions.
        """
        pf = np.asarray(pair_filter, int)
        pv = np.asarray(pair_vehicle, int)
        g = np.asarray(fix.bias_to_xy, float)[pv]
        return np.asarray(fix.xy_m, float)[pv] - np.einsum("kds,ks->kd", g, np.asarray(bias_m)[pf])


def fix_input_from_receiver(
    fix,
    prn,
    *,
    pr_m=None,
    sat_ecef_m=None,
    frame=None,
    sigma_m=None,
    valid=None,
    vehicle_key=None,
    heading_deg=None,
    prior_sigma_m=None,
) -> FixInput:
    """A :class:`FixInput` from a :class:`icl_sumo.gnss.receiver.ReceiverFix`.

    With ``pr_m[V, S]``, ``sat_ecef_m[S, 3]``, ``frame`` and ``sigma_m[V, S]`` also the
    residual likelihood terms: the pre-fit residual and geometry at each vehicle's fix
    (one :func:`~icl_sumo.gnss.solution.kf_update` at the fix, used only for its
    ``innovation_m`` and ``h``), and ``A_i`` from :func:`residual_information`.
    Without them the fast filter uses the road likelihood only. ``vehicle_key[V]``,
    ``heading_deg[V]``, ``prior_sigma_m[S]``: :attr:`FixInput.vehicle_key`,
    :attr:`FixInput.heading_deg`, :attr:`FixInput.prior_sigma_m`.
    """
    xy = np.asarray(fix.xy_m, float)
    g = np.nan_to_num(np.asarray(fix.bias_to_xy, float))
    vel = getattr(fix, "vel_mps", None)
    vel = None if vel is None else np.asarray(vel, float)
    if pr_m is None or sat_ecef_m is None or frame is None:
        return FixInput(np.asarray(prn, int), xy, np.asarray(fix.cov_xy_m2, float), g, vel_mps=vel,
                        vehicle_key=vehicle_key, heading_deg=heading_deg, prior_sigma_m=prior_sigma_m)

    pr = np.atleast_2d(np.asarray(pr_m, float))
    v, s = pr.shape
    ok = np.isfinite(pr) if valid is None else (np.asarray(valid, bool) & np.isfinite(pr))
    sig = np.broadcast_to(np.asarray(1.0 if sigma_m is None else sigma_m, float), (v, s))
    good = np.isfinite(xy).all(axis=1)
    mean = np.zeros((v, 6))
    mean[:, [IX, IY]] = np.where(good[:, None], xy, 0.0)
    mean[:, IB] = np.where(good, np.nan_to_num(np.asarray(fix.clock_m, float)), 0.0)
    up = kf_update(mean, np.broadcast_to(np.eye(6), (v, 6, 6)), np.where(ok, pr, 0.0), sat_ecef_m, frame, sig, ok)
    a = residual_information(up.h[..., [IX, IY, IB]], sig, ok)
    a[~good] = 0.0
    nu = np.where(ok & good[:, None], up.innovation_m, 0.0)
    return FixInput(np.asarray(prn, int), xy, np.asarray(fix.cov_xy_m2, float), g, a, nu, vel, vehicle_key, heading_deg,
                    prior_sigma_m)

