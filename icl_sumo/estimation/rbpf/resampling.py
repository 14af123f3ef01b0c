"""Weights and resampling: normalised log-weights, the effective sample size, systematic
resampling (many filters at once, or a number of draws per filter), and the resampling
stage of a bank (:func:`resample_filters`).

The resamplers are registered by name in :data:`RESAMPLERS` (``(log_w[F, P], u[F]) ->
ancestors[F, P]``, one uniform per filter); the filters use ``"systematic"``, the one
there is.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.special import logsumexp

from .particle_count import adapted_counts, padded_log_weights, stacked_slots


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


def systematic_draws(log_w: np.ndarray, n: np.ndarray, u: np.ndarray) -> np.ndarray:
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


#: Resamplers by name: ``(log_w[F, P] normalised, u[F] uniforms in [0, 1)) -> ancestor
#: indices [F, P]``.
RESAMPLERS: dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]] = {"systematic": systematic_resample}


def draw_ancestors(log_w: np.ndarray, rng: np.random.Generator, scheme: str = "systematic") -> np.ndarray:
    """Ancestors ``[F, P]`` of the filters' normalised log-weights ``log_w[F, P]`` by the
    resampler ``scheme`` of :data:`RESAMPLERS`, with one uniform per filter (one draw of
    shape ``[F]``). The fast bank and the exact filter resample through it."""
    return RESAMPLERS[scheme](log_w, rng.random(len(log_w)))


def resample_filters(state, store, fraction: float, rng: np.random.Generator, adaptive=None,
                     shift_m: np.ndarray | None = None, measured: np.ndarray | None = None) -> np.ndarray:
    """Resample the filters of ``state`` (:class:`.state.BankState`) whose ESS is below
    ``fraction`` times their particle count; returns the mask ``[F]``.

    One uniform per resampled filter (one draw of shape ``[n_resampled]``,
    :func:`draw_ancestors`); the resampled filters get equal weights, and the stored
    member states of ``store`` (:class:`.pairs.PairStore`) follow their particles.
    ``adaptive`` (:class:`~icl_sumo.estimation.config.AdaptiveConfig`, enabled) with
    ``shift_m[F, P, 2]`` (the update's position shift of each filter's first member) and
    ``measured[F]`` (the filters that had members in it): a resampled filter draws the
    count KLD-sampling gives it (:func:`.particle_count.adapted_counts`) with the same
    uniform, its other slots copies of those draws with weight zero; a filter not
    measured (no shifts) keeps its count.
    """
    p = state.n_particles
    ess = effective_sample_size(state.log_w)
    n = state.counts()
    mask = ess < fraction * n
    if mask.any():
        rows = np.flatnonzero(mask)
        if adaptive is None:
            idx = draw_ancestors(state.log_w[rows], rng)
            log_w = -np.log(p)
            n[rows] = p
        else:
            u = rng.random(rows.size)
            lw = state.log_w[rows]
            new_n = n[rows].copy()
            if shift_m is not None:
                got = np.ones(rows.size, bool) if measured is None else np.asarray(measured, bool)[rows]
                if got.any():
                    new_n[got] = adapted_counts(shift_m[rows[got]], systematic_resample(lw[got], u[got]), p, adaptive)
            flat = systematic_draws(lw, new_n, u)  # [sum n], row by row
            idx = flat[stacked_slots(new_n, p)]
            log_w = padded_log_weights(new_n, p)
            state.n_active[rows] = new_n
        state.bias_m[rows] = np.take_along_axis(state.bias_m[rows], idx[:, :, None], axis=1)
        state.log_w[rows] = log_w
        store.follow(rows, idx)
    return mask
