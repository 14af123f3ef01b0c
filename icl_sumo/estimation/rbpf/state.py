"""The particle sets of a bank: which filters (keys, rows), which satellite columns (PRNs),
the particles and weights, and the bookkeeping of new filters and rising satellites.

:class:`BankState` is the state every stage of :mod:`icl_sumo.estimation.rbpf` reads and
changes. Satellite columns are keyed by PRN and shared by all filters, so particles are
plain common-error vectors that can be exchanged between filters (ICL fusion) without any
alignment. :func:`aligned_columns` and :func:`prior_draws` are shared with the exact filter
(:mod:`icl_sumo.estimation.rbpf_exact`).
"""

from __future__ import annotations

from typing import Hashable, Sequence

import numpy as np

from ...errors import IclError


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


def align_columns(old_prn: np.ndarray, new_prn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each new PRN: index of its old column (or -1), and the mask of new PRNs."""
    old = {int(k): i for i, k in enumerate(np.asarray(old_prn).tolist())}
    src = np.array([old.get(int(k), -1) for k in np.asarray(new_prn).tolist()], dtype=int)
    return src, src < 0


def prior_draws(prior_sigma_m, shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
    """Particles drawn from the prior ``N(0, prior_sigma^2)``: ``prior_sigma_m`` (a scalar
    or ``[S]``) times one standard-normal draw of ``shape`` (``[..., S]``)."""
    return prior_sigma_m * rng.standard_normal(shape)


def aligned_columns(bias_m: np.ndarray, old_prn, new_prn, prior_sigma_m: np.ndarray,
                    rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Particles ``bias_m[..., S_old]`` over the satellites ``old_prn`` carried over to
    ``new_prn``: kept PRNs keep their columns, a new PRN's column is drawn from its prior
    (``prior_sigma_m[S_new]``, one draw of shape ``[..., n_new]``), dropped PRNs go.
    Returns ``(bias_m[..., S_new], src[S_new], new[S_new])`` (:func:`align_columns`)."""
    src, new = align_columns(old_prn, new_prn)
    lead = bias_m.shape[:-1]
    out = np.empty(lead + (len(new_prn),))
    out[..., ~new] = bias_m[..., src[~new]]
    if new.any():
        out[..., new] = prior_draws(prior_sigma_m[new], lead + (int(new.sum()),), rng)
    return out, src, new


class BankState:
    """``F`` filters of ``P`` particles over ``S`` satellite columns.

    Attributes
    ----------
    keys: the filters' keys in row order; prn: ``[S]`` the columns' satellites;
    prior_sigma_m: ``[S]`` each column's prior 1-sigma now [m]; prior_tau_s: ``[S]`` the
    correlation time of each column's common error now [s]; bias_m: ``[F, P, S]`` the
    particles (common pseudo-range errors) [m]; log_w: ``[F, P]`` normalised log-weights;
    n_active: ``[F]`` each filter's particle count: its first ``n_active`` slots (the
    others, with ``estimation.adaptive``, copies of them with weight zero, ``log_w =
    -inf``; :mod:`.particle_count`); fresh: ``[F]`` rows started from the prior, not yet
    updated; rise_wait: ``[F, S]``
    columns drawn from the prior at a rise, not yet conditioned; t_s: the bank's clock
    (the sum of its predictions' dt) [s]; dt_s: the last prediction's dt [s].
    """

    def __init__(self, n_particles: int, default_prior_sigma_m, default_tau_s: float = 1800.0) -> None:
        self.n_particles = int(n_particles)
        self.default_prior_sigma_m = default_prior_sigma_m  # estimation.prior_sigma_m
        self.default_tau_s = float(default_tau_s)  # estimation.common_tau_s
        self.keys: list[Hashable] = []
        self.prn = np.zeros(0, dtype=int)
        self.prior_sigma_m = np.zeros(0)
        self.prior_tau_s = np.zeros(0)
        self.bias_m = np.zeros((0, self.n_particles, 0))
        self.log_w = np.zeros((0, self.n_particles))
        self.n_active = np.zeros(0, dtype=np.int64)
        self.fresh = np.zeros(0, dtype=bool)
        self.rise_wait = np.zeros((0, 0), dtype=bool)
        self.t_s = 0.0
        self.dt_s = 0.0
        self._index: dict[Hashable, int] = {}

    @property
    def n_filters(self) -> int:
        return len(self.keys)

    def row_of(self, key: Hashable) -> int:
        """Row of filter ``key``, or -1 if there is no such filter."""
        return self._index.get(key, -1)

    def counts(self) -> np.ndarray:
        """``[F]`` the filters' particle counts (:attr:`n_active`; all ``P`` when it was
        never set for these filters)."""
        if len(self.n_active) != self.n_filters:
            self.n_active = np.full(self.n_filters, self.n_particles, dtype=np.int64)
        return self.n_active

    def adaptive(self) -> bool:
        """Whether any filter holds fewer than ``P`` particles."""
        return bool(self.n_filters) and bool(np.any(self.counts() < self.n_particles))

    def set_satellites(self, prn: Sequence[int], prior_sigma_m, rng: np.random.Generator, prior_tau_s=None) -> None:
        """Make the columns the satellites ``prn`` (in that order); ``prior_sigma_m[S]``: each
        satellite's prior 1-sigma now (None, or a value that is not a positive number:
        ``estimation.prior_sigma_m``). A new PRN's column is drawn from its prior for every
        filter and particle (one draw of shape ``[F, P, n_new]``) and waits for its
        conditioning (:attr:`rise_wait`). ``prior_tau_s[S]``: each satellite's correlation
        time (None, or not a positive number: ``estimation.common_tau_s``)."""
        prn = np.asarray(prn, dtype=int).ravel()
        if len(np.unique(prn)) != len(prn):
            raise IclError(f"duplicate PRNs in the step's satellite list {prn.tolist()}; fix: pass each satellite once")
        self.prior_sigma_m = prior_sigmas(prn, prior_sigma_m, self.default_prior_sigma_m)
        self.prior_tau_s = prior_sigmas(prn, prior_tau_s, self.default_tau_s)
        if np.array_equal(prn, self.prn):
            return
        f = self.bias_m.shape[0]
        out, src, new = aligned_columns(self.bias_m, self.prn, prn, self.prior_sigma_m, rng)
        wait = np.zeros((f, len(prn)), dtype=bool)
        if self.rise_wait.shape == (f, len(self.prn)):
            wait[:, ~new] = self.rise_wait[:, src[~new]]  # still waiting from an earlier rise
        wait[:, new] = True
        self.rise_wait = wait
        self.bias_m = out
        self.prn = prn

    def set_filters(self, keys: Sequence[Hashable], parents: Sequence[int] | None,
                    rng: np.random.Generator) -> np.ndarray:
        """Make the filters ``keys`` (in that order); returns each new row's parent row
        ``[F_new]`` (-1: fresh), for the stored pairs to follow.

        ``parents[j]``: row whose particles and weights the new filter ``j`` copies, or -1
        for a fresh filter drawn from the prior (one draw of shape ``[n_new, P, S]``).
        Default: a key already present keeps its own particles, a new key starts fresh.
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
        n_active = np.full(len(keys), p, dtype=np.int64)  # a fresh filter: all its slots
        if len(self.n_active) == self.n_filters:
            n_active[old] = self.n_active[par[old]]
        n_new = int((~old).sum())
        if n_new:
            sig = self.prior_sigma_m if self.prior_sigma_m.shape == (s,) else self.default_prior_sigma_m
            bias[~old] = prior_draws(sig, (n_new, p, s), rng)
            log_w[~old] = -np.log(p)
        fresh = np.zeros(len(keys), dtype=bool)
        fresh[old] = self.fresh[par[old]] if len(self.fresh) else False
        fresh[~old] = True
        wait = np.zeros((len(keys), s), dtype=bool)  # a fresh filter's columns are all prior draws alike
        if self.rise_wait.shape == (self.n_filters, s):
            wait[old] = self.rise_wait[par[old]]
        self.rise_wait = wait
        self.keys = keys
        self._index = {k: i for i, k in enumerate(keys)}
        self.bias_m = bias
        self.log_w = log_w
        self.n_active = n_active
        self.fresh = fresh
        return par
