"""Localization mechanisms side by side: raw GNSS, centralized CMM, decentralized CMM.

:class:`MechanismRunner` is fed, every GNSS epoch, only what the vehicles themselves
know: their ids, their own receiver fixes (:class:`icl_sumo.gnss.receiver.ReceiverFix`)
and, for the residual likelihood, their pseudo-ranges and the broadcast satellite
positions. It never sees the true positions. It returns, per mechanism, every vehicle's
estimated position, the ESS of the filter that produced it and that filter's common-error
estimate (:class:`MechanismEstimate`).

- ``raw``: the fix itself.
- ``centralized``: one fast RBPF per connected component of the "within ``range_m``"
  graph over the fixes. Filters persist across steps while components drift, merge and
  split. Rule (documented choice): each new component's *parent* is the previous filter
  that held most of its members (ties: the older filter, i.e. the smaller key). The
  largest components choose first; a component whose parent is still free inherits it
  (same key, same particles and weights: members join/leave freely since the fast filter
  keeps no per-member state); a component whose parent was already taken (a split) gets a
  new key and a copy of the parent's particles and weights; a component with no previous
  member starts from the prior. So when components merge, the merged filter keeps the
  particles of the filter that contributed most members (normally the larger one), and
  the information of the others is dropped (particle fusion is ICL's job).
- ``decentralized``: every vehicle with a fix runs its own RBPF over itself and its up to
  ``max_neighbours`` nearest others within ``range_m`` (or over the links passed in,
  e.g. the packets DSRC delivered). The filter is keyed by the vehicle id and lives while
  the vehicle does.

All filters of one mechanism are one :class:`~icl_sumo.estimation.rbpf.FastRbpfBank`,
updated with one array computation per step. With ``filter_kind = "exact"`` every filter is
instead an :class:`~icl_sumo.estimation.rbpf_exact.ExactRbpf` (an EKF per particle and
member, fed the members' pseudo-ranges; a Python loop over the filters: for small
scenarios and for checking the fast filter). The same keys, merge/split rule and outputs;
a split's copy gets its own generator (spawned from the mechanism's), and so does every new
filter. The exact kind needs ``pr_m``, ``sat_ecef_m`` and ``frame``. With ``update_every = n`` the filters are
updated every n-th epoch only; in between, each vehicle's estimate is its current fix
corrected by its filter's last common-error estimate.
"""

from __future__ import annotations

import copy
from collections import Counter
from dataclasses import dataclass
from typing import Hashable, Sequence

import numpy as np

from ..errors import ConfigError, IclError
from .config import EstimationConfig
from .groups import centralized_components, component_pairs, decentralized_groups
from .rbpf import FastRbpfBank, FixInput, align_columns, fix_input_from_receiver
from .rbpf_exact import ExactRbpf


@dataclass(frozen=True)
class MechanismEstimate:
    """One mechanism's estimates for the step's ``V`` vehicles (order of the ids passed).

    x_m, y_m: ``[V]`` network metres (NaN: no fix); ess: ``[V]`` ESS of the vehicle's
    filter after this step's update (raw: NaN); bias_m: ``[V, S]`` that filter's
    common-error estimate (raw: NaN), columns in the order of ``prn``; n_members: ``[V]``
    vehicles in that filter this step (raw: 1).
    """

    x_m: np.ndarray
    y_m: np.ndarray
    ess: np.ndarray
    bias_m: np.ndarray
    n_members: np.ndarray


@dataclass(frozen=True)
class StepEstimates:
    """All mechanisms' estimates of one step: ``by_mechanism[name]``."""

    t_s: float
    vehicle_ids: list
    prn: np.ndarray
    updated: bool
    by_mechanism: dict


def assign_component_keys(
    labels: np.ndarray,
    vehicle_ids: Sequence[Hashable],
    prev_owner: dict,
    next_key: int,
) -> tuple[list[int], list[int | None], int]:
    """Stable filter keys for this step's components (the rule in the module doc).

    ``labels[V]`` component per vehicle (-1 = none), ``prev_owner`` vehicle id -> key of
    its filter last step. Returns ``(keys[C], parent_key[C] or None, next_key)``.
    """
    lab = np.asarray(labels, int)
    n = int(lab.max()) + 1 if lab.size and lab.max() >= 0 else 0
    votes: list[Counter] = [Counter() for _ in range(n)]
    sizes = np.bincount(lab[lab >= 0], minlength=n)
    for vid, c in zip(vehicle_ids, lab.tolist()):
        if c >= 0 and vid in prev_owner:
            votes[c][prev_owner[vid]] += 1
    parent: list[int | None] = []
    for c in range(n):
        if votes[c]:
            best = max(votes[c].items(), key=lambda kv: (kv[1], -kv[0]))
            parent.append(best[0])
        else:
            parent.append(None)
    keys: list[int] = [0] * n
    taken: set = set()
    for c in sorted(range(n), key=lambda c: (-sizes[c], c)):
        if parent[c] is not None and parent[c] not in taken:
            keys[c] = parent[c]
            taken.add(parent[c])
        else:
            keys[c] = next_key
            next_key += 1
    return keys, parent, next_key


class MechanismRunner:
    """Runs the configured mechanisms on every step's fixes.

    Parameters
    ----------
    config: :class:`EstimationConfig`.
    lane_map: :class:`icl_sumo.network.lanes.LaneMap` of the network.
    rng: generator of the estimators; each mechanism gets its own child (``rng.spawn``).
    frame: :class:`GeoFrame` (needed for the residual likelihood, and by the exact filters).
    receiver: :class:`~icl_sumo.gnss.receiver.ReceiverConfig` of the exact filters' EKFs
        (default ``ReceiverConfig()``; unused by the fast kind).
    """

    def __init__(self, config: EstimationConfig, lane_map, rng: np.random.Generator, frame=None, receiver=None) -> None:
        if config.filter_kind == "exact" and frame is None:
            raise ConfigError(
                "estimation.filter_kind = 'exact' needs the GeoFrame of the network; "
                "fix: pass frame= to MechanismRunner (or use filter_kind = 'fast')"
            )
        self.config = config
        self.receiver = receiver
        self.lane_map = lane_map
        self.frame = frame
        r_cen, r_dec = rng.spawn(2)
        self.banks = {
            "centralized": FastRbpfBank(config, lane_map, r_cen),
            "decentralized": FastRbpfBank(config, lane_map, r_dec),
        }
        # exact kind: mechanism -> filter key -> ExactRbpf; new filters' generators from these
        self._exact: dict = {m: {} for m in self.banks}
        self._exact_rng = {"centralized": r_cen, "decentralized": r_dec}
        self._owner: dict = {}  # vehicle id -> centralized filter key
        self._next_key = 0
        self._epoch = 0
        self._t_last: float | None = None
        self._last: dict = {m: _LastUpdate.empty() for m in self.banks}  # mech -> its filters' last estimates

    # ------------------------------------------------------------------------------------
    def step(
        self,
        t_s: float,
        vehicle_ids: Sequence[Hashable],
        fix,
        prn: Sequence[int],
        *,
        pr_m=None,
        sat_ecef_m=None,
        sigma_m=None,
        valid=None,
        links: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> StepEstimates:
        """Estimates of all mechanisms for this epoch.

        ``vehicle_ids[V]``; ``fix``: the vehicles' own :class:`ReceiverFix` (``xy_m[V,2]``,
        ``cov_xy_m2[V,2,2]``, ``bias_to_xy[V,2,S]``, ``clock_m[V]``); ``prn[S]`` the
        satellites of the fix columns. Optional ``pr_m[V,S]``, ``sat_ecef_m[S,3]``,
        ``sigma_m[V,S]``, ``valid[V,S]`` enable the residual likelihood. ``links``:
        ``(host[K], member[K])`` vehicle indices for decentralized CMM (each host with
        the members whose packets it received; the host itself is added if missing);
        None = every vehicle with its nearest ``max_neighbours`` within ``range_m``.
        """
        cfg = self.config
        ids = list(vehicle_ids)
        v = len(ids)
        prn = np.asarray(prn, int).ravel()
        xy = np.asarray(fix.xy_m, float).reshape(v, 2)
        if np.asarray(fix.bias_to_xy).shape != (v, 2, len(prn)):
            raise IclError(f"MechanismRunner: bias_to_xy has shape {np.shape(fix.bias_to_xy)}, expected {(v, 2, len(prn))}")
        good = np.isfinite(xy).all(axis=1)
        use_res = cfg.use_residual and pr_m is not None and sat_ecef_m is not None and self.frame is not None
        fi = fix_input_from_receiver(
            fix,
            prn,
            pr_m=pr_m if use_res else None,
            sat_ecef_m=sat_ecef_m if use_res else None,
            frame=self.frame if use_res else None,
            sigma_m=sigma_m,
            valid=valid,
        )
        update = self._epoch % cfg.update_every == 0
        self._epoch += 1
        dt = 0.0 if self._t_last is None else float(t_s) - self._t_last
        if update:
            self._t_last = float(t_s)

        out: dict = {}
        nan_v = np.full(v, np.nan)
        if "raw" in cfg.mechanisms:
            out["raw"] = MechanismEstimate(xy[:, 0].copy(), xy[:, 1].copy(), nan_v.copy(), np.full((v, len(prn)), np.nan), np.ones(v, int))
        for mech in ("centralized", "decentralized"):
            if mech not in cfg.mechanisms:
                continue
            if update and cfg.filter_kind == "exact":
                out[mech] = self._update_exact(mech, float(t_s), ids, good, xy, fi, links, pr_m, sat_ecef_m, sigma_m, valid)
            elif update:
                out[mech] = self._update(mech, dt, ids, good, xy, fi, links)
            else:
                out[mech] = self._hold(mech, ids, fi)
        return StepEstimates(float(t_s), ids, prn, update, out)

    # ------------------------------------------------------------------------------------
    def _groups(self, mech: str, ids: list, good: np.ndarray, xy: np.ndarray, links):
        """(keys[F], parent_keys[F] (None = fresh), pair_filter[K], pair_vehicle[K], filter_of[V]).

        Pairs are sorted by filter; a decentralized filter's first pair is its host."""
        cfg = self.config
        bank = self.banks[mech]
        v = len(ids)
        xg = np.where(good[:, None], xy, np.nan)
        if mech == "centralized":
            labels = centralized_components(xg, cfg.range_m)
            keys, parent_keys, self._next_key = assign_component_keys(labels, ids, self._owner, self._next_key)
            pf, pv = component_pairs(labels)
            self._owner = {ids[i]: keys[labels[i]] for i in range(v) if labels[i] >= 0}
            filter_of = labels
            return keys, parent_keys, pf, pv, filter_of
        # decentralized: one filter per vehicle with a fix, keyed by its id
        hosts = np.flatnonzero(good)
        row = np.full(v, -1, dtype=int)
        row[hosts] = np.arange(len(hosts))
        if links is None:
            h, m = decentralized_groups(xg, cfg.range_m, cfg.max_neighbours)
        else:
            h = np.asarray(links[0], int).ravel()
            m = np.asarray(links[1], int).ravel()
            ok = good[h] & good[m] & (h != m)
            h = np.r_[hosts, h[ok]]
            m = np.r_[hosts, m[ok]]
        keys = [ids[i] for i in hosts]
        order = np.argsort(row[h], kind="stable")  # by filter, the host's own pair first
        return keys, list(keys), row[h][order], m[order], row

    def _update(self, mech: str, dt: float, ids: list, good, xy, fi: FixInput, links) -> MechanismEstimate:
        bank = self.banks[mech]
        keys, parent_keys, pf, pv, filter_of = self._groups(mech, ids, good, xy, links)
        parents = [bank._index.get(pk, -1) if pk is not None else -1 for pk in parent_keys]
        bank.set_satellites(fi.prn)
        bank.set_filters(keys, parents)
        res = bank.step(dt, pf, pv, fi)
        v, s = len(ids), len(fi.prn)
        n_members = np.bincount(pf, minlength=len(keys)) if len(keys) else np.zeros(0, int)
        self._last[mech] = _LastUpdate(fi.prn, keys, res.bias_m, res.ess, n_members)
        has = filter_of >= 0
        x = np.full(v, np.nan)
        y = np.full(v, np.nan)
        ess = np.full(v, np.nan)
        bias = np.full((v, s), np.nan)
        nm = np.zeros(v, int)
        if has.any():
            rows = filter_of[has]
            veh = np.flatnonzero(has)
            cxy = FastRbpfBank.corrected_positions(res.bias_m, rows, veh, fi)
            x[has], y[has] = cxy[:, 0], cxy[:, 1]
            ess[has] = res.ess[rows]
            bias[has] = res.bias_m[rows]
            nm[has] = n_members[rows]
        return MechanismEstimate(x, y, ess, bias, nm)

    def _update_exact(self, mech, t_s, ids, good, xy, fi: FixInput, links, pr_m, sat_ecef_m, sigma_m, valid):
        """The exact kind: one :class:`ExactRbpf` per filter key, stepped one by one."""
        if pr_m is None or sat_ecef_m is None:
            raise IclError("MechanismRunner: filter_kind = 'exact' needs pr_m and sat_ecef_m in every step; "
                           "fix: pass the pseudo-ranges and satellite positions (or use filter_kind = 'fast')")
        cfg = self.config
        keys, parent_keys, pf, pv, filter_of = self._groups(mech, ids, good, xy, links)
        prev = self._exact[mech]
        rng = self._exact_rng[mech]
        filters: dict = {}
        for k, pk in zip(keys, parent_keys):  # all copies before any filter steps
            if pk is not None and pk == k and k in prev:
                filters[k] = prev[k]
            elif pk is not None and pk in prev:
                filters[k] = copy.deepcopy(prev[pk])  # a split: the parent's particles and EKFs
                filters[k].rng = rng.spawn(1)[0]
            else:
                filters[k] = ExactRbpf(cfg, self.lane_map, self.frame, rng.spawn(1)[0], self.receiver)
        self._exact[mech] = filters

        v, s = len(ids), len(fi.prn)
        pr = np.asarray(pr_m, float).reshape(v, s)
        sig = np.broadcast_to(np.asarray(1.0 if sigma_m is None else sigma_m, float), (v, s))
        ok = None if valid is None else np.broadcast_to(np.asarray(valid, bool), (v, s))
        x = np.full(v, np.nan)
        y = np.full(v, np.nan)
        ess = np.full(v, np.nan)
        bias = np.full((v, s), np.nan)
        nm = np.zeros(v, int)
        last_bias = np.full((len(keys), s), np.nan)
        last_ess = np.full(len(keys), np.nan)
        last_n = np.zeros(len(keys), int)
        starts = np.r_[0, np.flatnonzero(np.diff(pf)) + 1, len(pf)] if len(pf) else np.zeros(1, int)
        for a, b in zip(starts[:-1], starts[1:]):
            j, mem = int(pf[a]), pv[a:b]
            st = filters[keys[j]].step(t_s, [ids[i] for i in mem], fi.prn, pr[mem], sat_ecef_m, sig[mem],
                                       None if ok is None else ok[mem])
            last_bias[j], last_ess[j], last_n[j] = st.bias_m, st.ess, len(mem)
            own = filter_of[mem] == j  # members whose own filter this is (decentralized: the host)
            vo = mem[own]
            x[vo], y[vo] = st.xy_m[own, 0], st.xy_m[own, 1]
            ess[vo], bias[vo], nm[vo] = st.ess, st.bias_m, len(mem)
        self._last[mech] = _LastUpdate(fi.prn, keys, last_bias, last_ess, last_n)
        return MechanismEstimate(x, y, ess, bias, nm)

    def _hold(self, mech: str, ids: list, fi: FixInput) -> MechanismEstimate:
        """Between updates: current fix corrected by the last estimate of the vehicle's filter.

        Satellites that rose since that update get a zero correction."""
        v, s = len(ids), len(fi.prn)
        last = self._last[mech]
        xy = np.asarray(fi.xy_m, float).reshape(v, 2).copy()
        keys = [self._owner.get(vid) if mech == "centralized" else vid for vid in ids]
        index = last.row
        row = np.array([index.get(k, -1) for k in keys], dtype=int)
        has = (row >= 0) & np.isfinite(xy).all(axis=1)
        ess = np.full(v, np.nan)
        bias = np.full((v, s), np.nan)
        nm = np.zeros(v, int)
        if has.any():
            src, new = align_columns(last.prn, fi.prn)
            b = last.bias_m[row[has]][:, np.maximum(src, 0)]
            b[:, new] = 0.0
            xy[has] -= np.einsum("vks,vs->vk", np.asarray(fi.bias_to_xy, float)[has], b)
            ess[has], bias[has], nm[has] = last.ess[row[has]], b, last.n_members[row[has]]
        return MechanismEstimate(xy[:, 0], xy[:, 1], ess, bias, nm)


@dataclass(frozen=True)
class _LastUpdate:
    """The estimates of one mechanism's filters at its last update, by filter key."""

    prn: np.ndarray  # [S] columns of bias_m
    keys: list
    bias_m: np.ndarray  # [F, S]
    ess: np.ndarray  # [F]
    n_members: np.ndarray  # [F]

    @property
    def row(self) -> dict:
        return {k: j for j, k in enumerate(self.keys)}

    @classmethod
    def empty(cls) -> "_LastUpdate":
        return cls(np.zeros(0, int), [], np.zeros((0, 0)), np.zeros(0), np.zeros(0, int))
