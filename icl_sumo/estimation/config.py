"""Settings of the cooperative map-matching estimators (the ``[estimation]`` section).

Defaults follow the paper and docs/design.md ("The estimation model"): a Rao-Blackwellized
particle filter (RBPF) whose particles are the common pseudo-range errors of the visible
satellites, a random-walk prediction, a road likelihood floored so that one off-map
vehicle cannot zero every particle, systematic resampling when the effective sample size
falls below half the particle count. Who cooperates with whom (range, neighbours) is the
channel's business: ``[dsrc]``, :class:`icl_sumo.comms.config.DsrcConfig`.

The section has three sub-sections, so that a key says what it is about:

* ``[estimation]`` itself: the filter model (mechanisms, particles, the prior and the
  prediction of the common errors, the fix-error model, resampling, the update rate);
* ``[estimation.road]`` (:class:`RoadConfig`): the road as a measurement (lane matching,
  the likelihood floor, the map's error, road conditioning and the members' stored
  states, the heading rule);
* ``[estimation.recovery]`` (:class:`RecoveryConfig`): the particles redrawn to recover a
  lost mode (every update, and in bursts);
* ``[estimation.compute]`` (:class:`ComputeConfig`): how it is computed (compiled loops,
  blocks, float32 stored states), which changes no answer beyond rounding.

The keys of the former flat section (``estimation.recovery_fraction``, ...) moved there
(:data:`icl_sumo.scenario.MOVED_KEYS`: ``estimation.recovery.fraction``, ...).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ..config import Choices, param
from ..errors import ConfigError
from . import registry

FILTER_KINDS = ("fast", "exact")


@dataclass(frozen=True)
class RoadConfig:
    """The road as a measurement (``[estimation.road]``): lane matching, its likelihood, the
    members' road-conditioned states, the heading rule."""

    enabled: bool = param(True, doc="apply the road (lane) likelihood; off = innovation likelihood only")
    likelihood_floor: float = param(
        1e-3, lo=1e-300, hi=1.0, doc="floor of each vehicle's road likelihood (one off-map car cannot zero all)"
    )
    # The road as a measurement of each member's state, not a weight applied again and
    # again: each filter keeps, per member and particle, the estimate of that member's fix
    # error conditioned on its lanes (truncated-Gaussian moment matching across the lane),
    # which decays as the fix error decorrelates (fix_error_tau_s). A car standing still
    # then adds information at the rate its fix error renews, not at every update.
    conditioning: bool = param(
        True, doc="condition each member's state on its lane (off: the road likelihood re-applied at every update)"
    )
    # A car standing still is at the same place at every update: its lane says the same
    # thing each time, however its fix error renews. Its state is then kept unconditioned
    # (the parent of the conditioning) and its road likelihood enters each update as the
    # ratio to its value at the last update (the increments telescope: the filter holds the
    # lane probability of where the car stands now, once), instead of as a new factor.
    # "Standing" is what the vehicle's own receiver says: its speed below this.
    standing_speed_mps: float = param(
        0.5, lo=0.0, hi=10.0,
        doc="a member slower than this stands still: its road likelihood enters as the ratio to its last value",
    )
    state_memory_s: float = param(
        10.0, lo=0.0, hi=1e5,
        doc="a member missing from an update (a lost packet) keeps its state this long [s] (a moving member its "
            "road-conditioned one, a standing member its unconditioned one with its last road likelihood)",
    )
    match_max_dist_m: float = param(
        50.0, lo=1.0, hi=1000.0, doc="no lane within this distance -> the floored road likelihood"
    )
    # With road conditioning this floors the covariance a member's fix-error state starts
    # from and decays to (fix_cov_scale times what its receiver reports; the conditioned
    # state can go below it). A floor larger than the receivers' own errors (0.13-0.22 m
    # smoothed, 0.3-0.6 m raw code) makes every posterior too wide and lets the state soak
    # up what the common errors should explain. It was 1.0, applied to the likelihood.
    min_cross_sigma_m: float = param(
        0.15,
        lo=0.0,
        hi=100.0,
        doc="lower bound of the position std across the lane [m]: of the members' fix-error state with road "
        "conditioning, of the road likelihood without",
    )
    # The map's own lateral error (OpenStreetMap centre lines, SUMO's lane offsets from
    # them). 0 by default: SUMO's vehicles drive on the network's lanes, so in a simulated
    # run the map is exact for them; a recorded trajectory (the Safety Pilot host) is not.
    # It applies to every vehicle (a filter cannot tell whose lane is off), and it is taken
    # as new at every update, while a real map's error stays with its lane: repeated
    # updates on one stretch of road then count it as if it averaged out. host_rush_hour
    # leaves it at 0 (docs/results.md, "The map's own error": it helped the host only in part).
    map_sigma_m: float = param(
        0.0, lo=0.0, hi=50.0,
        doc="1-sigma lateral error of the map's lane centre lines [m] (0: exact; widens the road likelihood)",
    )
    # A map's error stays with its road: the lanes of a stretch are off by the same metre
    # for hundreds of metres (network.map_error_length_m; OpenStreetMap's offsets are
    # correlated over whole ways). Taken as new at every update (0, white) the filter counts
    # that metre again at each update of a car on the stretch, and its ellipses shrink
    # around the wrong place (the realistic world's coverage 0.33-0.53, issue 25). With a
    # length, each member's state holds the map's offset beside its fix error: the road
    # measures their sum, the sum's covariance starts from R + map_sigma_m^2 I, the fix
    # error's part decays with time (fix_error_tau_s) and the map's part with the distance
    # driven, exp(-d / map_error_length_m); the estimate of the position is the fix error's
    # share of the sum (docs/design.md, "The map's error held along the road").
    map_error_length_m: float = param(
        0.0, lo=0.0, hi=1e5,
        doc="correlation length of the map's error along the road [m]: > 0 holds it in each member's state "
            "(decaying with the distance driven); 0: white, new at every update (needs map_sigma_m > 0 to matter)",
    )
    # Members of one filter on the same stretch of map share its offset; taken as
    # independent, n of them make the filter n times as sure of what is one offset (to it
    # the offset looks like a common error). On: each member's share of the map's variance
    # is multiplied by the filter's members around it, each weighted by the offsets'
    # correlation at its distance (map_error_kernel, over map_error_length_m) and by cos^2
    # of the angle between their nearest lanes (a car measures the offset across its lane:
    # cars on crossing streets measure its two components), so n members at one place on
    # one street carry the information of one.
    map_shared: bool = param(
        True, doc="with map_error_length_m > 0: members near each other share the map's offset (its variance "
                  "multiplied by their count); off: each member's offset independent",
    )
    # The correlation the filters assume between the map's offsets of two members at
    # distance d, in the count of map_shared: the shapes network.map_error_kernel gives the
    # field. A gaussian field is alike at short range (0.88 at L/2, 0.61 at L) where exp(-d / L)
    # says 0.61 and 0.37: counted with the exponential, a queue of cars on a gaussian field
    # counts its shared offset too often, and its standing cars' ellipses shrink (issue 25:
    # decentralized coverage 0.70 standing in the rush hour, seed 1). The realistic world
    # tells the filters the field's kernel, as it tells them its sigma and length.
    map_error_kernel: str = param(
        "exponential", choices=("exponential", "gaussian"),
        doc="with map_shared: the correlation of two members' map offsets at distance d, exp(-d / L) "
            "(exponential) or exp(-d^2 / 2 L^2) (gaussian), L = map_error_length_m",
    )
    # The lateral model: where a car is across its matched lane. "uniform" (the paper's):
    # anywhere in the lane, the likelihood the probability of being inside it (its sd
    # 0.92 m across a 3.2 m lane), so a car on its centre line looks better placed than its
    # posterior says. "gaussian": lane keeping, a car within lane_keeping_sigma_m of the
    # centre line, the standard deviation of lateral position (SDLP) of normal driving,
    # 0.18-0.25 m on motorways and about 0.3 m on urban roads (Verster & Roth 2011,
    # "Standard operation procedures for conducting the on-the-road driving test and
    # measurement of the SDLP", Int. J. Gen. Med. 4, 359-371; Godthelp 1984) -- and, with
    # off_lane_weight, off the mapped lane by a Gaussian of off_lane_sigma_m: the heavy
    # tail of a map that is not the street (chords for curves, lanes that moved), lane
    # changes and parking cars, so that a car off the map does not drag its filter into a
    # mode that fits the map. The tail is what the Safety Pilot recording (trip 1158355)
    # shows against our map (tools/fit_road_tails.py).
    lateral_model: str = param(
        "gaussian", choices=("gaussian", "uniform"),
        doc="where a car is across its lane: lane keeping with a heavy tail (gaussian), or anywhere in it (uniform, the paper's)",
    )
    lane_keeping_sigma_m: float = param(
        0.3, lo=0.01, hi=5.0, doc="lateral_model = gaussian: 1-sigma of a car's lateral position about its lane's centre line (SDLP) [m]",
    )
    off_lane_weight: float = param(
        0.2, lo=0.0, hi=0.99, doc="lateral_model = gaussian: the share of positions off the mapped lane (the heavy tail)",
    )
    off_lane_sigma_m: float = param(
        7.75, lo=0.1, hi=100.0, doc="lateral_model = gaussian: 1-sigma of a position off the mapped lane [m]",
    )
    use_heading: bool = param(
        True, doc="a moving vehicle is only matched to a lane that points its way (velocity of its fix)"
    )
    heading_min_speed_mps: float = param(2.0, lo=0.0, hi=100.0, doc="below this speed the direction is not used")
    heading_tol_deg: float = param(90.0, lo=0.0, hi=180.0, doc="largest lane/velocity direction difference")


@dataclass(frozen=True)
class RecoveryConfig:
    """Recovery from a wrong or lost mode (``[estimation.recovery]``): particles redrawn
    every update, and bursts for a filter that lost its way."""

    # Recovery from a wrong or lost mode, as correct Monte Carlo moves (rbpf/recovery.py).
    # Particle filters lose the modes of a multimodal posterior through resampling (a car
    # standing still cannot tell its lane from the opposite one): a Metropolis-Hastings
    # move, which leaves the posterior invariant, lets the particles of filters of standing
    # cars cross between lane modes. A filter whose members stop fitting any lane gets a
    # burst of broad particles from a jump model, importance-weighted by the jump's prior
    # probability. (Before issue 24: 5 % of the particles redrawn every update with the
    # filter's mean weight and no importance correction, which widened every posterior and
    # put decentralized above raw on ring4.)
    fraction: float = param(
        1.0, lo=0.0, hi=1.0,
        doc="share of the particles of a filter of standing cars (direction unknown) that take a "
            "Metropolis-Hastings move every update (0: none)",
    )
    sigma_m: float = param(3.0, lo=0.0, hi=100.0, doc="position-domain step of the move's proposal, 1-sigma [m] (a lane width)")
    trigger: float = param(
        0.05, lo=1e-12, hi=1.0, doc="a filter whose likelihood per member stays below this is lost: a burst follows"
    )
    updates: int = param(2, lo=1, hi=10_000, doc="updates below the trigger before a burst")
    burst_fraction: float = param(0.25, lo=0.0, hi=1.0, doc="share of a lost filter's particles redrawn")
    burst_sigma_m: float = param(10.0, lo=0.0, hi=1000.0, doc="position-domain shift of a burst, 1-sigma [m]")
    burst_min_members: int = param(
        2, lo=1, hi=10_000,
        doc="only a filter of at least this many members bursts (one car alone that fits no lane is more likely "
            "off the map than the common errors jumped)",
    )
    jump_probability: float = param(
        1e-3, lo=1e-12, hi=0.5,
        doc="the jump model of a burst: the prior probability that the common errors jump at an update (a "
            "satellite anomaly); a burst's particles carry its importance weight",
    )


@dataclass(frozen=True)
class ComputeConfig:
    """How the filters are computed (``[estimation.compute]``): compiled loops, blocks, the
    precision of stored states. The answers do not depend on them beyond rounding."""

    # The lane scoring and the road measurement's arithmetic run in compiled loops (numba);
    # off, the numpy form runs instead: the reference the tests compare against, equal to
    # rounding (a run's numbers can then differ in the last digits, and a particle filter
    # can carry such a difference into a different resampling draw later in the run).
    compiled_kernels: bool = param(True, doc="road measurement in compiled loops (numba); false: the numpy reference")
    # An update's road measurement holds about 18 float64 per (filter, member, particle) at
    # once (positions, G C, measurement, conditioned states): 1.2 GB at penetration 1.0
    # (40,000 pairs x 200 particles). Above this many points the filters are measured and
    # conditioned in blocks (whole filters, neighbours together), which bounds that to
    # ~18 x 8 B x this (150 MB); each filter's answer is the same whatever the blocks
    # (rush hour at 1.0, 4 s: peak 2,483 MB in one block, 2,072 MB in blocks of 2^21).
    # The stored states (a member that misses an update keeps its state state_memory_s)
    # are about twice an update's pairs: 340 MB per bank at penetration 1.0 in float64.
    # float32 halves that; its rounding (6e-8 of the value: below 1 um for a fix error of
    # metres, 1e-6 of a log-likelihood) is far below anything the filters resolve
    # (docs/results.md, "Speed": the accuracy over seeds with and without).
    store_float32: bool = param(
        True, doc="keep the members' stored states (mu, log_z, kept between updates) in float32: half their "
                  "memory; false: float64 (the former numbers to the bit)",
    )
    # The lane-keeping mixture's terms (two densities, their log-sum, the moments) in
    # float32 without branches or C-library calls (estimation/float32_math.py), 8 points at
    # a time; about 1e-6 of each value from float64 (the lane query, the variance across the
    # lane and the shift stay float64). docs/results.md, "Speed": the per-point cost and the
    # accuracy over seeds with and without.
    road_float32: bool = param(
        True, doc="the road measurement's lane-keeping terms in float32, vectorised; false: float64 (the "
                  "reference kernel)",
    )
    # The filter mechanisms (centralized, decentralized, icl) are independent within a step
    # (each its own bank and generator), so at an update they run in threads side by side:
    # numpy and the compiled kernels release the GIL, and the single-threaded numpy parts of
    # one overlap the other's. Each mechanism's kernels then take its share of numba's
    # threads. The answers are the same to the bit (tests). Only updates of at most
    # update_block_points points per mechanism run so: two large ones at once would hold
    # two updates' arrays (penetration 1.0: peak 1.67 -> 2.57 GB, a few percent faster).
    mechanism_threads: int = param(
        0, lo=0, hi=64,
        doc="threads that step the filter mechanisms side by side at an update of at most update_block_points "
            "points per mechanism (0: one per core, at most one per mechanism; 1: one after the other)",
    )
    update_block_points: int = param(
        1 << 20, lo=1 << 10, hi=1 << 40,
        doc="the road measurement of an update runs in blocks of filters of at most about this many "
            "(member, particle) points (bounds its memory; the answers do not depend on it)",
    )


@dataclass(frozen=True)
class AdaptiveConfig:
    """Each filter's particle count adapted to its posterior (``[estimation.adaptive]``):
    KLD-sampling (Fox 2003) at each resampling, over bins of the position shift the
    particles give the filter's first member, in ``levels`` counts up to n_particles
    (:mod:`icl_sumo.estimation.rbpf.particle_count`). Off by default: docs/results.md,
    "Issue 26": its accuracy against fixed counts."""

    enabled: bool = param(False, doc="adapt each filter's particle count to its posterior at every resampling (KLD-sampling)")
    # Fox 2003 bounds the KL distance between the sample's histogram and the posterior's by
    # epsilon with probability 1 - delta (z_quantile = z_{1-delta}; 2.326: delta = 0.01).
    # Ours: a filter whose own position posterior fills 2 / 5 / 10 bins of 0.5 m gets
    # 22 / 45 / 73 particles with epsilon = 0.15 (then the next level up).
    epsilon: float = param(0.15, lo=1e-4, hi=10.0, doc="KLD-sampling's bound on the KL distance (Fox 2003's epsilon)")
    z_quantile: float = param(2.326, lo=0.0, hi=10.0, doc="the standard normal quantile z_(1-delta) of the bound (2.326: delta = 0.01)")
    bin_m: float = param(0.5, lo=1e-3, hi=100.0, doc="side of the bins of the first member's position shift [m]")
    levels: int = param(4, lo=1, hi=1000, doc="the counts a filter may hold: n_particles * (1..levels) / levels")


@dataclass(frozen=True)
class EstimationConfig:
    """Cooperative map matching: which mechanisms run and how their RBPFs are set up."""

    # the names (estimation/registry.py): centralized takes centralized.scope and icl takes
    # icl.rule; the suffixed names (icl:varmin) pin them, so several run side by side
    mechanisms: tuple[str, ...] = param(
        ["raw", "centralized", "decentralized", "icl"], choices=Choices(registry.mechanism_names),
        doc="localization mechanisms to run side by side",
    )
    n_particles: int = param(200, lo=2, hi=100_000, doc="particles per RBPF")
    # The prior of each satellite's common error. "budget" (the default): the receivers'
    # error budget for that satellite now (broadcast accuracy, the Klobuchar delay at its
    # elevation, a troposphere term; gnss.errors.common_sigma_m), which follows the time of
    # day, the elevation and gnss.common_scale: 2.9 m RMS per satellite at 07:30 local
    # time, 4.6 m at noon in this model; with it, the correlation time of that budget
    # (gnss.errors.common_tau_s: 1,800-2,900 s with the defaults) for the Gauss-Markov
    # prediction. What a receiver knows, not the simulation's draws. "fixed" (the paper's
    # form): prior_sigma_m and common_tau_s for every satellite.
    prior: str = param(
        "budget", choices=("budget", "fixed"),
        doc="prior of each satellite's common error: the receivers' error budget per satellite, or prior_sigma_m",
    )
    prior_sigma_m: float = param(
        5.0, lo=0.01, hi=100.0,
        doc="1-sigma prior of each satellite's common pseudo-range error [m] (prior = fixed, or no budget known)",
    )
    # The common errors' dynamics in the filters. "gauss_markov": the process the error
    # budget describes (each satellite's common error a first-order Gauss-Markov process
    # of the prior's 1-sigma and correlation time; gnss/errors.py builds the simulated ones
    # from such processes), so that where the roads say nothing a filter keeps its prior's
    # width. "random_walk" (the paper's model; the default before issue 24): C += w
    # sqrt(dt), w ~ N(0, random_walk_sigma_mps^2), which forgets the prior: on ring4
    # (seed 2, 60 s) decentralized went from 3.97 m to 1.40 m, below the raw 1.47 m, with
    # the Gauss-Markov prior and the budget together (issue 24's measurements).
    dynamics: str = param(
        "gauss_markov", choices=("gauss_markov", "random_walk"),
        doc="the common errors' prediction: the error budget's Gauss-Markov process, or the paper's random walk",
    )
    common_tau_s: float = param(
        1800.0, lo=1.0, hi=1e7,
        doc="correlation time of the common errors [s] for the Gauss-Markov prediction when the budget gives none "
            "(prior = fixed; the ionosphere residual's 30 min, gnss.iono_tau_s)",
    )
    # The physical drift of the common errors (the GNSS model's Gauss-Markov processes,
    # measured as the RMS of their 0.5 s increments over 600 s, seeds 1-2, 11:30 and 12:20
    # UTC): 0.06-0.13 m/sqrt(s) per satellite, RMS 0.08. The default sits just above it;
    # it was 0.3 (3-10 times the drift) with a pull back to the raw fix, which hid a
    # filter's divergence instead of preventing it (the road conditioning and the recovery
    # below now keep a filter honest without them).
    random_walk_sigma_mps: float = param(
        0.1,
        lo=0.0,
        hi=10.0,
        doc="dynamics = random_walk: sigma of the common errors' walk [m/sqrt(s)]: C += w*sqrt(dt) (physical drift 0.06-0.13)",
    )
    bias_tau_s: float = param(
        0.0, lo=0.0, hi=1e7,
        doc="dynamics = random_walk: 0 the plain walk (the paper); > 0 it also pulls C back to 0 (the raw fix) with this time constant [s]",
    )
    resample_ess_fraction: float = param(
        0.5, lo=0.0, hi=1.0, doc="resample (systematic) when ESS < this fraction of n_particles"
    )
    # Measured on receivers standing in Ann Arbor with the common errors off (30 receivers,
    # 1,500 s): with the default carrier smoothing (gnss.receiver.smoothing_s = 100) the fix
    # error's autocorrelation is 0.97 / 0.90 / 0.64 / 0.35 at 1 / 20 / 80 / 160 s, an AR(1)
    # of tau ~150 s; its error is 0.16 / 0.18 m RMS (x / y) while the EKF reports 0.10 /
    # 0.13 m (it takes the smoothed, correlated error for white noise): a variance about 2
    # times the reported one. Without smoothing (raw code): tau ~10 s (0.85 at 1 s, 0.26 at
    # 16 s) and a factor of about 3 (0.43 / 0.57 m against 0.26 / 0.33 m); set both then.
    fix_error_tau_s: float = param(
        150.0, lo=0.0, hi=1e6,
        doc="correlation time of a receiver's fix error (non-common part) [s]; its road-conditioned estimate decays with it",
    )
    # Measured again for issue 24 with the common errors off (gnss.common_scale = 0), where
    # a fix's error is its receiver's own: the median NEES of the fixes against their
    # reported covariance is 3.9 on rush hour at 0.1 (60 s, seed 1, moving receivers a few
    # minutes old) and 4.1 on crossroad4 (60 s, seed 2, standing), against 1.39 for an
    # honest one: the receivers' errors have 2.8-2.9 times the variance they report in
    # their first minutes (the carrier smoothing still converging), more than the 2 of
    # receivers standing for 25 minutes above. 3 covers both.
    fix_cov_scale: float = param(
        3.0, lo=0.0, hi=1e4,
        doc="the filters take a fix's error covariance as this times what its receiver reports (measured 2-2.9)",
    )
    rising_satellite_draw: str = param(
        "conditional", choices=("conditional", "prior"),
        doc="a satellite that rises: its column drawn given each particle's others and the residuals, or from the prior",
    )
    # Off by default: the pseudo-range residual sharpens the posterior of the bias
    # components outside the geometry's span faster than 200 particles can follow; the
    # weights collapse (ESS 2-11 of 200) and the cloud's mean then wanders in the directions
    # no road constrains (tools/study_diversity.py; rush hour 100 s: centralized 46.7 % vs
    # 34.5 %, decentralized 37.1 % vs 24.3 % RMSE reduction without / with it). With the
    # carrier-smoothed receivers its weights are decimetres while the residuals stay
    # correlated over minutes, which makes it sharper still (crossroad4 60 s, seed 3:
    # centralized 2.91 m with it against a raw 2.48 m).
    use_residual: bool = param(
        False, doc="fast filter: add the pseudo-range residual likelihood (bias outside the geometry's span)"
    )
    filter_kind: str = param("fast", choices=FILTER_KINDS, doc="fast (projection, batched) or exact (EKF per particle)")
    # The road likelihood is applied to fix errors that are correlated over seconds
    # (multipath, the receiver filter), so map matching every 0.1 s epoch over-counts the
    # same constraint and costs 5x more; every 5th epoch (2 Hz) gives the same accuracy on
    # crossroad4 (seeds 1, 3, 4: centralized 1.25/0.84/1.01 m vs 1.25/0.86/0.93 m at 10 Hz).
    # Between updates each estimate is the vehicle's current fix corrected by its filter's
    # last common-error estimate.
    update_every: int = param(5, lo=1, hi=10_000, doc="update the filters every this many GNSS epochs (5: 2 Hz)")
    road: RoadConfig = field(default_factory=RoadConfig)
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    compute: ComputeConfig = field(default_factory=ComputeConfig)
    adaptive: AdaptiveConfig = field(default_factory=AdaptiveConfig)

    def __post_init__(self) -> None:
        # a list from TOML or the caller becomes the tuple the frozen dataclass holds
        # (ranges and choices are checked by the scenario loader, from param())
        if isinstance(self.mechanisms, list):
            object.__setattr__(self, "mechanisms", tuple(self.mechanisms))
        for i, name in enumerate(self.mechanisms):
            if name in self.mechanisms[:i]:
                raise ConfigError(f"estimation.mechanisms = {list(self.mechanisms)!r} lists {name!r} twice; list each "
                                  f"mechanism once")
        if self.adaptive.enabled and not (self.road.enabled and self.road.conditioning):
            raise ConfigError("estimation.adaptive.enabled = true counts a filter's particles by the road-conditioned "
                              "update's shifts; fix: keep estimation.road.enabled and road.conditioning true, or set "
                              "adaptive.enabled = false")
        if self.adaptive.enabled and self.filter_kind == "exact":
            raise ConfigError("estimation.adaptive.enabled = true needs the fast filters (estimation.filter_kind = "
                              "'exact' holds a fixed count); fix: set filter_kind = 'fast' or adaptive.enabled = false")


def _check_own_particles(section: str, n: int) -> None:
    if n == 1:
        raise ConfigError(f"{section}.n_particles = 1: a particle filter needs at least 2 particles; fix: set 2 or "
                          f"more, or 0 for estimation.n_particles")


@dataclass(frozen=True)
class CentralizedConfig:
    """The ``centralized`` mechanism (``[centralized]``).

    ``all``: one RBPF over every connected vehicle with a fix, the paper's upper bound. Its
    collecting node is an ideal server that every vehicle's packet reaches (no loss on
    the way up), so packet loss does not change it. ``components``: one RBPF per
    connected component of the graph of delivered packets (vehicles that hear each
    other, directly or through others): what a cluster of vehicles could do among
    themselves; packet loss splits components.
    """

    scope: str = param("all", choices=registry.CENTRALIZED_SCOPES, doc="all: one filter over every vehicle; components: one per component")
    n_particles: int = param(
        0, lo=0, hi=100_000, doc="particles per centralized filter (0: estimation.n_particles)"
    )

    def __post_init__(self) -> None:
        _check_own_particles("centralized", self.n_particles)


@dataclass(frozen=True)
class IclConfig:
    """Interpenetrating Cooperative Localization (``[icl]``): fusion of neighbours' particles."""

    rule: str = param("varmin", choices=Choices(registry.rule_names), doc="fusion weight rule of the plain 'icl' mechanism")
    # ICL's filters draw on their neighbours' particles at every update, so each holds a
    # share of its neighbourhood's cloud; with 50 particles instead of 200 its RMSE moved by
    # +0.04-0.07 m at 10 % and at 100 % penetration (rush hour, seeds 1-3; docs/results.md,
    # "What speed costs in accuracy") while decentralized lost +0.16-0.23 m: a cheaper icl
    # for studies at high penetration. Among a handful of standing cars it is not free
    # (crossroad4, seeds 1-5: +0.24 m). The default keeps the paper's one count for all.
    n_particles: int = param(
        0, lo=0, hi=100_000, doc="particles per icl filter, also in its packets (0: estimation.n_particles)"
    )
    # a 200-particle set of 11 satellites is ~9.6 kB, six times an 802.11 frame's 1,500 B
    # (comms/packet.py); 0 keeps today's whole set, the measured cost of a cap: docs/design.md
    max_particle_bytes: int = param(
        0, lo=0, hi=10_000_000,
        doc="the most bytes of particles an icl packet carries: a larger set is sent as a systematic resample "
            "of itself to the count that fits, equally weighted (0: the whole set)",
    )
    alpha: float = param(0.5, lo=0.0, hi=1.0, doc="constant rule: the weight a vehicle keeps for its own particles")
    varmin_tie_m2: float = param(
        0.01, lo=0.0, hi=100.0, doc="varmin: pull toward the max-degree weights that keeps the solution unique [m^2]"
    )
    # neighbourhood by default: the consensus target drifts over minutes (lossy one-sided
    # links are not doubly stochastic; estimation/icl.py); measured on crossroad4, ring4,
    # the rush hour at 0.1 and 0.3 and the stationary networks (docs/results.md)
    varmin_target: str = param(
        "neighbourhood", choices=("consensus", "neighbourhood"),
        doc="varmin: the estimate each vehicle steers its fused one to: the network mean by average consensus, or "
            "the mean of its neighbourhood's estimates now",
    )
    varmin_form: str = param(
        "local", choices=("local", "network"),
        doc="varmin: each vehicle solves its own row (local) or one QP sees every vehicle (network; small studies)",
    )

    def __post_init__(self) -> None:
        _check_own_particles("icl", self.n_particles)


def check_distinct_mechanisms(mechanisms, centralized: CentralizedConfig, icl: IclConfig) -> None:
    """A :class:`ConfigError` if two of ``mechanisms`` run the same mechanism (``centralized``
    and ``centralized:all`` with ``centralized.scope = "all"``, ``icl`` and ``icl:varmin`` with
    ``icl.rule = "varmin"``): the same filter twice, under two names, in two sets of columns."""
    seen: dict[str, str] = {}
    for name in mechanisms:
        runs = registry.resolved_mechanism(name, centralized, icl)
        if runs in seen:  # two names of one mechanism (one name twice: EstimationConfig refuses it)
            first = seen[runs]
            plain = first if registry.takes_setting(first) else name
            why = f" ({plain!r} takes {registry.setting_of(plain, centralized, icl)})"
            raise ConfigError(f"estimation.mechanisms = {list(mechanisms)!r} runs {runs!r} twice, as {first!r} and "
                              f"{name!r}{why}; list each mechanism once")
        seen[runs] = name
