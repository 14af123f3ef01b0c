"""The one small interface every filter mechanism uses: a keyed set of RBPFs.

A mechanism decides *which* filters exist this update and who is in them (a
:class:`FilterPlan`); a filter set carries their particles from update to update and runs
them. Two kinds sit behind the same :meth:`update`:

- :class:`FastFilters`: one :class:`~icl_sumo.estimation.rbpf.FastRbpfBank`, all filters
  in one array computation (the default, ``estimation.filter_kind = "fast"``);
- :class:`ExactFilters`: one :class:`~icl_sumo.estimation.rbpf_exact.ExactRbpf` per key
  (an EKF per particle and member), stepped one by one: the reference, for small
  scenarios and for checking the fast kind.

Both keep a filter's particles under its key; a filter whose plan names a parent key
starts as a copy of that parent (a split), a new key without one starts from the prior,
and keys not in the plan are dropped. Both draw from the generator they were given, in a
fixed order, so seeded runs are reproducible to the bit.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Hashable, Protocol, Sequence

import numpy as np

from .config import EstimationConfig
from .rbpf import FastRbpfBank, FixInput, systematic_indices
from .rbpf_exact import ExactRbpf


@dataclass(frozen=True)
class FilterPlan:
    """Which filters run this update, and who is in them.

    keys: ``[F]`` filter keys; parent_keys: ``[F]`` the key whose particles a filter new
    under its key copies (None: from the prior; a key's own key: keep its particles);
    pair_filter, pair_vehicle: ``[K]`` (filter row, vehicle index) members, sorted by
    filter; report_pair: ``[V]`` per vehicle the pair whose position it reports (-1: no
    estimate, e.g. no fix); fusion: ICL's ``(dest_row[T], src_row[T], count[T])``: before
    the update, filter ``dest`` takes ``count`` particles from the predicted set of
    ``src`` (grouped by destination, counts of a destination summing to ``P``), or None.
    """

    keys: list
    parent_keys: list
    pair_filter: np.ndarray
    pair_vehicle: np.ndarray
    report_pair: np.ndarray
    fusion: tuple | None = None

    @property
    def n_members(self) -> np.ndarray:
        """``[F]`` members per filter."""
        return np.bincount(self.pair_filter, minlength=len(self.keys)) if len(self.keys) else np.zeros(0, int)


@dataclass(frozen=True)
class FilterUpdate:
    """What a filter set's update gives back.

    bias_m: ``[F, S]`` each filter's weighted-mean common error (after the update);
    ess: ``[F]`` its effective sample size after the update, before resampling;
    xy_m: ``[V, 2]`` each vehicle's position from its report pair (NaN: none);
    cov_xy_m2: ``[V, 2, 2]`` that position's covariance (NaN: none);
    error_m: ``[V, 2]`` the part of the correction that is the vehicle's own fix error
    (road conditioning; 0 without), so that ``xy_m = fix - G_i bias_m - error_m``.
    """

    bias_m: np.ndarray
    ess: np.ndarray
    xy_m: np.ndarray
    cov_xy_m2: np.ndarray
    error_m: np.ndarray


class FilterSet(Protocol):
    """A keyed set of RBPFs over the common errors (fast or exact)."""

    def update(self, t_s: float, plan: FilterPlan, fix: FixInput, inputs) -> FilterUpdate:
        """Make the plan's filters, run one update on their members, return the estimates.

        ``fix``: the vehicles' fixes as the fast filter takes them; ``inputs``: the
        epoch's :class:`~icl_sumo.estimation.inputs.EstimatorInput` (the exact kind needs
        the pseudo-ranges).
        """
        ...

    @property
    def bursts(self) -> int:
        """Recovery bursts so far (filters whose fit collapsed and got fresh particles)."""
        ...


class FastFilters:
    """All filters of a mechanism as one :class:`FastRbpfBank`."""

    def __init__(self, config: EstimationConfig, lane_map, rng: np.random.Generator) -> None:
        self.bank = FastRbpfBank(config, lane_map, rng)
        self._t_last: float | None = None
        #: per update ``(t_s, filters, particles)``: the bank's filters and their particles in all
        self.particle_log: list[tuple[float, int, int]] = []

    @property
    def bursts(self) -> int:
        return self.bank.bursts

    def update(self, t_s: float, plan: FilterPlan, fix: FixInput, inputs=None) -> FilterUpdate:
        dt = 0.0 if self._t_last is None else float(t_s) - self._t_last
        self._t_last = float(t_s)
        bank = self.bank
        parents = [bank.row_of(pk) if pk is not None else -1 for pk in plan.parent_keys]
        bank.set_satellites(fix.prn, fix.prior_sigma_m, fix.prior_tau_s)
        bank.set_filters(plan.keys, parents)
        res = bank.step(dt, plan.pair_filter, plan.pair_vehicle, fix, fusion=plan.fusion)
        if res.particles is not None:
            self.particle_log.append((float(t_s), int(res.particles.size), int(res.particles.sum())))
        v = fix.n_vehicles
        xy = np.full((v, 2), np.nan)
        cov = np.full((v, 2, 2), np.nan)
        err = np.zeros((v, 2))
        has = plan.report_pair >= 0
        if has.any():
            k = plan.report_pair[has]
            xy[has] = FastRbpfBank.corrected_positions(res.bias_m, plan.pair_filter[k], plan.pair_vehicle[k], fix)
            if res.pair_error_m is not None:
                err[has] = res.pair_error_m[k]
                xy[has] -= err[has]
                cov[has] = res.pair_cov_m2[k]
        return FilterUpdate(res.bias_m, res.ess, xy, cov, err)


class ExactFilters:
    """One :class:`ExactRbpf` per filter key; new filters get generators spawned from ``rng``."""

    def __init__(self, config: EstimationConfig, lane_map, frame, rng: np.random.Generator, receiver=None,
                 motion=None) -> None:
        self.config = config
        self.lane_map = lane_map
        self.frame = frame
        self.rng = rng
        self.receiver = receiver
        self.motion = motion
        self.filters: dict[Hashable, ExactRbpf] = {}
        self._bursts = 0

    @property
    def bursts(self) -> int:
        return self._bursts  # summed over the filters' updates (a split's copy does not count its parent's again)

    def _make(self, keys: Sequence, parent_keys: Sequence) -> None:
        prev, out = self.filters, {}
        for k, pk in zip(keys, parent_keys):  # all copies before any filter steps
            if pk is not None and pk == k and k in prev:
                out[k] = prev[k]
            elif pk is not None and pk in prev:
                out[k] = copy.deepcopy(prev[pk])  # a split: the parent's particles and EKFs
                out[k].rng = self.rng.spawn(1)[0]
            else:
                out[k] = ExactRbpf(self.config, self.lane_map, self.frame, self.rng.spawn(1)[0], self.receiver,
                                   motion=self.motion)
        self.filters = out

    def update(self, t_s: float, plan: FilterPlan, fix: FixInput, inputs) -> FilterUpdate:
        self._make(plan.keys, plan.parent_keys)
        obs = inputs.gnss
        ids = inputs.vehicle_ids
        v, s = len(ids), len(obs.prn)
        pr = np.asarray(obs.pr_m, float).reshape(v, s)
        sig = np.broadcast_to(np.asarray(obs.sigma_m, float), (v, s))
        ok = np.broadcast_to(np.asarray(obs.valid, bool), (v, s))
        filters = [self.filters[k] for k in plan.keys]
        for flt in filters:
            flt.predict(t_s, obs.prn, fix.prior_sigma_m, fix.prior_tau_s)
        if plan.fusion is not None:
            self._fuse(filters, plan.fusion, obs.sat_ecef_m, {vid: i for i, vid in enumerate(ids)}, sig)
        f = len(plan.keys)
        bias = np.full((f, s), np.nan)
        ess = np.full(f, np.nan)
        xy = np.full((v, 2), np.nan)
        cov = np.full((v, 2, 2), np.nan)
        pf, pv = plan.pair_filter, plan.pair_vehicle
        starts = np.r_[0, np.flatnonzero(np.diff(pf)) + 1, len(pf)] if len(pf) else np.zeros(1, int)
        for a, b in zip(starts[:-1], starts[1:]):
            j, mem = int(pf[a]), pv[a:b]
            head = None if fix.heading_deg is None else np.asarray(fix.heading_deg, float)[mem]
            before = filters[j].recovery.bursts
            st = filters[j].update([ids[i] for i in mem], pr[mem], obs.sat_ecef_m, sig[mem], ok[mem], heading_deg=head,
                                   fix=fix, fix_rows=mem)
            self._bursts += filters[j].recovery.bursts - before
            bias[j], ess[j] = st.bias_m, st.ess
            own = plan.report_pair[mem] == np.arange(a, b)  # members that report from this filter
            xy[mem[own]] = st.xy_m[own]
            cov[mem[own]] = st.cov_xy_m2[own]
        # the part of each correction that is not the common error: xy = fix - G b - error
        err = np.zeros((v, 2))
        has = plan.report_pair >= 0
        if has.any():
            k = plan.report_pair[has]
            gb = np.einsum("vks,vs->vk", np.asarray(fix.bias_to_xy, float)[has], bias[pf[k]])
            err[has] = np.asarray(fix.xy_m, float)[has] - gb - xy[has]
        return FilterUpdate(bias, ess, xy, cov, err)

    def _fuse(self, filters: list, fusion: tuple, sat_ecef_m, row_of_id: dict, sigma_m) -> None:
        """ICL fusion of the exact filters: each destination's particles drawn from the
        predicted sets (systematic resampling, as :meth:`FastRbpfBank.fuse`); a drawn
        particle's EKF states come from one of the destination's own particles (drawn by
        its weights), shifted for the bias difference (:meth:`ExactRbpf.import_particles`)."""
        dest, src, cnt = (np.asarray(a, int).ravel() for a in fusion[:3])
        sent = int(fusion[3]) if len(fusion) > 3 else 0  # the particles a source's packet carries (0: all)
        keep = cnt > 0
        dest, src, cnt = dest[keep], src[keep], cnt[keep]
        if dest.size == 0:
            return
        pre = {int(j): (filters[j].bias_m.copy(), filters[j].log_w.copy()) for j in np.unique(np.r_[dest, src])}
        u = self.rng.random(dest.size)
        rows = np.unique(dest)
        u_anc = self.rng.random(rows.size)
        subset = {}
        if 0 < sent < self.config.n_particles:
            sources = np.unique(src[src != dest])
            u_sub = self.rng.random(sources.size)
            subset = {int(j): pre[int(j)][0][systematic_indices(pre[int(j)][1], sent, u_sub[i])]
                      for i, j in enumerate(sources)}
        for r_i, d in enumerate(rows):
            sel = np.flatnonzero(dest == d)
            parts, own = [], []
            for t in sel:
                b, lw = pre[int(src[t])]
                if src[t] != d and int(src[t]) in subset:  # its packet's resample, equally weighted
                    sub = subset[int(src[t])]
                    parts.append(sub[systematic_indices(np.zeros(sub.shape[0]), int(cnt[t]), u[t])])
                    own.append(np.full(int(cnt[t]), -1))
                    continue
                idx = systematic_indices(lw, int(cnt[t]), u[t])
                parts.append(b[idx])
                own.append(idx if src[t] == d else np.full(idx.size, -1))
            new = np.concatenate(parts)
            anc = np.concatenate(own)
            imported = anc < 0
            if imported.any():
                anc[imported] = systematic_indices(pre[int(d)][1], int(imported.sum()), u_anc[r_i])
            flt = filters[d]
            rows_m = [row_of_id.get(m, -1) for m in flt.members]
            sig = np.array([sigma_m[r] if r >= 0 else np.ones(sigma_m.shape[1]) for r in rows_m]).reshape(
                len(rows_m), sigma_m.shape[1])
            flt.import_particles(new, anc, sat_ecef_m, sig)
