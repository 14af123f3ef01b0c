"""The measurement update of a bank: every filter weighted by its members' likelihoods.

Weights (log space, per filter, summed over members):

- road likelihood (:mod:`..mapmatch`): log max(P(inside lane | xy_i(p), cov_xy_i), floor);
  with road conditioning (:func:`condition_road`) the members' positions are also
  conditioned on their lanes, per particle, and stored for the next update
  (:class:`.pairs.PairStore`); a member standing still enters in ratio form (the road's
  likelihood over its last value);
- optionally the pseudo-range residual likelihood, the part of the innovation likelihood
  that the projection keeps: with ``A_i = W_i - W_i H_i (H_i^T W_i H_i)^-1 H_i^T W_i``
  (``W = diag(1/sigma^2)``, ``H`` the geometry for x, y, clock) and any pre-fit residual
  ``nu_i`` (innovation), ``log L = -1/2 (nu_i - C_p)^T A_i (nu_i - C_p)``. ``A_i``
  annihilates the geometry's column space, so this only sees the part of ``C`` that does
  not move the vehicle's position. Members' quadratics add up, so the cost per filter is
  ``P * S^2`` whatever the member count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import IclError
from ..state_kernels import condition_pairs, condition_pairs_numpy
from .estimates import pair_estimates
from .inputs import FixInput
from .pairs import PairStates, PairStore, fix_share
from .prediction import condition_prior, condition_risen, residual_sums
from .resampling import effective_sample_size, normalise_log_weights
from .road import (
    heading_unknown,
    inverse_order,
    measure_road,
    order_and_spans,
    pair_log_likelihood,
    pair_shift,
    road_fit,
    shift_width,
)
from .state import BankState


@dataclass(frozen=True)
class UpdateResult:
    """What :func:`update` found besides the weights.

    ess: ``[F]`` effective sample sizes after the update; fit: ``[F]`` per member the log
    road likelihood of the update under the filter's particles (NaN: no members, or no
    road), None when nothing was updated (the bank keeps its last); pairs: ``(error_m[K,
    2], cov_m2[K, 2, 2])`` the pairs' estimates in the order given (None when nothing was
    updated); ambiguous: ``[K]`` the pairs whose member was matched to the lanes of both
    directions (None when nothing was updated); shift_m: ``[F, P, 2]``
    (``estimation.adaptive``, road conditioning) the position shift ``G_i C_p`` of each
    updated filter's first member (zero elsewhere), for its next count, else None;
    measured: ``[F]`` with it, the filters that had members in the update.
    """

    ess: np.ndarray
    fit: np.ndarray | None = None
    pairs: tuple[np.ndarray, np.ndarray] | None = None
    ambiguous: np.ndarray | None = None
    shift_m: np.ndarray | None = None
    measured: np.ndarray | None = None


def update(state: BankState, store: PairStore, config, lane_map, pair_filter, pair_vehicle, fix: FixInput,
           states: PairStates | None = None) -> UpdateResult:
    """Weight every filter of ``state`` by its members' likelihoods.

    ``pair_filter[K]`` (rows of the bank) and ``pair_vehicle[K]`` (rows of ``fix``) list
    the members of each filter this step; a filter without pairs keeps its weights.
    ``fix.prn`` must equal the bank's satellites. With road conditioning, ``states`` are
    the pairs' predicted fix-error states (:meth:`.pairs.PairStore.predicted`; made here
    if None); the conditioned states are stored in ``store`` for the next update.
    """
    cfg = config
    pf = np.asarray(pair_filter, dtype=int).ravel()
    pv = np.asarray(pair_vehicle, dtype=int).ravel()
    if pf.shape != pv.shape:
        raise IclError("update: pair_filter and pair_vehicle must have the same length")
    if not np.array_equal(np.asarray(fix.prn, int), state.prn):
        raise IclError("update: the fixes' satellites differ from the bank's; fix: call set_satellites(fix.prn)")
    f = state.n_filters
    if not (len(pf) and f):
        return UpdateResult(effective_sample_size(state.log_w))
    conditioning = cfg.road.enabled and cfg.road.conditioning
    counts = state.counts() if state.adaptive() else None
    order, spans = order_and_spans(cfg, state.n_particles, pf, pv, fix, counts)
    if order is None:  # already in the update's order: no copies
        order = np.arange(pf.size)
    else:
        pf, pv = pf[order], pv[order]
        if states is not None:
            states = states.take(order)
    starts = np.flatnonzero(np.r_[True, pf[1:] != pf[:-1]])
    rows = pf[starts]
    ll = np.zeros((f, state.n_particles))
    _weigh_residuals(state, cfg, pv, fix, starts, rows, ll)
    cov_fix = np.asarray(fix.cov_xy_m2, float)[pv]
    unknown = heading_unknown(cfg, pv, fix)  # [K] matched to the lanes of both directions
    if conditioning:
        if states is None:
            states = store.predicted(pf, pv, fix, state.t_s, cfg, lane_map)
        shift = np.zeros((f, state.n_particles, 2)) if cfg.adaptive.enabled else None  # (rows without pairs: 0)
        err, pcov, oneway, fit = condition_road(state, store, cfg, lane_map, pf, pv, fix, states, starts, rows, ll,
                                                spans, shift)
        unknown &= ~oneway  # a one-way street has one direction to match
    else:
        shift = None
        gc = pair_shift(state.bias_m, pf, pv, fix)  # [K, P, 2] G_i C_p (after the fresh conditioning)
        fit = np.full(f, np.nan)
        if cfg.road.enabled:
            lp = pair_log_likelihood(cfg, lane_map, state.bias_m, pf, pv, fix)
            ll[rows] += np.add.reduceat(lp, starts, axis=0)
            fit[rows] = road_fit(state.log_w, rows, np.add.reduceat(lp, starts, axis=0), np.diff(np.r_[starts, pf.size]))
        state.log_w = normalise_log_weights(state.log_w + ll)
        w = np.exp(state.log_w)[pf]
        k = pf.size
        post = PairStates(fix.keys[pv], np.zeros_like(gc), cov_fix, np.zeros((k, state.n_particles)),
                          np.zeros(k, bool), np.full(k, state.t_s), np.zeros(k, np.uint64))
    inv = inverse_order(order)
    pairs = (err[inv], pcov[inv]) if conditioning else pair_estimates(order, w, gc, post)
    measured = None
    if shift is not None:
        measured = np.zeros(f, bool)
        measured[rows] = True
    return UpdateResult(effective_sample_size(state.log_w), fit, pairs, unknown[inv], shift, measured)


def _weigh_residuals(state: BankState, cfg, pv, fix: FixInput, starts, rows, ll) -> None:
    """The pseudo-range residual part of an update (pairs grouped by filter: ``starts``,
    ``rows``): rising columns drawn given the residuals (``rising_satellite_draw``), new
    filters drawn from prior x residual likelihood, and, with ``use_residual``, the other
    filters' residual log-likelihoods added to ``ll[F, P]``; the filters are no longer
    fresh."""
    has_res = fix.resid_a is not None and fix.resid_nu_m is not None
    conditioned = np.zeros(state.n_filters, dtype=bool)  # rows whose rising columns were drawn given the residuals now
    if cfg.rising_satellite_draw == "conditional" and has_res and state.rise_wait[rows].any():
        conditioned = condition_risen(state, pv, starts, rows, fix)
    if cfg.use_residual and has_res:
        a_f, b_f = residual_sums(fix, pv, starts)  # [R, S, S], [R, S]
        fresh = state.fresh[rows]
        if fresh.any():  # new filters: draw from prior x residual likelihood instead
            fr = rows[fresh]
            state.bias_m[fr] = condition_prior(state.bias_m[fr], state.prior_sigma_m, a_f[fresh], b_f[fresh])
            state.rise_wait[fr] = False
        # rows drawn from prior x residuals now (fresh, or a rising column) are not
        # weighted by the same residuals again (a filter with a rising column skips
        # this update's residual weight for its other columns too: the marginal over
        # the new column would be the exact weight; residuals are off by default)
        weigh = ~fresh & ~conditioned[rows]
        rows_r, a_f, b_f = rows[weigh], a_f[weigh], b_f[weigh]
        c = state.bias_m[rows_r]  # [R, P, S]
        quad = np.einsum("rps,rps->rp", c @ a_f, c)
        ll[rows_r] += -0.5 * quad + np.einsum("rps,rs->rp", c, b_f)
    state.fresh[rows] = False


def condition_road(state: BankState, store: PairStore, cfg, lane_map, pf, pv, fix: FixInput, states: PairStates,
                   starts, rows, ll, spans, shift_out=None):
    """The road part of :func:`update` with road conditioning, for pairs ``(pf[K],
    pv[K])`` grouped by filter (``starts``, ``rows``: each filter's first pair and its
    row): each member's road measurement (``G_i C_p`` and the positions made block by
    block), the filters' weights (``ll[F, P]``: the other log-likelihoods of this update,
    added here), the members' conditioned states (stored in ``store`` for the next update,
    after them the stored pairs that missed it) and the pairs' estimates. Returns ``(err
    [K, 2], pcov [K, 2, 2], oneway [K], fit [F])``, ``oneway``: members matched to a
    one-way street; ``fit``: :func:`.road.road_fit` (NaN for filters without members).

    The filters are taken in blocks of at most ``update_block_points`` points
    (:func:`.road.update_blocks`; whole filters, neighbours together; ``spans``: each
    block's ``(first, end)`` filter segments, one run of the pairs,
    :func:`.road.order_and_spans`), so that the ``[K, P]`` measurement is never whole in
    memory; every number of a filter is the same whatever the blocks (its members' lanes
    are exact, its sums its own).

    A block whose filters hold fewer than ``P`` particles (``estimation.adaptive``: the
    blocks are cut by count) measures only their first ``P_b`` slots (the others have
    weight zero; their stored states are copies of the first slot's). ``shift_out[F, P,
    2]``: written with each filter's first member's ``G_i C_p``."""
    k = pf.size
    p_all = state.n_particles
    n_active = state.counts()
    # the new stored states: this update's pairs, then the kept ones (no concatenation)
    mu_s, cov_s, log_z_s = store.begin_update(pf, states, state.t_s, cfg.road.state_memory_s, cfg.compute.store_float32)
    state.log_w = state.log_w.copy()  # changed block by block below: a new array, as before
    err, pcov = np.empty((k, 2)), np.empty((k, 2, 2))
    oneway = np.zeros(k, bool)
    one = np.asarray(lane_map.oneway, bool) if hasattr(lane_map, "oneway") else None
    fit = np.full(state.n_filters, np.nan)
    done = np.zeros(state.n_filters, bool)
    members = np.diff(np.r_[starts, k])
    cond = condition_pairs if cfg.compute.compiled_kernels else condition_pairs_numpy
    width = shift_width(pf)  # the whole update's form of G C, for every block
    split = None
    if states.map_var is not None:  # the states hold fix error + map offset: the estimates are the fix error's share
        a = fix_share(states.r_cov, states.map_var)
        split = (a, states.r_cov - a @ (states.r_cov + states.map_var[:, None, None] * np.eye(2)) @ a)
    ends = np.r_[starts[1:], k]
    for a_seg, b_seg in spans:  # each block a run of pairs: views, no copies
        lo, hi = int(starts[a_seg]), int(ends[b_seg - 1])
        idx = slice(lo, hi)
        st_b = states if (lo, hi) == (0, k) else states.take(idx)
        seg = slice(a_seg, b_seg)
        s0, r_b = starts[seg] - lo, rows[seg]
        pf_b, pv_b = pf[idx], pv[idx]
        pb = int(n_active[r_b].max())  # the block's particles (all P but with estimation.adaptive)
        full = pb == p_all
        ps = slice(None) if full else slice(0, pb)
        bias = state.bias_m if full else state.bias_m[:, :pb]
        gc_b = pair_shift(bias, pf_b, pv_b, fix, width)  # [k_b, P_b, 2] G_i C_p (after the fresh conditioning)
        mu_b = st_b.mu if full else np.ascontiguousarray(st_b.mu[:, :pb])
        meas = measure_road(cfg, lane_map, pv_b, fix, gc_b, mu_b, st_b.cov)
        if shift_out is not None:  # the sampled part's image: the first member's G_i C_p
            shift_out[r_b, :pb] = gc_b[s0]
        # a member standing still since its last update: the ratio to that update's
        # likelihood (log_z), a moving one: a new factor (log_z = 0)
        ll_b = np.add.reduceat(meas.log_lik - st_b.log_z[:, ps], s0, axis=0)
        if full:
            ll[r_b] += ll_b
        else:
            ll[r_b, :pb] += ll_b
        # the fit under the weights before this update
        fit[r_b] = road_fit(state.log_w[:, ps], r_b, np.add.reduceat(meas.log_lik, s0, axis=0), members[seg])
        if full:
            state.log_w[r_b] = normalise_log_weights(state.log_w[r_b] + ll[r_b])
        else:  # the slots past the count keep weight zero
            state.log_w[r_b, :pb] = normalise_log_weights(state.log_w[r_b, :pb] + ll[r_b, :pb])
        done[r_b] = True
        if meas.lane is not None and one is not None:
            lane = np.asarray(meas.lane)
            oneway[idx] = np.where(lane >= 0, one[np.maximum(lane, 0)], False).all(axis=1)
        # the members' states conditioned on the road, what is stored of them (a
        # standing member's parent, unconditioned, with this update's likelihood for
        # the next ratio; a moving member's conditioned state), and the pairs'
        # estimates, in one pass per pair (the numpy form: the reference)
        # written in place: this update's pairs are the stored rows' head, in their order
        if full:
            heads = (mu_s[idx], cov_s[idx], log_z_s[idx], err[idx], pcov[idx])
        else:  # the block's particles in arrays of their own, then copied in with the empty slots
            heads = (np.empty((hi - lo, pb, 2), mu_s.dtype), cov_s[idx], np.empty((hi - lo, pb), log_z_s.dtype),
                     err[idx], pcov[idx])
        got = cond(np.exp(state.log_w[:, ps]), pf_b, mu_b, st_b.cov, meas, gc_b, st_b.standing, out=heads,
                   split=None if split is None else (split[0][idx], split[1][idx]))
        for a, o in zip(heads, got):
            if o is not a:  # (the numpy form makes its own arrays)
                a[...] = o
        if not full:  # the slots past the count: finite copies of the first slot (weight zero)
            mu_s[idx, :pb], log_z_s[idx, :pb] = heads[0], heads[2]
            mu_s[idx, pb:], log_z_s[idx, pb:] = heads[0][:, :1], heads[2][:, :1]
        del meas, got, gc_b
    rest = ~done  # the filters without members: renormalised as every filter is once per update
    state.log_w[rest] = normalise_log_weights(state.log_w[rest] + ll[rest])
    store.end_update(pf, states, mu_s, cov_s, log_z_s)
    return err, pcov, oneway, fit
