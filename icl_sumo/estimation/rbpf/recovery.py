"""Recovery from a wrong or lost mode (sensor resetting, Lenser & Veloso 2000, with a
mixture proposal): :class:`Recovery` redraws some of a filter's particles around its own
particles after an update, steadily where members' directions are ambiguous and in a
burst when the filter's fit has collapsed.
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from .inputs import FixInput
from .pairs import PairStore
from .resampling import normalise_log_weights, systematic_draws
from .road import heading_unknown
from .state import BankState


class Recovery:
    """The recovery stage of a bank: per filter the count of consecutive updates with a
    collapsed fit (``low_fit[F]``), and the bursts so far (``bursts``)."""

    def __init__(self, config) -> None:
        self.config = config
        self.bursts = 0  # recovery bursts so far (filters whose fit collapsed)
        self.low_fit = np.zeros(0, dtype=int)  # [F] consecutive updates with a collapsed fit

    @staticmethod
    def wanted(config) -> bool:
        """Whether the configuration asks for recovery at all."""
        return config.recovery.fraction > 0 or config.recovery.burst_fraction > 0

    def inject(self, state: BankState, store: PairStore, pair_filter, pair_vehicle, fix: FixInput, fit: np.ndarray,
               ambiguous: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Redraw particles of the filters of pairs ``(pair_filter[K], pair_vehicle[K])``.

        In every filter with members, ``recovery_fraction`` times the share of its members
        whose direction of travel is unknown (``ambiguous[K]``, the last update's: standing
        since they appeared, on a road of two directions, matched to the lanes of both; of
        another length: worked out from ``fix``) of its particles, those with the lowest
        weights, are replaced by draws around its own particles, shifted in the position
        domain: ``C' = C_a + G+ d``, ``a`` drawn by weight, ``d ~ N(0, recovery_sigma_m^2
        I_2)``, ``G+`` the minimum-norm inverse of the members' mean bias-to-position map
        (so every member moves by about ``d``: the shifts that a lane-level ambiguity is
        made of). When a filter's ``fit[F]`` (:func:`.road.road_fit`) has stayed below
        ``log(recovery_trigger)`` per member for ``recovery_updates`` updates (its members'
        positions no longer fit any lane), a burst replaces ``recovery_burst_fraction`` of
        its particles with shifts of ``recovery_burst_sigma_m`` instead. The new particles
        take their ancestor's member states (in ``store``) and the filter's mean weight.
        Returns the mask of filters that burst.
        """
        cfg = self.config
        pf = np.asarray(pair_filter, int)
        pv = np.asarray(pair_vehicle, int)
        f, p, s = state.n_filters, state.n_particles, len(state.prn)
        rows = np.unique(pf)
        burst = self._bursting(f, rows, fit)
        # the lane-level ambiguity the steady redraws guard against is that of members whose
        # direction is unknown (standing since they appeared, or heading not used) on a road
        # of two directions: a member of known direction is matched to the lanes of its own
        # direction only, which rules the opposite-lane modes out (the last update's pairs,
        # when they are the ones given)
        if len(ambiguous) == pf.size:
            unknown = ambiguous.astype(float)
        else:
            unknown = heading_unknown(cfg, pv, fix).astype(float)
        share = np.zeros(f)
        share[rows] = (np.bincount(pf, weights=unknown, minlength=f) / np.maximum(np.bincount(pf, minlength=f), 1))[rows]
        frac = np.where(burst, cfg.recovery.burst_fraction, cfg.recovery.fraction * share)
        sigma = np.where(burst, cfg.recovery.burst_sigma_m, cfg.recovery.sigma_m)
        m = np.zeros(f, dtype=int)
        m[rows] = np.round(frac[rows] * p).astype(int)
        todo = np.flatnonzero(m > 0)
        if todo.size == 0 or s == 0:
            return burst
        ginv = _mean_map_inverse(fix, pf, pv, f, s, todo)  # [T, S, 2]
        # draws: one uniform per filter (ancestors), then the shifts [sum m, 2]
        u = rng.random(todo.size)
        d = rng.standard_normal((int(m[todo].sum()), 2))
        # all filters at once: draw n of filter t (flat, in filter order) replaces its n-th
        # lowest-weight particle by a shifted copy of its n-th systematic draw
        n_t = m[todo]
        t_of = np.repeat(np.arange(todo.size), n_t)
        k_of = np.arange(t_of.size) - np.repeat(np.cumsum(n_t) - n_t, n_t)
        lw = state.log_w[todo]
        slots = np.argsort(lw, axis=1, kind="stable")[t_of, k_of]  # the lowest weights
        anc = systematic_draws(lw, n_t, u)  # [sum m]
        shift = np.einsum("ki,ksi->ks", d * sigma[todo][t_of, None], ginv[t_of])  # [sum m, S]
        rows_of = todo[t_of]
        state.bias_m[rows_of, slots] = state.bias_m[rows_of, anc] + shift
        state.log_w[rows_of, slots] = (logsumexp(lw, axis=1) - np.log(p))[t_of]  # the filter's mean weight
        # the new particles take their ancestors' member states: [T, max m] slots and
        # ancestors per filter, padded with the filter's last pair (a repeated assignment
        # of the same value)
        width = int(n_t.max())
        last = np.cumsum(n_t) - 1
        pad = np.minimum(np.arange(width)[None, :], n_t[:, None] - 1) + (last - n_t + 1)[:, None]
        store.copy_particles(todo, slots[pad], anc[pad])  # todo is sorted (flatnonzero)
        state.log_w[todo] = normalise_log_weights(state.log_w[todo])
        return burst

    def _bursting(self, f: int, rows: np.ndarray, fit: np.ndarray) -> np.ndarray:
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


def _mean_map_inverse(fix: FixInput, pf, pv, f: int, s: int, todo: np.ndarray) -> np.ndarray:
    """``[T, S, 2]`` the minimum-norm inverse of the members' mean bias-to-position map of
    filters ``todo[T]`` (pairs ``(pf[K], pv[K])``)."""
    g = np.nan_to_num(np.asarray(fix.bias_to_xy, float))[pv]  # [K, 2, S]
    gsum = np.zeros((f, 2, s))
    np.add.at(gsum, pf, g)
    gbar = gsum[todo] / np.bincount(pf, minlength=f)[todo][:, None, None]
    ggt = gbar @ np.swapaxes(gbar, 1, 2) + 1e-9 * np.eye(2)
    return np.swapaxes(gbar, 1, 2) @ np.linalg.inv(ggt)
