"""The fast filter bank: many RBPFs over one satellite set, its stages run in order.

:class:`FastRbpfBank` holds the particle sets (:class:`.state.BankState`), the stored
members' states (:class:`.pairs.PairStore`) and the recovery's counts
(:class:`.recovery.Recovery`), and :meth:`FastRbpfBank.step` runs the stages on them:
satellites -> prediction (:mod:`.prediction`) -> fusion (:mod:`.fusion`) -> update
(:mod:`.update`, the road measurement of :mod:`.road`) -> estimates (:mod:`.estimates`)
-> resampling (:mod:`.resampling`) -> recovery (:mod:`.recovery`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Hashable, Sequence

import numpy as np

from ..config import EstimationConfig
from .estimates import common_error_moments, corrected_positions
from .fusion import fuse
from .inputs import FixInput
from .pairs import PairStates, PairStore
from .prediction import predict
from .recovery import Recovery
from .resampling import resample_filters
from .road import inverse_order, order_and_spans, pair_log_likelihood
from .state import BankState
from .update import update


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
    particles: ``[F]`` each filter's particle count after the step (``P``, or with
        ``estimation.adaptive`` what KLD-sampling gave it), or None.
    """

    bias_m: np.ndarray
    bias_cov_m2: np.ndarray
    ess: np.ndarray
    resampled: np.ndarray
    pair_error_m: np.ndarray | None = None
    pair_cov_m2: np.ndarray | None = None
    particles: np.ndarray | None = None


class _StateField:
    """An attribute of the bank that is its :class:`.state.BankState`'s, read and written
    through."""

    def __set_name__(self, owner, name: str) -> None:
        self.name = name

    def __get__(self, bank, owner=None):
        return self if bank is None else getattr(bank.state, self.name)

    def __set__(self, bank, value) -> None:
        setattr(bank.state, self.name, value)


class FastRbpfBank:
    """``F`` fast RBPFs over one satellite set, updated with one array computation.

    Parameters
    ----------
    config: :class:`EstimationConfig` (particles, prior, random walk, floor, ...).
    lane_map: object with ``nearest(x_m, y_m, max_dist_m=)`` (:class:`LaneMap`).
    rng: the bank's own generator.

    Attributes
    ----------
    state: :class:`.state.BankState` (keys, satellites, particles, weights, clock).
    pairs: :class:`.pairs.PairStore`, the stored (filter, member) pairs (road conditioning).
    recovery: :class:`.recovery.Recovery` (its bursts so far: :attr:`bursts`).
    fit: ``[F]`` the last update's log road likelihood per member (the recovery trigger).
    last_pairs: ``(error_m[K, 2], cov_m2[K, 2, 2])`` the last update's pair estimates.
    ambiguous: ``[K]`` the last update's pairs matched to the lanes of both directions.
    """

    def __init__(self, config: EstimationConfig, lane_map, rng: np.random.Generator) -> None:
        self.config = config
        self.lane_map = lane_map
        self.rng = rng
        self.n_particles = int(config.n_particles)
        self.state = BankState(self.n_particles, config.prior_sigma_m, config.common_tau_s)
        self.pairs = PairStore(self.n_particles)
        self.recovery = Recovery(config)
        self.last_pairs: tuple[np.ndarray, np.ndarray] | None = None
        self.fit = np.zeros(0)
        self.ambiguous = np.zeros(0, dtype=bool)
        # (shift_m [F, P, 2], measured [F]): the last update's first-member shifts (adaptive)
        self._shift: tuple[np.ndarray, np.ndarray] | None = None

    # -- the state ------------------------------------------------------------------------
    keys = _StateField()  #: the filters' keys in row order
    prn = _StateField()  #: ``[S]`` the columns' satellites
    prior_sigma_m = _StateField()  #: ``[S]`` the prior 1-sigma of each column's common error [m]
    bias_m = _StateField()  #: ``[F, P, S]`` the particles: common pseudo-range errors per satellite [m]
    log_w = _StateField()  #: ``[F, P]`` normalised log-weights

    @property
    def n_filters(self) -> int:
        return self.state.n_filters

    @property
    def bursts(self) -> int:
        """Recovery bursts so far (filters whose fit collapsed)."""
        return self.recovery.bursts

    def row_of(self, key: Hashable) -> int:
        """Row of filter ``key``, or -1 if the bank has no such filter."""
        return self.state.row_of(key)

    def set_satellites(self, prn: Sequence[int], prior_sigma_m=None, prior_tau_s=None) -> None:
        """Make the particle columns the satellites ``prn`` (in that order).

        ``prior_sigma_m[S]``: each satellite's prior 1-sigma now (the receivers' error
        budget, :attr:`FixInput.prior_sigma_m`); None (or a value that is not a positive
        number): ``estimation.prior_sigma_m``; ``prior_tau_s[S]`` the correlation time of
        each satellite's common error in that budget (None: ``estimation.common_tau_s``),
        for the Gauss-Markov prediction. Kept PRNs keep their columns; a new PRN's
        column is drawn from its prior ``N(0, prior_sigma^2)`` for every filter and particle
        (one draw of shape ``[F, P, n_new]``); PRNs no longer listed are dropped. At the next :meth:`update`
        whose fixes carry the residual terms, those draws become draws from the new
        satellite's conditional distribution given the particle's other columns
        (:func:`.prediction.condition_new_columns`), so that a satellite that rises does not move the
        particles' positions by a prior draw.
        """
        self.state.set_satellites(prn, prior_sigma_m, self.rng, prior_tau_s)

    def set_filters(self, keys: Sequence[Hashable], parents: Sequence[int] | None = None) -> None:
        """Make the bank's filters ``keys`` (in that order).

        ``parents[j]``: row (in the current bank) whose particles and weights the new
        filter ``j`` copies, or -1 for a fresh filter drawn from the prior. Default: a key
        already present keeps its own particles, a new key starts from the prior. New
        filters' particles come from one draw of shape ``[n_new, P, S]``. The stored pairs
        follow their filters (:meth:`.pairs.PairStore.carry`).
        """
        par = self.state.set_filters(keys, parents, self.rng)
        self.pairs.carry(par)

    # -- the stages -----------------------------------------------------------------------
    def predict(self, dt_s: float) -> None:
        """``C <- a C + sigma_rw * sqrt(dt) * N(0, 1)`` (one draw ``[F, P, S]``;
        :func:`.prediction.predict`)."""
        predict(self.state, dt_s, self.config, self.rng)

    def pair_states(self, pf: np.ndarray, pv: np.ndarray, fix: FixInput) -> PairStates:
        """The fix-error states of pairs ``(pf[K], pv[K])`` predicted to now
        (:meth:`.pairs.PairStore.predicted`)."""
        return self.pairs.predicted(pf, pv, fix, self.state.t_s, self.config, self.lane_map)

    def pair_log_likelihood(self, pair_filter: np.ndarray, pair_vehicle: np.ndarray, fix: FixInput) -> np.ndarray:
        """Road log-likelihood of every (filter, member) pair and particle, ``[K, P]``
        (:func:`.road.pair_log_likelihood`)."""
        return pair_log_likelihood(self.config, self.lane_map, self.state.bias_m, pair_filter, pair_vehicle, fix)

    def pair_order(self, pair_filter, pair_vehicle, fix: FixInput) -> np.ndarray | None:
        """The order in which :meth:`update` takes pairs ``(pair_filter[K],
        pair_vehicle[K])``, or None when they are in it already (:func:`.road.order_and_spans`)."""
        counts = self.state.counts() if self.state.adaptive() else None
        return order_and_spans(self.config, self.n_particles, pair_filter, pair_vehicle, fix, counts)[0]

    def update(self, pair_filter, pair_vehicle, fix: FixInput, states: PairStates | None = None) -> np.ndarray:
        """Weight every filter by its members' likelihoods; returns ESS ``[F]``.

        ``pair_filter[K]`` (rows of this bank) and ``pair_vehicle[K]`` (rows of ``fix``)
        list the members of each filter this step; a filter without pairs keeps its
        weights. ``fix.prn`` must equal the bank's satellites (call
        :meth:`set_satellites` first). With road conditioning, ``states`` are the pairs'
        predicted fix-error states (:meth:`pair_states`; made here if None); the
        conditioned states are stored for the next update, and :attr:`last_pairs` holds
        the pairs' position estimates of this update (:func:`.update.update`).
        """
        self.last_pairs = None
        res = update(self.state, self.pairs, self.config, self.lane_map, pair_filter, pair_vehicle, fix, states)
        self._shift = None if res.shift_m is None else (res.shift_m, res.measured)
        if res.pairs is not None:
            self.fit, self.last_pairs, self.ambiguous = res.fit, res.pairs, res.ambiguous
        return res.ess

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """Weighted mean ``[F, S]`` and covariance ``[F, S, S]`` of the common errors."""
        return common_error_moments(self.state.bias_m, self.state.log_w)

    def resample_if_needed(self) -> np.ndarray:
        """Systematic resampling of the filters whose ESS < threshold; returns the mask ``[F]``
        (:func:`.resampling.resample_filters`; the stored members' states follow). With
        ``estimation.adaptive`` a resampled filter takes the count KLD-sampling gives it
        over the last update's shifts."""
        adaptive = self.config.adaptive if self.config.adaptive.enabled else None
        shift, measured = self._shift if self._shift is not None else (None, None)
        self._shift = None
        if shift is not None and shift.shape[0] != self.n_filters:
            shift = measured = None
        return resample_filters(self.state, self.pairs, self.config.resample_ess_fraction, self.rng,
                                adaptive, shift, measured)

    def fuse(self, dest_row, src_row, count, sent: int = 0, states=None, pair_filter=None) -> None:
        """ICL fusion: the particles of filters ``dest`` drawn from the sets of ``src``
        (triples ``(dest_row[T], src_row[T], count[T])``; ``sent``: the particles a source's
        packet carries, 0 its whole set; :func:`.fusion.fuse`)."""
        fuse(self.state, self.pairs, dest_row, src_row, count, self.rng, states=states, pair_filter=pair_filter,
             sent=sent)

    def inject(self, pair_filter, pair_vehicle, fix: FixInput) -> np.ndarray:
        """A burst after an update for the filters whose fit collapsed
        (:meth:`.recovery.Recovery.inject`, by the last update's fit); returns the mask of
        filters that burst."""
        return self.recovery.inject(self.state, self.pairs, pair_filter, pair_vehicle, fix, self.fit, self.rng)

    def step(self, dt_s: float, pair_filter, pair_vehicle, fix: FixInput, fusion=None) -> BankStep:
        """Satellites -> predict -> (fusion) -> update -> estimate -> resample -> recovery.
        Filters already set.

        ``fusion``: ``(dest_row, src_row, count)`` triples for :meth:`fuse` (and optionally
        the particles each source sends), applied to the predicted sets before this
        update's likelihoods (ICL).
        """
        cfg = self.config
        self.set_satellites(fix.prn, fix.prior_sigma_m, fix.prior_tau_s)
        self.predict(dt_s)
        pf = np.asarray(pair_filter, dtype=int).ravel()
        pv = np.asarray(pair_vehicle, dtype=int).ravel()
        # the pairs in the update's order from the start: their states are made in it (no copy)
        order = self.pair_order(pf, pv, fix) if pf.size and self.n_filters else None
        if order is not None:
            pf, pv = pf[order], pv[order]
        states = None
        if cfg.road.enabled and cfg.road.conditioning and pf.size:
            states = self.pair_states(pf, pv, fix)
            # the stored pairs renewed now are done with: before the fusion reorders them
            self.pairs.prune(pf, states, self.state.t_s, cfg.road.state_memory_s)
        if fusion is not None:
            self.fuse(*fusion, states=states, pair_filter=pf)
        ess = self.update(pf, pv, fix, states=states)
        mean, cov = self.estimate()
        resampled = self.resample_if_needed()
        if pf.size and Recovery.wanted(cfg):
            self.recovery.move(self.state, self.pairs, self.lane_map, pf, pv, fix, self.ambiguous, self.rng)
            self.inject(pf, pv, fix)
        err, pcov = self.last_pairs if self.last_pairs is not None else (None, None)
        if order is not None:  # back to the caller's order of the pairs
            inv = inverse_order(order)
            err = None if err is None else err[inv]
            pcov = None if pcov is None else pcov[inv]
            self.last_pairs = None if self.last_pairs is None else (err, pcov)
            self.ambiguous = self.ambiguous[inv] if len(self.ambiguous) == order.size else self.ambiguous
        return BankStep(mean, cov, ess, resampled, err, pcov, self.state.counts().copy())

    # -- positions ------------------------------------------------------------------------
    @staticmethod
    def corrected_positions(bias_m: np.ndarray, pair_filter, pair_vehicle, fix: FixInput) -> np.ndarray:
        """``xy_i - G_i @ C_hat_f`` for pairs ``(f, i)``: ``[K, 2]`` network metres
        (:func:`.estimates.corrected_positions`)."""
        return corrected_positions(bias_m, pair_filter, pair_vehicle, fix)
