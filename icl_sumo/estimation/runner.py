"""Runs the configured localization mechanisms side by side on every epoch.

:class:`MechanismRunner` only builds the mechanisms named in ``estimation.mechanisms``
(each by its kind's builder, registered here in :mod:`~icl_sumo.estimation.registry`),
gives each its own generator and calls them in turn with the same
:class:`~icl_sumo.estimation.mechanism.StepContext`: what the vehicles know this epoch
(:class:`~icl_sumo.estimation.inputs.EstimatorInput`), their fixes in the form the fast
filter takes, and whether the filters update (every ``estimation.update_every``-th epoch)
or hold their estimates.

Generators: the runner's generator spawns one child per *registered* filter mechanism, in
the registry's order (:func:`~icl_sumo.estimation.registry.filter_mechanisms`), whichever
are configured; a mechanism's draws therefore do not depend on which other mechanisms run
beside it (adding one to a run leaves the others' results unchanged to the bit).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..keyed_random import hash64_of_ids
from . import registry
from .centralized import CentralizedMechanism
from .config import CentralizedConfig, EstimationConfig, IclConfig, check_distinct_mechanisms
from .decentralized import DecentralizedMechanism
from .filters import ExactFilters, FastFilters
from .icl import IclMechanism
from .inputs import EstimatorInput
from .mechanism import MechanismEstimate, StepContext
from .raw import RawMechanism
from .rbpf import fix_input_from_receiver


@dataclass(frozen=True)
class StepEstimates:
    """All mechanisms' estimates of one epoch: ``by_mechanism[name]``."""

    t_s: float
    vehicle_ids: list
    prn: np.ndarray
    updated: bool
    by_mechanism: dict


@dataclass(frozen=True)
class BuildContext:
    """What a mechanism may be built with (one per runner)."""

    config: EstimationConfig
    lane_map: object
    frame: object
    receiver: object
    motion: object
    centralized: CentralizedConfig
    icl: IclConfig

    def filter_set(self, rng: np.random.Generator, n_particles: int | None = None):
        """The configured filter kind (fast bank or exact filters) with generator ``rng``
        and ``n_particles`` particles per filter (None: ``estimation.n_particles``)."""
        config = self.config
        if n_particles is not None and n_particles != config.n_particles:
            config = dataclasses.replace(config, n_particles=int(n_particles))
        if config.filter_kind == "exact":
            return ExactFilters(config, self.lane_map, self.frame, rng, self.receiver, self.motion)
        if config.filter_kind == "fast":
            return FastFilters(config, self.lane_map, rng)
        raise ConfigError(f"estimation.filter_kind = {self.config.filter_kind!r} is not allowed: expected 'fast' or 'exact'")


@registry.builder("raw")
def _raw(b: BuildContext, rng, name: str, variant: None) -> RawMechanism:
    return RawMechanism()


@registry.builder("centralized")
def _centralized(b: BuildContext, rng: np.random.Generator, name: str, scope: str) -> CentralizedMechanism:
    n = registry.particles_of(name, b.config, b.centralized, b.icl)
    return CentralizedMechanism(b.filter_set(rng, n), scope, name)


@registry.builder("decentralized")
def _decentralized(b: BuildContext, rng: np.random.Generator, name: str, variant: None) -> DecentralizedMechanism:
    return DecentralizedMechanism(b.filter_set(rng))


@registry.builder("icl")
def _icl(b: BuildContext, rng: np.random.Generator, name: str, rule: str) -> IclMechanism:
    bank_rng, rule_rng = rng.spawn(2)
    n = registry.particles_of(name, b.config, b.centralized, b.icl)
    return IclMechanism(b.filter_set(bank_rng, n), rule, b.icl, n, rule_rng, name)


class MechanismRunner:
    """The configured mechanisms, stepped together.

    Parameters
    ----------
    config: :class:`EstimationConfig`.
    lane_map: :class:`icl_sumo.network.lanes.LaneMap` of the network.
    rng: generator of the estimators (each filter mechanism gets a child, see above).
    frame: :class:`GeoFrame` (needed for the residual likelihood and by the exact filters).
    receiver: :class:`~icl_sumo.gnss.config.ReceiverConfig` of the exact filters' EKFs
        (the vehicles' own receiver settings; default ``ReceiverConfig()``).
    motion: motion model of the exact filters' EKFs (default: constant velocity from
        ``receiver``).
    centralized, icl: the ``[centralized]`` and ``[icl]`` settings (defaults if None).
    """

    def __init__(self, config: EstimationConfig, lane_map, rng: np.random.Generator, frame=None, receiver=None,
                 motion=None, *, centralized: CentralizedConfig | None = None, icl: IclConfig | None = None) -> None:
        if config.filter_kind == "exact" and frame is None:
            raise ConfigError(
                "estimation.filter_kind = 'exact' needs the GeoFrame of the network; "
                "fix: pass frame= to MechanismRunner (or use filter_kind = 'fast')"
            )
        self.config = config
        self.frame = frame
        centralized, icl = centralized or CentralizedConfig(), icl or IclConfig()
        check_distinct_mechanisms(config.mechanisms, centralized, icl)
        build = BuildContext(config, lane_map, frame, receiver, motion, centralized, icl)
        order = registry.filter_mechanisms()
        streams = dict(zip(order, rng.spawn(len(order))))
        self.mechanisms: dict = {}
        for name in config.mechanisms:
            if not registry.is_mechanism(name):
                raise ConfigError(f"estimation.mechanisms: unknown {name!r}; allowed: "
                                  f"{', '.join(registry.mechanism_names())}")
            mech = registry.build(name, build, streams.get(name), centralized, icl)
            if registry.kind_of(name).filters:
                mech.fix_error_tau_s = config.fix_error_tau_s if config.road.conditioning else 0.0
            self.mechanisms[name] = mech
        self._epoch = 0
        self._pool = None  # the threads that step the filter mechanisms side by side (made at first use)
        self._pool_size = 0
        self._parallel_ok: bool | None = None  # whether numba's threading layer takes calls from several threads
        self._keys: dict = {}  # vehicle id -> its key (a hash), the same every epoch
        self._heading: dict = {}  # vehicle id -> (start of its current drive [s] or None, last direction driven [deg])
        self._last_prn: set = set()  # the satellites of the last update

    def _vehicle_keys(self, vehicle_ids) -> np.ndarray:
        """``[V]`` uint64 keys of the ids (cached; ids that left are forgotten)."""
        ids = [str(v) for v in vehicle_ids]
        new = [v for v in ids if v not in self._keys]
        if new:
            self._keys.update(zip(new, hash64_of_ids(0, new).tolist()))
        if len(self._keys) > 4 * max(len(ids), 1000):
            keep = set(ids)
            self._keys = {k: h for k, h in self._keys.items() if k in keep}
        return np.array([self._keys[v] for v in ids], dtype=np.uint64)

    #: A direction of travel is remembered once the vehicle has kept it this long above
    #: the heading speed (so that a burst of velocity noise of a standing receiver is not).
    HEADING_MEMORY_AFTER_S = 1.0

    def _headings(self, t_s: float, vehicle_ids, vel_mps) -> np.ndarray | None:
        """``[V]`` each vehicle's direction of travel (0 = north, clockwise; NaN: unknown):
        that of its receiver's velocity when faster than ``estimation.road.heading_min_speed_mps``,
        else the last one it drove in for at least :data:`HEADING_MEMORY_AFTER_S` (a car
        stopped in a queue still faces its lane); unknown for a vehicle that has not driven
        since it appeared. What the vehicle itself knows."""
        if vel_mps is None:
            return None
        vel = np.asarray(vel_mps, float).reshape(-1, 2)
        ids = [str(v) for v in vehicle_ids]
        with np.errstate(invalid="ignore"):
            moving = np.hypot(vel[:, 0], vel[:, 1]) > self.config.road.heading_min_speed_mps
        now = np.degrees(np.arctan2(vel[:, 0], vel[:, 1])) % 360.0
        out = np.empty(len(ids))
        for i, v in enumerate(ids):
            since, known = self._heading.get(v, (None, np.nan))
            if moving[i]:
                since = t_s if since is None else since
                if t_s - since >= self.HEADING_MEMORY_AFTER_S - 1e-9:
                    known = float(now[i])
                out[i] = now[i]
            else:
                since = None
                out[i] = known
            self._heading[v] = (since, known)
        if len(self._heading) > 4 * max(len(ids), 1000):
            keep = set(ids)
            self._heading = {k: h for k, h in self._heading.items() if k in keep}
        return out

    def diagnostics(self) -> dict:
        """Per filter mechanism what its filters did so far: ``{name: {"bursts": n}}``, and
        for the fast filters ``"particles_per_filter"``, the mean particle count of a filter
        over the updates (``estimation.adaptive``: what KLD-sampling gave them; else the
        fixed count)."""
        out = {}
        for name, m in self.mechanisms.items():
            if not hasattr(m, "filters"):
                continue
            out[name] = {"bursts": int(m.filters.bursts)}
            log = getattr(m.filters, "particle_log", None)
            if log:
                f = sum(r[1] for r in log)
                out[name]["particles_per_filter"] = round(sum(r[2] for r in log) / f, 2) if f else None
        return out

    def particle_series(self) -> dict:
        """Per fast filter mechanism its updates' ``(t_s, filters, particles)`` (the bank's
        filters and their particles in all)."""
        return {name: list(m.filters.particle_log) for name, m in self.mechanisms.items()
                if getattr(getattr(m, "filters", None), "particle_log", None)}

    def will_update(self) -> bool:
        """Whether the next :meth:`step` updates the filters (else they hold their estimates)."""
        return self._epoch % self.config.update_every == 0

    def step(self, inputs: EstimatorInput, links_by: dict | None = None) -> StepEstimates:
        """Estimates of every configured mechanism for this epoch. ``links_by``: the links
        a mechanism gets instead of ``inputs.links`` (by name; a congested channel delivers
        each mechanism's packets under its own load)."""
        cfg = self.config
        update = self.will_update()
        # the residual terms: for the residual likelihood, and (at an update) whenever a
        # satellite rose since the last one, to draw its column from its conditional
        rose = (update and cfg.rising_satellite_draw == "conditional"
                and bool(set(inputs.prn.tolist()) - self._last_prn))
        use_res = (cfg.use_residual or rose) and self.frame is not None
        obs = inputs.gnss
        fix = fix_input_from_receiver(
            inputs.fix,
            inputs.prn,
            pr_m=obs.pr_m if use_res else None,
            sat_ecef_m=obs.sat_ecef_m if use_res else None,
            frame=self.frame if use_res else None,
            sigma_m=obs.sigma_m,
            valid=obs.valid,
            vehicle_key=self._vehicle_keys(inputs.vehicle_ids),
            heading_deg=self._headings(float(inputs.t_s), inputs.vehicle_ids, getattr(inputs.fix, "vel_mps", None)),
            prior_sigma_m=obs.common_sigma_m if cfg.prior == "budget" else None,
            prior_tau_s=getattr(obs, "common_tau_s", None) if cfg.prior == "budget" else None,
        )
        if update:
            self._last_prn = set(inputs.prn.tolist())
        self._epoch += 1
        ctx = StepContext(inputs, fix, update)
        ctxs = {}
        for name in self.mechanisms:
            own = links_by.get(name) if links_by else None
            ctxs[name] = ctx if own is None else StepContext(dataclasses.replace(inputs, links=own), fix, update)
        side = self._side_by_side(update, inputs)
        futures = {}
        if side:
            pool, per = self._threads(len(side))
            futures = {name: pool.submit(_step_in_thread, self.mechanisms[name], ctxs[name], per) for name in side}
        out: dict[str, MechanismEstimate] = {}
        for name, mech in self.mechanisms.items():  # (the caller's order; results as if one after the other)
            out[name] = futures[name].result() if name in futures else mech.step(ctxs[name])
        if update and self._parallel_ok is None:
            self._parallel_ok = _threading_layer_is_safe()
        return StepEstimates(float(inputs.t_s), list(inputs.vehicle_ids), inputs.prn, update, out)

    def _side_by_side(self, update: bool, inputs: EstimatorInput) -> list[str]:
        """The filter mechanisms this step runs in threads side by side (none: one after the
        other): at an update, with ``estimation.compute.mechanism_threads`` not 1, more than
        one filter mechanism, a numba threading layer that takes parallel calls from
        several threads (known after the first update, which runs one after the other), and
        an update small enough that its memory is not the concern: each mechanism's
        (member, particle) points, about ``(vehicles + links) * particles``, within
        ``compute.update_block_points`` (two updates at once at penetration 1.0 took the
        peak from 1.67 to 2.57 GB for a few percent of speed; at 0.1 they are 1.3x as
        fast)."""
        cfg = self.config
        want = int(cfg.compute.mechanism_threads)
        names = [n for n in self.mechanisms if registry.kind_of(n).filters]
        if not update or want == 1 or len(names) < 2 or not self._parallel_ok:
            return []
        points = (len(inputs.vehicle_ids) + inputs.links.n_links) * int(cfg.n_particles)
        return names if points <= int(cfg.compute.update_block_points) else []

    def _threads(self, n_mechanisms: int):
        """``(pool, numba threads per mechanism)``: ``mechanism_threads`` threads (0: as many
        as numba has, at most one per mechanism), each mechanism's compiled kernels on its
        share of numba's threads (the cores are not oversubscribed)."""
        import numba

        cores = int(numba.get_num_threads())
        want = int(self.config.compute.mechanism_threads)
        n = max(1, min(n_mechanisms, want if want > 0 else cores))
        if self._pool is None or self._pool_size != n:
            self.close()
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(max_workers=n, thread_name_prefix="icl-mechanism")
            self._pool_size = n
        return self._pool, max(1, cores // n)

    def close(self) -> None:
        """Stop the mechanisms' threads (if any; a later step starts them again)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __del__(self) -> None:
        pool = getattr(self, "_pool", None)
        if pool is not None:
            pool.shutdown(wait=False)


def _step_in_thread(mech, ctx: StepContext, numba_threads: int) -> MechanismEstimate:
    """One mechanism's step in a pool thread, its compiled kernels on ``numba_threads``
    (numba's thread count is per calling thread)."""
    import numba

    numba.set_num_threads(max(1, min(int(numba_threads), numba.config.NUMBA_NUM_THREADS)))
    return mech.step(ctx)


def _threading_layer_is_safe() -> bool | None:
    """Whether numba's threading layer (chosen at the first parallel call) takes parallel
    calls from several threads at once: ``omp`` and ``tbb`` do; ``workqueue`` (numba's
    fallback) aborts the process on them. None while no parallel function has run (an
    update without pairs): asked again at the next update."""
    import numba

    try:
        return numba.threading_layer() in ("omp", "tbb")
    except ValueError:  # no parallel function has run yet
        return None
