"""The members' road-conditioned fix errors: :class:`PairStates` of (filter, member) pairs,
and the bank's store of them between updates (:class:`PairStore`).

The vehicle states are not carried per particle (the steady-state projection, docs/design.md):
conditioned on particle ``p``, member ``i``'s position is its own fix minus the effect of
the bias hypothesis and of its fix-error estimate, ``xy_i - G_i C_p - mu[p]``. With road
conditioning ``mu`` and its covariance are kept per (filter, member) pair and particle;
the store keeps the pairs of the last updates (filter rows in the bank's current
numbering), renumbers them when the filters change (:meth:`PairStore.carry`), lets them
follow their particles through resampling and fusion (:meth:`PairStore.follow`), drops
them after ``state_memory_s`` (:meth:`PairStore.prune`) and predicts them to an update
(:meth:`PairStore.predicted`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import IclError
from ..state_kernels import compact_rows, gather_particles, neighbour_counts, predicted_states
from .inputs import FixInput, satellite_mask


def floor_covariance(cov_m2: np.ndarray, min_sigma_m: float) -> np.ndarray:
    """2 x 2 covariances ``[..., 2, 2]`` with their smallest eigenvalue raised to at least
    ``min_sigma_m^2`` (by adding a multiple of the identity: the directions stay)."""
    c = np.asarray(cov_m2, float)
    tr = c[..., 0, 0] + c[..., 1, 1]
    det = c[..., 0, 0] * c[..., 1, 1] - c[..., 0, 1] * c[..., 1, 0]
    lam_min = 0.5 * tr - np.sqrt(np.maximum(0.25 * tr * tr - det, 0.0))
    add = np.maximum(min_sigma_m * min_sigma_m - lam_min, 0.0)
    return c + add[..., None, None] * np.eye(2)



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
    member's satellites then (a change renews its fix error); r_cov: ``[K, 2, 2]`` the
    fix's own error covariance ``R`` then (``fix_cov_scale`` times what its receiver
    reported, floored), the scale against which the state's information is kept
    (:func:`rescaled_covariance`; None: not known); map_var: ``[K]`` the variance per axis
    of the map's offset the state holds besides the fix error (:func:`held_map_variances`;
    None: it holds none) [m^2]. The bank's stored states keep ``mu``
    and ``log_z`` in float32 with ``estimation.compute.store_float32``.
    """

    key: np.ndarray
    mu: np.ndarray
    cov: np.ndarray
    log_z: np.ndarray
    standing: np.ndarray
    t_s: np.ndarray
    sats: np.ndarray
    r_cov: np.ndarray | None = None
    map_var: np.ndarray | None = None

    def take(self, idx: np.ndarray) -> "PairStates":
        return PairStates(self.key[idx], self.mu[idx], self.cov[idx], self.log_z[idx], self.standing[idx],
                          self.t_s[idx], self.sats[idx], None if self.r_cov is None else self.r_cov[idx],
                          None if self.map_var is None else self.map_var[idx])

    def keep(self, idx: np.ndarray) -> "PairStates":
        """:meth:`take` of increasing rows ``idx``, the large arrays compacted in place
        (:func:`.state_kernels.compact_rows`: this object's arrays are changed; no copy of
        their size). For the bank's own stored states, which nothing else holds."""
        return PairStates(self.key[idx], compact_rows(self.mu, idx), self.cov[idx], compact_rows(self.log_z, idx),
                          self.standing[idx], self.t_s[idx], self.sats[idx], None if self.r_cov is None else self.r_cov[idx],
                          None if self.map_var is None else self.map_var[idx])

    @staticmethod
    def empty(n_particles: int) -> "PairStates":
        return PairStates(np.zeros(0, np.uint64), np.zeros((0, n_particles, 2)), np.zeros((0, 2, 2)),
                          np.zeros((0, n_particles)), np.zeros(0, bool), np.zeros(0), np.zeros(0, np.uint64),
                          np.zeros((0, 2, 2)))


def rescaled_covariance(p_m2: np.ndarray, r_then_m2: np.ndarray, r_now_m2: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """The predicted covariance of a fix-error state ``[K, 2, 2]`` whose fix's own error
    covariance went from ``R_then`` to ``R_now`` as it decorrelated by ``rho[K]``: the
    state's covariance relative to its fix's, ``N = L_then^-1 P L_then^-T`` (``L L^T = R``),
    relaxes to the identity, ``P_now = L_now (rho^2 N + (1 - rho^2) I) L_now^T``. A state
    that knows nothing beyond its fix (``P = R_then``) predicts to ``R_now`` whatever
    ``R_then`` was: a receiver that has just started reports metres and converges to
    decimetres within a minute, and its state follows it instead of keeping the metres for
    the fix error's correlation time (150 s: the ellipses of issue 24 that were twice too
    wide). What conditioning on the road taught it (``N < I`` across the lane) fades with
    ``rho^2``, as the Gauss-Markov fix error's information does."""
    l_then = np.linalg.cholesky(r_then_m2)
    l_now = np.linalg.cholesky(r_now_m2)
    x = np.linalg.solve(l_then, p_m2)  # L^-1 P
    n = np.linalg.solve(l_then, np.swapaxes(x, -1, -2))  # L^-1 (L^-1 P)^T = L^-1 P L^-T
    r2 = np.square(np.asarray(rho, float))[:, None, None]
    m = r2 * 0.5 * (n + np.swapaxes(n, -1, -2)) + (1.0 - r2) * np.eye(2)
    out = l_now @ m @ np.swapaxes(l_now, -1, -2)
    return 0.5 * (out + np.swapaxes(out, -1, -2))


def held_map_variance(config) -> float:
    """``M`` [m^2]: the variance per axis of the map's error that the members' states hold
    (``road.map_sigma_m^2`` when ``road.map_error_length_m > 0``), else 0: the map's error,
    if any, is white and widens the road likelihood instead (:func:`likelihood_map_sigma`)."""
    road = config.road
    return float(road.map_sigma_m) ** 2 if road.map_error_length_m > 0.0 else 0.0


def map_neighbour_counts(pf: np.ndarray, xy_m: np.ndarray, length_m: float,
                         heading_deg: np.ndarray | None = None, kernel: str = "exponential") -> np.ndarray:
    """``c [K]``: for each pair, the members of its filter ``pf[K]`` (itself included) that
    share its stretch of map, ``sum_j k(|x_k - x_j|) cos^2(h_k - h_j)`` over the filter's
    pairs at positions ``xy_m[K, 2]`` on lanes of directions ``heading_deg[K]`` (a car
    measures the offset across its lane: two cars on one street share it, two on crossing
    streets measure its two components; NaN or None: direction unknown, counted whole);
    ``k(d) = exp(-d / L)`` (``kernel = "exponential"``) or ``exp(-d^2 / 2 L^2)``
    (``"gaussian"``), ``L = length_m``. Compiled, filter by filter
    (:func:`..state_kernels.neighbour_counts`); :func:`map_neighbour_counts_numpy` is its
    reference (equal to rounding)."""
    pf = np.asarray(pf, int)
    k = pf.size
    if k == 0:
        return np.zeros(0)
    order = np.argsort(pf, kind="stable")
    starts = np.flatnonzero(np.r_[True, np.diff(pf[order]) != 0, True])
    xy = np.asarray(xy_m, float)
    h = np.full(k, np.nan) if heading_deg is None else np.radians(np.asarray(heading_deg, float))
    out = np.empty(k)
    neighbour_counts(starts, order, np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1]), np.cos(h),
                     np.sin(h), kernel == "gaussian", 1.0 / float(length_m), out)
    return out


def map_neighbour_counts_numpy(pf: np.ndarray, xy_m: np.ndarray, length_m: float,
                               heading_deg: np.ndarray | None = None, kernel: str = "exponential") -> np.ndarray:
    """The reference of :func:`map_neighbour_counts`: one padded ``[F', M, M]`` block (``M``
    the largest member count)."""
    pf = np.asarray(pf, int)
    k = pf.size
    if k == 0:
        return np.zeros(0)
    rows, frow = np.unique(pf, return_inverse=True)
    order = np.argsort(frow, kind="stable")
    cnt = np.bincount(frow, minlength=len(rows))
    slot = np.empty(k, dtype=int)
    slot[order] = np.arange(k) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    pad = np.full((len(rows), int(cnt.max()), 2), np.nan)
    pad[frow, slot] = np.asarray(xy_m, float)
    d = np.hypot(pad[:, :, None, 0] - pad[:, None, :, 0], pad[:, :, None, 1] - pad[:, None, :, 1])  # [F', M, M]
    r = d / float(length_m)
    w = np.exp(-0.5 * r * r) if kernel == "gaussian" else np.exp(-r)  # (padding: NaN, not counted)
    if heading_deg is not None:
        hp = np.full((len(rows), int(cnt.max())), np.nan)
        hp[frow, slot] = np.radians(np.asarray(heading_deg, float))
        align = np.cos(hp[:, :, None] - hp[:, None, :]) ** 2
        w = w * np.where(np.isnan(align) & ~np.isnan(w), 1.0, align)  # unknown direction: whole
    c = np.nansum(w, axis=2)
    return c[frow, slot]


def held_map_variances(config, pf: np.ndarray, xy_m: np.ndarray, lane_map=None,
                       vehicle: np.ndarray | None = None) -> np.ndarray | None:
    """``M [K]`` [m^2] the map's variance per axis the states of pairs ``pf[K]`` (members
    at ``xy_m[K, 2]``) hold, or None when they hold none (:func:`held_map_variance` 0).

    Members of one filter that drive on the same stretch of map share its offset, which a
    filter that takes their lanes as independent counts once per member: to the filter
    the shared offset looks like a common error, and ``n`` members make it ``n`` times as
    sure of it. Each member's share is discounted by the members around it
    (:func:`map_neighbour_counts`, by the offsets' correlation ``map_error_kernel`` over
    ``map_error_length_m`` and the directions of their nearest lanes in ``lane_map`` when
    given): ``M_k = map_sigma^2 c_k``, so that
    ``n`` members on one street carry the information of one (the inflation of correlated
    measurements by their count); members far apart, or on crossing streets, keep
    ``map_sigma^2``."""
    m2 = held_map_variance(config)
    if m2 <= 0.0:
        return None
    if not config.road.map_shared:
        return np.full(len(pf), m2)
    head = None
    if lane_map is not None and len(pf):
        # one lane query per member position, not per pair: a vehicle is a member of many
        # filters, at the same fix in each (``vehicle[K]``, the pairs' vehicles, when given:
        # the same positions found by their integer keys, not by sorting rows of floats)
        xy = np.asarray(xy_m, float)
        if vehicle is not None:
            _, first, inv = np.unique(np.asarray(vehicle), return_index=True, return_inverse=True)
            pos = xy[first]
        else:
            pos, inv = np.unique(xy, axis=0, return_inverse=True)
        head = lane_map.nearest(pos[:, 0], pos[:, 1], max_dist_m=config.road.match_max_dist_m).heading_deg[inv.ravel()]
    return m2 * map_neighbour_counts(pf, xy_m, config.road.map_error_length_m, head, config.road.map_error_kernel)


def likelihood_map_sigma(config) -> float:
    """The map's 1-sigma the road likelihood adds [m]: ``road.map_sigma_m``, or 0 when the
    members' states hold the map's error (:func:`held_map_variance`: their covariance has it)."""
    return 0.0 if held_map_variance(config) > 0.0 else float(config.road.map_sigma_m)


def sqrtm_spd2(a_m2: np.ndarray) -> np.ndarray:
    """The symmetric square root of 2 x 2 symmetric positive-definite matrices ``[..., 2,
    2]``, in closed form: ``(A + sqrt(det A) I) / sqrt(tr A + 2 sqrt(det A))``."""
    a = np.asarray(a_m2, float)
    sd = np.sqrt(np.maximum(a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0], 0.0))
    t = np.sqrt(a[..., 0, 0] + a[..., 1, 1] + 2.0 * sd)
    return (a + sd[..., None, None] * np.eye(2)) / t[..., None, None]


def fix_share(r_m2: np.ndarray, m_m2) -> np.ndarray:
    """``A = R (R + M I)^-1 [..., 2, 2]`` (``M`` a scalar or ``[...]``; symmetric: ``R`` and ``R + M I`` commute): the
    fix error's share of a state that holds the fix error (covariance ``R``) and the map's
    offset (``M I``) as their sum. Given the sum, the fix error's mean is ``A mu`` and its
    covariance ``R - A (S - P) A`` (``S = R + M I``, ``P`` the sum's): exact for what one
    measurement of the sum teaches, the collapsed state's rule after several."""
    r = np.asarray(r_m2, float)
    s = r + np.asarray(m_m2, float)[..., None, None] * np.eye(2)
    det = s[..., 0, 0] * s[..., 1, 1] - s[..., 0, 1] * s[..., 1, 0]
    inv = np.stack([np.stack([s[..., 1, 1], -s[..., 0, 1]], -1), np.stack([-s[..., 1, 0], s[..., 0, 0]], -1)], -2)
    out = r @ (inv / det[..., None, None])
    return 0.5 * (out + np.swapaxes(out, -1, -2))


def held_map_prediction(p_m2: np.ndarray, r_then_m2: np.ndarray, r_now_m2: np.ndarray, m_then_m2, m_now_m2,
                        rho_fix: np.ndarray, rho_map: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The prediction of ``K`` states that hold a fix error and the map's offset as their
    sum ``d = f + m`` (prior covariances ``R`` and ``M I``, decaying by ``rho_fix[K]`` and
    ``rho_map[K]``): ``(gamma [K, 2, 2], cov [K, 2, 2])`` with the predicted mean ``gamma
    mu`` and covariance. ``m_then_m2, m_now_m2``: ``M`` then and now (scalars or ``[K]``:
    :func:`held_map_variances`).

    The state is collapsed (one 2-D sum, not the two parts): its parts are split in the
    proportion of their priors, ``f = A d``, ``m = B d`` (``A = R S^-1``, ``B = M S^-1``,
    ``S = R + M I``), so ``gamma = rho_fix A + rho_map B`` and what the state learnt,
    ``D = S - P``, fades as ``gamma D gamma``: ``P_now = S_now - gamma D gamma``, taken, as
    :func:`rescaled_covariance` takes it, relative to the sum's prior then and now
    (``S^1/2``, which commutes with ``gamma``), so a fix whose reported error shrank
    predicts to its new prior. With ``M = 0`` it is :func:`rescaled_covariance` (the
    symmetric root for the Cholesky factor). Exact for one measurement of the sum; after
    several it forgets the map's part at the blend of the two rates."""
    eye = np.eye(2)
    s_then = np.asarray(r_then_m2, float) + np.asarray(m_then_m2, float)[..., None, None] * eye
    s_now = np.asarray(r_now_m2, float) + np.asarray(m_now_m2, float)[..., None, None] * eye
    a = fix_share(r_then_m2, m_then_m2)
    rf = np.asarray(rho_fix, float)[:, None, None]
    rm = np.asarray(rho_map, float)[:, None, None]
    gamma = rf * a + rm * (eye - a)
    h_then = sqrtm_spd2(s_then)
    hi_then = np.linalg.inv(h_then)
    n = hi_then @ np.asarray(p_m2, float) @ hi_then  # the state's covariance relative to its prior
    d = eye - 0.5 * (n + np.swapaxes(n, -1, -2))
    h_now = sqrtm_spd2(s_now)
    out = h_now @ (eye - gamma @ d @ gamma) @ h_now
    return gamma, 0.5 * (out + np.swapaxes(out, -1, -2))


def fix_error_covariance(reported_m2: np.ndarray, config) -> np.ndarray:
    """``R [..., 2, 2]``: the covariance a fix's error is taken to have, ``fix_cov_scale``
    times what its receiver reported (``reported_m2[..., 2, 2]``), floored at
    ``road.min_cross_sigma_m`` (:func:`floor_covariance`). A member's fix-error state
    starts from it and relaxes to it (the fast filter's pairs, :meth:`PairStore.predicted`;
    the exact filter's per-particle states, of its EKF's own covariance)."""
    return floor_covariance(config.fix_cov_scale * np.asarray(reported_m2, float), config.road.min_cross_sigma_m)


def fix_error_decay(age_s: np.ndarray, same_satellites: np.ndarray, config) -> np.ndarray:
    """``rho [K]`` of fix-error states last updated ``age_s[K]`` ago: ``exp(-age /
    fix_error_tau_s)`` (0 for ``fix_error_tau_s = 0``: a white fix error), and 0 where the
    member's satellites changed since (``same_satellites[K]`` false: a new fix error)."""
    age = np.asarray(age_s, float)
    tau = config.fix_error_tau_s
    r = np.exp(-age / tau) if tau > 0 else np.zeros(age.shape)
    return np.where(np.asarray(same_satellites, bool), r, 0.0)


def map_error_decay(age_s: np.ndarray, pv: np.ndarray, fix: FixInput, config) -> np.ndarray:
    """``rho_map [K]`` of the map's offset held in states last updated ``age_s[K]`` ago by
    members ``pv[K]``: ``exp(-d / road.map_error_length_m)`` with ``d`` the distance driven
    since, the fix's speed times the age (the map's error is a field along the road: a car
    that stands keeps its offset, whatever its fix error does). Without velocities, 0 (a
    new offset: no memory claimed)."""
    if fix.vel_mps is None:
        return np.zeros(len(pv))
    vel = np.nan_to_num(np.asarray(fix.vel_mps, float)[pv])
    d = np.hypot(vel[:, 0], vel[:, 1]) * np.asarray(age_s, float)
    return np.exp(-d / config.road.map_error_length_m)


def pair_hash(rows: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """``[K]`` uint64 hash of (filter row, member key) pairs, for sorted lookups (equality
    of row and key is checked after the lookup, so a collision cannot mix pairs up)."""
    with np.errstate(over="ignore"):
        return np.asarray(keys, np.uint64) ^ (np.asarray(rows, np.int64).astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15))


def lookup_pairs(rows_a, keys_a, rows_q, keys_q) -> np.ndarray:
    """For each query pair ``(rows_q[Q], keys_q[Q])`` the index of the same pair in
    ``(rows_a[A], keys_a[A])``, or -1."""
    out = np.full(len(rows_q), -1, dtype=np.int64)
    if len(rows_a) == 0 or len(rows_q) == 0:
        return out
    ha = pair_hash(rows_a, keys_a)
    order = np.argsort(ha, kind="stable")
    hs = ha[order]
    hq = pair_hash(rows_q, keys_q)
    pos = np.minimum(np.searchsorted(hs, hq), len(hs) - 1)
    cand = order[pos]
    ok = (hs[pos] == hq) & (np.asarray(rows_a)[cand] == np.asarray(rows_q)) & (np.asarray(keys_a)[cand] == np.asarray(keys_q))
    out[ok] = cand[ok]
    return out


def reorder_states(states: PairStates, pair_filter: np.ndarray, rows: np.ndarray, anc: np.ndarray) -> None:
    """In place: pairs of filter ``rows[r]`` take their particles' states from ancestors
    ``anc[r, P]``."""
    if len(rows) == 0 or len(pair_filter) == 0:
        return
    pos = np.full(int(max(rows.max(), pair_filter.max())) + 1, -1, dtype=int)
    pos[rows] = np.arange(len(rows))
    k = np.flatnonzero(pos[pair_filter] >= 0)
    gather_particles(states.mu, states.log_z, k, pos[pair_filter[k]], anc)


def standing_members(pv: np.ndarray, fix: FixInput, standing_speed_mps: float) -> np.ndarray:
    """``[K]`` members that stand still: their receiver's speed below
    ``standing_speed_mps`` (``estimation.road.standing_speed_mps``; unknown speed: not
    standing), or, when the fixes carry directions of travel (``fix.heading_deg``), a
    member that has not driven since it appeared (no direction known: the runner's rule).
    The second keeps a car that never moved standing when its receiver's velocity noise
    crosses the threshold (half the epochs of a standing receiver with 1 m of noise): each
    such crossing would count its lane again, as a new factor instead of a ratio."""
    if fix.vel_mps is None:
        return np.zeros(len(pv), bool)
    vel = np.asarray(fix.vel_mps, float)[pv]
    with np.errstate(invalid="ignore"):
        slow = np.hypot(vel[:, 0], vel[:, 1]) < standing_speed_mps
    if fix.heading_deg is not None:
        slow |= ~np.isfinite(np.asarray(fix.heading_deg, float)[pv])
    return slow


class PairStore:
    """The stored (filter, member) pairs of a bank: ``rows[K']`` their filter rows (in the
    bank's current numbering) and ``states`` (:class:`PairStates`, ``K'`` pairs) their
    members' fix-error states as of their last update. Pairs missing from an update stay
    for ``estimation.road.state_memory_s``; the stored ``mu, log_z`` are in float32 with
    ``estimation.compute.store_float32`` (:meth:`begin_update`)."""

    def __init__(self, n_particles: int) -> None:
        self.n_particles = int(n_particles)
        self.rows = np.zeros(0, dtype=int)
        self.states: PairStates | None = PairStates.empty(self.n_particles)
        self._n_keyless = -1  # vehicles of the last keyless fix input (their row index is their key)
        self._kept: PairStates | None = None  # between begin_update and end_update: the kept pairs' small fields

    def __len__(self) -> int:
        return len(self.rows)

    def carry(self, par: np.ndarray) -> None:
        """Renumber the stored pairs for the new filters ``par[F_new]`` (their parent rows):
        a pair follows its filter to every new filter copied from it (a split gives it to
        each); pairs of filters without a successor are dropped."""
        if len(self.rows) == 0:
            return
        order = np.argsort(par, kind="stable")
        ps = par[order]
        lo = np.searchsorted(ps, self.rows, side="left")
        cnt = np.searchsorted(ps, self.rows, side="right") - lo
        src = np.repeat(np.arange(len(self.rows)), cnt)
        within = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        self.rows = order[np.repeat(lo, cnt) + within]
        if src.size == len(self.states.key) and np.array_equal(src, np.arange(src.size)):
            return  # every pair follows its filter once, in order: renumbered, no copy
        # (pairs dropped only: compacted in place; a split copies)
        self.states = self.states.keep(src) if src.size < 2 or np.all(src[1:] > src[:-1]) else self.states.take(src)

    def follow(self, rows: np.ndarray, anc: np.ndarray) -> None:
        """In place: the stored pairs of filters ``rows[R]`` take their particles' states
        from the ancestors ``anc[R, P]`` (after resampling, fusion or recovery draws)."""
        reorder_states(self.states, self.rows, rows, anc)

    def prune(self, pf: np.ndarray, states: PairStates, t_s: float, memory_s: float) -> None:
        """Drop the stored pairs that this update renews (pairs ``pf[K]`` with keys
        ``states.key``: their states are in ``states`` now) or that are older than
        ``memory_s`` at the bank's time ``t_s``: what is left are the members that missed
        this update, kept for the next ones (:meth:`end_update` stores them after this
        update's pairs). Idempotent."""
        old_row, old = self.rows, self.states
        if not len(old_row):
            return
        keep = (lookup_pairs(pf, states.key, old_row, old.key) < 0) & (t_s - old.t_s <= memory_s)
        if not keep.all():
            idx = np.flatnonzero(keep)
            self.rows, self.states = old_row[idx], old.keep(idx)

    def predicted(self, pf: np.ndarray, pv: np.ndarray, fix: FixInput, t_s: float, config,
                  lane_map=None) -> PairStates:
        """The fix-error states of pairs ``(pf[K], pv[K])`` predicted to the bank's time ``t_s``.

        A stored pair (same filter, or the filter it was copied from, and the same member;
        kept for ``state_memory_s`` when the member missed updates) has its state decay as
        the fix error decorrelates over the time since its last update (``rho = exp(-dt /
        fix_error_tau_s)``; ``rho = 0`` when the member's satellites changed, which renews
        its fix error): ``mu <- rho mu``, and its covariance relaxes to ``R``, the fix's own
        covariance now (``fix_cov_scale`` times the reported one, floored at
        ``min_cross_sigma_m``), relative to the fix's covariance at its last update
        (:func:`rescaled_covariance`: ``cov <- rho^2 cov + (1 - rho^2) R`` when ``R`` stays). A new pair starts at ``mu = 0``, ``cov = R``. A member that
        stood still at its last update keeps the log-likelihood of that update (``log_z``)
        for the ratio of its next one. ``config``: :class:`~icl_sumo.estimation.config.EstimationConfig`.
        """
        cfg = config
        pf = np.asarray(pf, int)
        pv = np.asarray(pv, int)
        if fix.vehicle_key is None and len(self.rows) and fix.n_vehicles != self._n_keyless:
            raise IclError("road conditioning keeps per-vehicle states between updates: pass FixInput.vehicle_key "
                           "(a stable key per vehicle) when the vehicles change; fix: fix_input_from_receiver(..., "
                           "vehicle_key=...)")
        self._n_keyless = fix.n_vehicles
        key = fix.keys[pv]
        k = pf.size
        r_cov = fix_error_covariance(np.asarray(fix.cov_xy_m2, float)[pv], cfg)
        sats = satellite_mask(fix)[pv]
        # not None: the states hold the map's offset too (their sum), M [K] per pair
        m2 = held_map_variances(cfg, pf, np.asarray(fix.xy_m, float)[pv], lane_map, vehicle=pv)
        cov = r_cov + m2[:, None, None] * np.eye(2) if m2 is not None else r_cov.copy()
        rho = np.zeros(k)
        gamma = None
        st = self.states
        src = lookup_pairs(self.rows, st.key, pf, key)
        has = src >= 0
        if has.any():
            has[has] = t_s - st.t_s[src[has]] <= cfg.road.state_memory_s
            s_ = src[has]
            rho[has] = fix_error_decay(t_s - st.t_s[s_], st.sats[s_] == sats[has], cfg)
            if m2 is not None:  # the map's part decays with the distance driven since
                rho_map = map_error_decay(t_s - st.t_s[s_], pv[has], fix, cfg)
                m_then = st.map_var[s_] if st.map_var is not None else m2[has]
                g, cov[has] = held_map_prediction(st.cov[s_], st.r_cov[s_], r_cov[has], m_then, m2[has], rho[has],
                                                  rho_map)
                gamma = np.zeros((k, 2, 2))
                gamma[has] = g
            elif st.r_cov is not None:  # relative to the fix's own covariance then and now
                cov[has] = rescaled_covariance(st.cov[s_], st.r_cov[s_], r_cov[has], rho[has])
            else:
                cov[has] = (rho[has] ** 2)[:, None, None] * st.cov[s_] + (1.0 - rho[has] ** 2)[:, None, None] * r_cov[has]
        src = np.where(has, src, -1)
        use_z = st.standing[np.maximum(src, 0)] & has if len(st.standing) else np.zeros(k, bool)  # stood: its ratio
        if gamma is None:
            mu, log_z = predicted_states(st.mu, st.log_z, src, rho, use_z)  # [K, P, 2], [K, P] (zero: a new pair)
        else:  # mu <- gamma mu (a matrix per pair: the two parts decay at their own rates)
            mu, log_z = predicted_states(st.mu, st.log_z, src, np.ones(k), use_z)
            mu = mu @ np.swapaxes(gamma, 1, 2)
        return PairStates(key, mu, cov, log_z, standing_members(pv, fix, cfg.road.standing_speed_mps), np.full(k, t_s),
                          sats, r_cov, m2)

    def begin_update(self, pf: np.ndarray, states: PairStates, t_s: float, memory_s: float,
                     float32: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Start storing an update of pairs ``pf[K]`` (predicted ``states``): the pairs it
        renews and the expired ones are dropped (:meth:`prune`), and the new stored arrays
        ``(mu[K + K', P, 2], cov[K + K', 2, 2], log_z[K + K', P])`` are made with the kept
        pairs' states in their tail (no concatenation); the caller writes this update's
        pairs into their head, in their order, then calls :meth:`end_update`. The old
        arrays are let go meanwhile (their memory is free for the update)."""
        self.prune(pf, states, t_s, memory_s)
        kept = self.states
        k, p = pf.size, self.n_particles
        n_all = k + len(self.rows)
        dtype = np.float32 if float32 else np.float64  # the stored states' (their memory: config)
        mu_s, cov_s, log_z_s = np.empty((n_all, p, 2), dtype), np.empty((n_all, 2, 2)), np.empty((n_all, p), dtype)
        mu_s[k:], cov_s[k:], log_z_s[k:] = kept.mu, kept.cov, kept.log_z  # the kept pairs now, then freed
        self._kept = PairStates(kept.key, None, None, None, kept.standing, kept.t_s, kept.sats, kept.r_cov,
                                kept.map_var)
        self.states = None
        return mu_s, cov_s, log_z_s

    def end_update(self, pf: np.ndarray, states: PairStates, mu_s: np.ndarray, cov_s: np.ndarray,
                   log_z_s: np.ndarray) -> None:
        """Store the update begun by :meth:`begin_update`: its pairs ``pf[K]`` (keys, flags
        and times from ``states``) first, then the kept ones, over the arrays written."""
        kept, self._kept = self._kept, None
        self.rows = np.concatenate([pf, self.rows])
        self.states = PairStates(np.concatenate([states.key, kept.key]), mu_s, cov_s, log_z_s,
                                 np.concatenate([states.standing, kept.standing]),
                                 np.concatenate([states.t_s, kept.t_s]), np.concatenate([states.sats, kept.sats]),
                                 None if states.r_cov is None or kept.r_cov is None
                                 else np.concatenate([states.r_cov, kept.r_cov]),
                                 None if states.map_var is None or (kept.map_var is None and len(kept.key))
                                 else np.concatenate([states.map_var, np.zeros(0) if kept.map_var is None
                                                      else kept.map_var]))

    def copy_particles(self, rows: np.ndarray, dest: np.ndarray, src: np.ndarray) -> None:
        """In place: in the stored pairs of filters ``rows[T]`` (ascending), particle
        ``dest[t, j]`` takes the states of particle ``src[t, j]`` (``[T, W]`` each; a
        repeated pair assigns the same value again). For particles redrawn around
        ancestors (recovery)."""
        k = np.flatnonzero(np.isin(self.rows, rows))
        if not k.size:
            return
        t_k = np.searchsorted(rows, self.rows[k])
        s_k, a_k = dest[t_k], src[t_k]  # [K', W]
        self.states.mu[k[:, None], s_k] = self.states.mu[k[:, None], a_k]
        self.states.log_z[k[:, None], s_k] = self.states.log_z[k[:, None], a_k]
