"""Recovery from a wrong or lost mode, as correct Monte Carlo moves: :class:`Recovery`
moves the particles of filters of standing cars by Metropolis-Hastings (the posterior
invariant; resample-move, Gilks & Berzuini 2001), and redraws a burst of particles from a
jump model, importance-weighted, when a filter's fit has collapsed.
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from .inputs import FixInput
from .pairs import PairStore
from .resampling import normalise_log_weights, systematic_draws
from .road import measure_road, pair_shift
from .state import BankState


class Recovery:
    """The recovery stage of a bank: per filter the count of consecutive updates with a
    collapsed fit (``low_fit[F]``), the bursts so far (``bursts``), and the moves proposed
    and accepted (``moves``, ``accepted``).

    Two correct Monte Carlo moves (issue 24; the former steady redraws entered with the
    filter's mean weight and no importance correction, which widened every posterior):

    * :meth:`move`, a Metropolis-Hastings move that leaves the posterior invariant, for
      the filters whose members all stand still with their direction unknown (where the
      lane-level modes are, and where the posterior is known in closed form);
    * :meth:`inject`, a burst for a filter whose fit collapsed, drawn from a jump model
      and weighted by it (a defensive mixture: the new particles carry the importance
      weight of the jump's prior probability).
    """

    def __init__(self, config) -> None:
        self.config = config
        self.bursts = 0  # recovery bursts so far (filters whose fit collapsed)
        self.moves = 0  # Metropolis-Hastings proposals so far
        self.accepted = 0  # of which accepted
        self.low_fit = np.zeros(0, dtype=int)  # [F] consecutive updates with a collapsed fit

    @staticmethod
    def wanted(config) -> bool:
        """Whether the configuration asks for recovery at all."""
        return config.recovery.fraction > 0 or config.recovery.burst_fraction > 0

    def move(self, state: BankState, store: PairStore, lane_map, pair_filter, pair_vehicle, fix: FixInput,
             ambiguous: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A Metropolis-Hastings move of the particles of the filters whose members (this
        update's pairs ``(pair_filter[K], pair_vehicle[K])``, in the update's order: the
        store's first ``K`` rows) all stand still with their direction unknown
        (``ambiguous[K]``). Returns the rows moved.

        Why these and how: a member standing still enters every update in ratio form, so
        the weights telescope to its road likelihood now, and the filter's posterior of the
        common errors is ``pi(C) ~ N(C; 0, diag(prior_sigma^2)) prod_i L_i(C)`` (the
        Gauss-Markov marginal of the budget times the members' likelihoods now, their
        stored unconditioned states); such a filter has the lane-level modes that
        resampling loses (a car that never moved cannot tell its lane from the opposite
        one). ``recovery.fraction`` of each filter's particles propose ``C' = C + G+ d``,
        ``d ~ N(0, recovery.sigma_m^2 I_2)`` (``G+`` the minimum-norm inverse of the
        members' mean bias-to-position map: every member moves by about ``d``, a
        symmetric proposal), accepted with probability ``min(1, pi(C') / pi(C))``. The move
        leaves ``pi`` invariant: it cannot widen a posterior that was right, and it lets
        the particles cross between lane modes. An accepted particle's stored likelihoods
        (``log_z``, the next ratio's denominators) become those at ``C'``. A member that
        missed this update is left out of ``pi`` (its factor is held at its last value).
        """
        cfg = self.config
        pf = np.asarray(pair_filter, int)
        pv = np.asarray(pair_vehicle, int)
        k, f, p, s = pf.size, state.n_filters, state.n_particles, len(state.prn)
        st = store.states
        if cfg.recovery.fraction <= 0 or k == 0 or s == 0 or st is None or len(st.standing) < k or len(ambiguous) != k:
            return np.zeros(0, int)
        ok_pair = np.asarray(st.standing[:k], bool) & np.asarray(ambiguous, bool)
        n_pf = np.bincount(pf, minlength=f)
        whole = (n_pf > 0) & (np.bincount(pf, weights=ok_pair, minlength=f) == n_pf)
        sel = np.flatnonzero(whole[pf])  # the pairs of those filters, grouped by filter
        if sel.size == 0:
            return np.zeros(0, int)
        pf_s, pv_s = pf[sel], pv[sel]
        starts = np.flatnonzero(np.r_[True, pf_s[1:] != pf_s[:-1]])
        rows = pf_s[starts]  # [R] in the update's order
        local = np.repeat(np.arange(rows.size), np.diff(np.r_[starts, sel.size]))
        ginv = mean_map_inverse(fix, pf, pv, f, s, rows)  # [R, S, 2]
        # the draws by filter row (ascending), whatever the update's order of the filters
        by_row = np.argsort(np.argsort(rows, kind="stable"), kind="stable")
        z, u_kind, u_pick, u, u_acc = move_draws(rng, rows.size, p, by_row)
        d = proposal_steps(cfg, lane_map, np.asarray(fix.xy_m, float)[pv_s], starts, z, u_kind, u_pick)
        cur = state.bias_m[rows]  # [R, P, S]
        prop = cur + np.einsum("rpi,rsi->rps", d, ginv)
        gc = pair_shift(prop, local, pv_s, fix)  # [K_s, P, 2]
        meas = measure_road(cfg, lane_map, pv_s, fix, gc, np.asarray(st.mu[sel], float), st.cov[sel])
        old = np.asarray(st.log_z[sel], float)
        log_ratio = prior_log_ratio(prop, cur, state.prior_sigma_m) + np.add.reduceat(meas.log_lik - old, starts, axis=0)
        take, acc = move_accepted(cfg.recovery.fraction, u, u_acc, log_ratio)
        state.bias_m[rows] = np.where(acc[..., None], prop, cur)
        st.log_z[sel] = np.where(acc[local], meas.log_lik, old).astype(st.log_z.dtype)
        self.moves += int(take.sum())
        self.accepted += int(acc.sum())
        return rows

    def inject(self, state: BankState, store: PairStore, pair_filter, pair_vehicle, fix: FixInput, fit: np.ndarray,
               rng: np.random.Generator) -> np.ndarray:
        """A burst for the filters of pairs ``(pair_filter[K], pair_vehicle[K])`` whose fit
        collapsed. Returns the mask of filters that burst.

        When a filter's ``fit[F]`` (:func:`.road.road_fit`) has stayed below
        ``log(recovery.trigger)`` per member for ``recovery.updates`` updates (its members'
        positions no longer fit any lane: a satellite anomaly, a mode lost for good),
        ``recovery.burst_fraction`` (``b``) of its particles, those with the lowest weights,
        are replaced by draws from a jump model: ``C' = C_a + G+ d``, ``a`` drawn by weight,
        ``d ~ N(0, recovery.burst_sigma_m^2 I_2)``, ``G+`` the minimum-norm inverse of the
        members' mean bias-to-position map. Only a filter of at least
        ``recovery.burst_min_members`` members bursts: a car alone that fits no lane is
        more likely off the map (a parking lot, a street the map lacks) than the common
        errors of every receiver jumped, and a burst would drag it onto a lane. The model:
        at an update the common errors jump so with probability ``lambda =
        recovery.jump_probability``; the particles are then
        a draw from the mixture proposal ``(1 - b) T + b J`` of the predictive ``(1 -
        lambda) T + lambda J`` (``T`` the Gauss-Markov step, ``J`` the jump), and each new
        particle carries the importance weight ``lambda (1 - b) / ((1 - lambda) b)``
        relative to a kept one (a defensive mixture, Hesterberg 1995): the road decides
        whether the jump happened. The new particles take their ancestor's member states
        (in ``store``).
        """
        cfg = self.config
        pf = np.asarray(pair_filter, int)
        f, p, s = state.n_filters, state.n_particles, len(state.prn)
        rows, n_members = np.unique(pf, return_counts=True)
        # one member alone cannot tell a jump of the common errors (which moves every
        # receiver) from its own excursion off the map: its filter does not burst
        rows = rows[n_members >= cfg.recovery.burst_min_members]
        burst = self.bursting(f, rows, fit)
        m = np.zeros(f, dtype=int)
        m[burst] = int(round(cfg.recovery.burst_fraction * p))
        todo = np.flatnonzero(m > 0)
        if todo.size == 0 or s == 0:
            return burst
        pv = np.asarray(pair_vehicle, int)
        ginv = mean_map_inverse(fix, pf, pv, f, s, todo)  # [T, S, 2]
        # draws: one uniform per filter (ancestors), then the shifts [sum m, 2]
        u = rng.random(todo.size)
        d = rng.standard_normal((int(m[todo].sum()), 2))
        # all filters at once: draw n of filter t (flat, in filter order) replaces its n-th
        # lowest-weight particle by a shifted copy of its n-th systematic draw
        n_t = m[todo]
        t_of = np.repeat(np.arange(todo.size), n_t)
        k_of = np.arange(t_of.size) - np.repeat(np.cumsum(n_t) - n_t, n_t)
        lw = state.log_w[todo]
        # a filter of fewer than P particles (estimation.adaptive) grows by the burst: its
        # empty slots (weight zero, the lowest) are filled first, in slot order
        n_before = state.counts()[todo].copy()
        n_after = np.minimum(p, n_before + n_t)
        state.n_active[todo] = n_after
        slots = np.argsort(lw, axis=1, kind="stable")[t_of, k_of]  # the lowest weights
        anc = systematic_draws(lw, n_t, u)  # [sum m]
        shift = np.einsum("ki,ksi->ks", d * cfg.recovery.burst_sigma_m, ginv[t_of])  # [sum m, S]
        rows_of = todo[t_of]
        state.bias_m[rows_of, slots] = state.bias_m[rows_of, anc] + shift
        b = n_t / n_after  # [T] the share redrawn (of P, or of the grown count)
        lam = cfg.recovery.jump_probability
        log_iw = jump_log_weight(lam, b)  # the jump's importance weight
        # relative to the mean weight of the particles before the burst
        state.log_w[rows_of, slots] = (logsumexp(lw, axis=1) - np.log(n_before) + log_iw)[t_of]
        # the new particles take their ancestors' member states: [T, max m] slots and
        # ancestors per filter, padded with the filter's last pair (a repeated assignment
        # of the same value)
        width = int(n_t.max())
        last = np.cumsum(n_t) - 1
        pad = np.minimum(np.arange(width)[None, :], n_t[:, None] - 1) + (last - n_t + 1)[:, None]
        store.copy_particles(todo, slots[pad], anc[pad])  # todo is sorted (flatnonzero)
        state.log_w[todo] = normalise_log_weights(state.log_w[todo])
        return burst

    def bursting(self, f: int, rows: np.ndarray, fit: np.ndarray) -> np.ndarray:
        """Count the updates of collapsed fit of filters ``rows`` (the others: reset);
        returns the mask ``[F]`` of the filters that burst now (their count reset)."""
        cfg = self.config
        if len(self.low_fit) != f:
            self.low_fit = np.zeros(f, dtype=int)
        low = np.zeros(f, bool)
        low[rows] = fit[rows] < np.log(cfg.recovery.trigger)
        self.low_fit = np.where(low, self.low_fit + 1, 0)
        burst = self.low_fit >= cfg.recovery.updates
        self.low_fit[burst] = 0
        self.bursts += int(burst.sum())
        return burst


def mean_map_inverse(fix: FixInput, pf, pv, f: int, s: int, todo: np.ndarray) -> np.ndarray:
    """``[T, S, 2]`` the minimum-norm inverse of the members' mean bias-to-position map of
    filters ``todo[T]`` (pairs ``(pf[K], pv[K])``)."""
    g = np.nan_to_num(np.asarray(fix.bias_to_xy, float))[pv]  # [K, 2, S]
    gsum = np.zeros((f, 2, s))
    np.add.at(gsum, pf, g)
    gbar = gsum[todo] / np.bincount(pf, minlength=f)[todo][:, None, None]
    ggt = gbar @ np.swapaxes(gbar, 1, 2) + 1e-9 * np.eye(2)
    return np.swapaxes(gbar, 1, 2) @ np.linalg.inv(ggt)


# -- the moves' maths, shared with the exact reference (:mod:`..rbpf_exact`) -------------------
def move_draws(rng: np.random.Generator, n_rows: int, p: int, by_row=None):
    """The random numbers of a Metropolis-Hastings move of ``n_rows`` filters of ``p``
    particles, drawn in one fixed order (the Gaussian steps ``z[R, P, 2]``, then the
    uniforms ``u_kind, u_pick, u, u_acc``, ``[R, P]`` each); ``by_row[R]`` reorders them
    from the filters' row order to the caller's (None: as drawn)."""
    idx = slice(None) if by_row is None else by_row
    z = rng.standard_normal((n_rows, p, 2))[idx]
    u_kind, u_pick, u = (rng.random((n_rows, p))[idx] for _ in range(3))
    u_acc = rng.random((n_rows, p))[idx]
    return z, u_kind, u_pick, u, u_acc


def proposal_steps(config, lane_map, member_xy_m, starts, z, u_kind, u_pick) -> np.ndarray:
    """``[R, P, 2]`` the proposal's position-domain steps of filters whose members stand
    at ``member_xy_m[K_s, 2]`` (their fixes; grouped from ``starts[R]``): half of them
    ``recovery.sigma_m`` Gaussian, half a jump by one lane width across the lane of one of
    the filter's members (picked at random, each sign alike) plus a tenth of that Gaussian
    -- the moves between lane modes that a plain Gaussian step makes rarely. Each part is
    symmetric (a step and its opposite alike likely) and its lanes are those at the
    members' own fixes, not at the particle moved, so the proposal is symmetric and the
    acceptance is the target's ratio."""
    sigma = config.recovery.sigma_m
    d = z * sigma
    xy = np.asarray(member_xy_m, float)
    q = lane_map.nearest(xy[:, 0], xy[:, 1], max_dist_m=config.road.match_max_dist_m)
    lane = np.asarray(q.lane)
    h = np.radians(np.nan_to_num(np.asarray(q.heading_deg, float)))
    jump = np.where((lane >= 0)[:, None], np.stack([-np.cos(h), np.sin(h)], -1)
                    * np.nan_to_num(np.asarray(q.width_m, float))[:, None], 0.0)  # [K_s, 2] one lane across
    n_r = np.diff(np.r_[starts, len(xy)])
    pick = starts[:, None] + np.minimum((u_pick * n_r[:, None]).astype(int), n_r[:, None] - 1)  # [R, P]
    sign = np.where(u_kind < 0.25, -1.0, 1.0)  # u_kind < 0.5: a jump, either way
    lanes_jump = sign[..., None] * jump[pick] + 0.1 * d
    return np.where((u_kind < 0.5)[..., None], lanes_jump, d)


def prior_log_ratio(prop: np.ndarray, cur: np.ndarray, prior_sigma_m) -> np.ndarray:
    """``[..., P]`` ``log N(C'; 0, diag(prior_sigma^2)) - log N(C; 0, ...)`` of proposed
    and current particles ``prop, cur [..., P, S]`` (the move's target's prior part)."""
    sig2 = np.square(np.broadcast_to(prior_sigma_m, (prop.shape[-1],)))
    return -0.5 * ((prop * prop - cur * cur) / sig2).sum(axis=-1)


def move_accepted(fraction: float, u: np.ndarray, u_acc: np.ndarray, log_ratio: np.ndarray):
    """``(take, acc)`` the particles that propose a move (``fraction`` of them, by ``u``)
    and those whose proposal is accepted (``log u_acc < log_ratio``, the target's ratio)."""
    take = (u < fraction) if fraction < 1.0 else np.ones(np.shape(u), bool)
    return take, take & (np.log(u_acc) < log_ratio)


def jump_log_weight(jump_probability: float, share) -> np.ndarray:
    """The log importance weight of a burst's particle relative to a kept one: ``lambda (1
    - b) / ((1 - lambda) b)`` (``b = share`` of the particles redrawn from the jump model,
    ``lambda`` its prior probability at an update; :meth:`Recovery.inject`)."""
    lam, b = jump_probability, np.asarray(share, float)
    return np.log(lam) + np.log1p(-b) - np.log1p(-lam) - np.log(b)
