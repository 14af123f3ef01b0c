"""ICL fusion inside a bank: the particles of destination filters drawn from the predicted
sets of source filters (:func:`fuse`), before the update's likelihoods. The weights and
counts come from :mod:`icl_sumo.estimation.fusion` (the rules) through the filter plan.
"""

from __future__ import annotations

import numpy as np

from ...errors import IclError
from .pairs import PairStates, PairStore, reorder_states
from .particle_count import padded_log_weights, scale_counts, stacked_slots
from .resampling import systematic_draws, systematic_indices
from .state import BankState


def fuse(state: BankState, store: PairStore, dest_row, src_row, count, rng: np.random.Generator,
         states: PairStates | None = None, pair_filter=None, sent: int = 0) -> None:
    """ICL fusion: the particles of filters ``dest`` drawn from the sets of ``src``.

    Triples ``(dest_row[T], src_row[T], count[T])``, grouped by destination in the
    order given; each destination's counts sum to ``P``. From each source ``count``
    particles are drawn by systematic resampling on its weights (one uniform per
    triple, one draw of shape ``[T]``), all from the sets as they are *before* this
    call (so the order of the destinations does not matter); a destination's draws are
    stacked in triple order and get equal weights. Filters not named keep their
    particles and weights. ``states`` (:class:`.pairs.PairStates` of this update's pairs,
    road conditioning, with ``pair_filter[K]`` their filter rows): a new particle takes
    its members' states from one of the destination's own particles (the one drawn, or
    for an imported particle one drawn by the destination's weights: one more uniform per
    destination), and so do the stored pairs of ``store``. ``sent`` (``0 < sent < P``): a
    source's packet carries only its systematic resample to ``sent`` particles (one more
    uniform per importing source, after the triples' ones); the particles a destination
    imports are drawn (systematic, equal weights) from that subset; its own come from its
    whole set as before. A destination holding fewer than ``P`` particles
    (``estimation.adaptive``) draws its own count, the triples' counts scaled to it by
    largest remainders, and its slots past it hold copies with weight zero.
    """
    dest = np.asarray(dest_row, dtype=int).ravel()
    src = np.asarray(src_row, dtype=int).ravel()
    cnt = np.asarray(count, dtype=int).ravel()
    keep = cnt > 0
    dest, src, cnt = dest[keep], src[keep], cnt[keep]
    if dest.size == 0:
        return
    p = state.n_particles
    rows = np.unique(dest)
    if np.any(np.bincount(dest, weights=cnt, minlength=state.n_filters)[rows] != p):
        raise IclError("fuse: the counts of each destination filter must sum to the particle count")
    n_dest = state.counts()[rows]  # [R] each destination's count (estimation.adaptive: maybe < P)
    ragged = bool(np.any(n_dest < p))
    if ragged:  # its draws scaled to its own count (largest remainders); triples left empty drop out
        cnt = scale_counts(dest, cnt, state.counts())
        keep = cnt > 0
        dest, src, cnt = dest[keep], src[keep], cnt[keep]
    u = rng.random(dest.size)
    cw = np.cumsum(np.exp(state.log_w), axis=1)
    cw /= cw[:, -1:]
    flat = (cw + np.arange(state.n_filters)[:, None]).ravel()
    t = np.repeat(np.arange(dest.size), cnt)  # the triple of each draw
    k = np.arange(t.size) - np.repeat(np.cumsum(cnt) - cnt, cnt)  # draw index within its triple
    pos = (u[t] + k) / cnt[t] + src[t]
    idx = np.clip(np.searchsorted(flat, pos, side="right") - src[t] * p, 0, p - 1)
    m = int(sent)
    if 0 < m < p:
        imp = src[t] != dest[t]
        if imp.any():
            sources = np.unique(src[t][imp])
            u_sub = rng.random(sources.size)
            subset = systematic_draws(state.log_w[sources], np.full(sources.size, m), u_sub).reshape(sources.size, m)
            within = np.minimum(((u[t][imp] + k[imp]) / cnt[t][imp] * m).astype(int), m - 1)
            idx[imp] = subset[np.searchsorted(sources, src[t][imp]), within]
    drawn = state.bias_m[src[t], idx]  # [sum(cnt), S], in triple order
    order = np.argsort(dest[t], kind="stable")  # group the draws by destination
    # [R, P] each destination's draws (a view), or (ragged) them and copies of them in its
    # slots past its count (a gather)
    def per_dest(a):
        return a[order][stacked_slots(n_dest, p)] if ragged else a[order].reshape(rows.size, p, *a.shape[1:])

    new = state.bias_m.copy()
    new[rows] = per_dest(drawn)
    if states is not None:
        # each new particle's member states: from one of the destination's own particles
        # (the drawn one, or for an imported particle one drawn by the own weights)
        own = per_dest(np.where(src[t] == dest[t], idx, -1))
        u_own = rng.random(rows.size)
        for r_i, d in enumerate(rows):
            miss = own[r_i] < 0
            if miss.any():
                own[r_i, miss] = systematic_indices(state.log_w[d], int(miss.sum()), u_own[r_i])
        reorder_states(states, np.asarray(pair_filter, int), rows, own)
        store.follow(rows, own)  # and the members that missed this update
    state.bias_m = new
    state.log_w[rows] = padded_log_weights(n_dest, p) if ragged else -np.log(p)
    state.fresh[rows] = False
