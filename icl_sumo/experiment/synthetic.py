"""Synthetic GNSS scenarios on a real (netgenerate) grid, for tests, benchmarks and studies.

A 4 x 4 grid of 200 m blocks placed at Ann Arbor (``GeoFrame.ann_arbor()``), satellites on
straight lines at about 20,200 km altitude around the sky, vehicles driving along lane
centre lines, pseudo-ranges = geometric range + receiver clock + common bias + white
noise, and each vehicle's own EKF fix from :class:`ReceiverBank`. No SUMO simulation and
no shared data: the estimators are fed directly (:func:`estimator_input`), so a filter can
be tested or measured in seconds. Used by the tests under ``tests/estimation/``,
``tools/bench_rbpf.py``, ``tools/study_diversity.py`` and ``tools/study_lockin.py``
(``from icl_sumo.experiment.synthetic import ...``). :func:`build_grid_net` runs SUMO's
``netgenerate`` when called, never at import.
"""

from __future__ import annotations

import os
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from icl_sumo.comms.channel import DsrcChannel, Links
from icl_sumo.comms.config import DsrcConfig
from icl_sumo.estimation.inputs import EstimatorInput
from icl_sumo.gnss.config import ReceiverConfig
from icl_sumo.gnss.observation import GnssObservation
from icl_sumo.gnss.receiver import ReceiverBank
from icl_sumo.network.geo import GeoFrame
from icl_sumo.network.lanes import LaneMap

__all__ = ["GRID_LENGTH_M", "GRID_NUMBER", "RECEIVER_MODEL", "Scenario", "bias_for_shift", "build_grid_net",
           "estimation_config", "estimator_input",
           "links_among", "lossless", "make_scenario", "observation", "receiver_fixes", "road_lanes", "satellites",
           "standing_crossroad"]

GRID_NUMBER = 4
GRID_LENGTH_M = 200.0

#: The filters' model of these receivers (white 1 m code noise through each vehicle's EKF):
#: measured on 8 standing cars over 300 s, their fix error decorrelates within a second
#: (autocorrelation 0.27 at 0.5 s, 0.0 at 1 s) and is 0.33 / 0.35 m RMS against the 0.38 /
#: 0.40 m their EKFs report. The defaults of EstimationConfig describe the carrier-smoothed
#: receivers of a run instead (tau ~150 s, a variance twice the reported one).
RECEIVER_MODEL = dict(fix_error_tau_s=0.4, fix_cov_scale=1.0)


def estimation_config(**kw):
    """An :class:`EstimationConfig` for these synthetic receivers (:data:`RECEIVER_MODEL`)."""
    from icl_sumo.estimation.config import EstimationConfig

    return EstimationConfig(**{**RECEIVER_MODEL, **kw})


def build_grid_net(folder: Path, number: int = GRID_NUMBER, length_m: float = GRID_LENGTH_M) -> Path:
    """A netgenerate grid (``number`` x ``number`` junctions, ``length_m`` blocks)."""
    import sumo

    out = Path(folder) / f"grid{number}x{int(length_m)}.net.xml"
    if not out.is_file():
        exe = os.path.join(sumo.SUMO_HOME, "bin", "netgenerate")
        subprocess.run(
            [exe, "--grid", "--grid.number", str(number), "--grid.length", str(length_m), "-o", str(out)],
            check=True,
            capture_output=True,
        )
    return out


def satellites(frame: GeoFrame, n_sats: int = 8, seed: int = 7, centre_xy=(300.0, 300.0)):
    """Satellite ECEF start points ``[S, 3]`` and velocities ``[S, 3]`` (m/s), straight lines.

    Azimuths spread around the sky, elevations 15..80 deg, slant range such that the
    altitude is about 20,200 km; velocity 3.9 km/s perpendicular to the line of sight.
    """
    rng = np.random.default_rng(seed)
    lon, lat = frame.xy_to_lonlat(*centre_xy)
    az = np.radians(np.sort((np.arange(n_sats) * 360.0 / n_sats + rng.uniform(0, 30, n_sats)) % 360))
    el = np.radians(rng.uniform(15.0, 80.0, n_sats))
    el[0] = np.radians(80.0)
    re, alt = 6_371_000.0, 20_200_000.0
    # slant range to a point at altitude alt seen at elevation el
    rng_m = -re * np.sin(el) + np.sqrt((re * np.sin(el)) ** 2 + alt**2 + 2 * re * alt)
    los = np.stack([np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el)], axis=-1)
    pos = frame.enu_to_ecef(los * rng_m[:, None], float(lon), float(lat))
    rot = frame.enu_rotation(float(lon), float(lat))
    los_ecef = los @ rot
    perp = np.cross(los_ecef, rng.standard_normal((n_sats, 3)))
    perp /= np.linalg.norm(perp, axis=1, keepdims=True)
    return pos, 3900.0 * perp


def bias_for_shift(frame: GeoFrame, sat_ecef_m, shift_xy_m, *, extra_sigma_m: float = 1.0, seed: int = 0, centre_xy=(300.0, 300.0)):
    """A common pseudo-range bias ``[S]`` that moves a fix near ``centre_xy`` by ``shift_xy_m``.

    ``c = H_xy @ shift + clock-like constant + N(0, extra_sigma^2)`` with ``H_xy`` the
    range Jacobian (``-u . dr/dx, -u . dr/dy``): the WLS map sends ``H @ d`` to ``d``.
    """
    rng = np.random.default_rng(seed)
    r = frame.xy_to_ecef(*centre_xy)
    basis = frame.xy_basis_ecef(*centre_xy)  # [3, 2]
    d = np.asarray(sat_ecef_m, float) - r
    u = d / np.linalg.norm(d, axis=1, keepdims=True)
    hxy = -u @ basis  # [S, 2]
    s = len(d)
    return hxy @ np.asarray(shift_xy_m, float) + 3.0 + extra_sigma_m * rng.standard_normal(s)


def road_lanes(lane_map: LaneMap, direction: str) -> np.ndarray:
    """Non-internal straight lanes, ``direction`` 'ew' (heading 90/270) or 'ns' (0/180)."""
    first = np.r_[0, np.flatnonzero(np.diff(lane_map.seg_lane)) + 1]
    head = lane_map.seg_heading_deg[first]
    lanes = lane_map.seg_lane[first]
    ok = ~lane_map.internal[lanes] & (lane_map.length_m[lanes] > 150.0)
    ew = (np.abs(head - 90) < 1) | (np.abs(head - 270) < 1)
    ns = (np.abs(head) < 1) | (np.abs(head - 180) < 1) | (np.abs(head - 360) < 1)
    return np.sort(lanes[ok & (ew if direction == "ew" else ns)])


@dataclass
class Scenario:
    """Truth and measurements: ``T`` epochs, ``V`` vehicles, ``S`` satellites."""

    frame: GeoFrame
    t_s: np.ndarray  # [T]
    ids: list  # [V]
    prn: np.ndarray  # [S]
    truth_xy_m: np.ndarray  # [T, V, 2]
    sat_ecef_m: np.ndarray  # [T, S, 3]
    pr_m: np.ndarray  # [T, V, S]
    sigma_m: np.ndarray  # [V, S]
    bias_m: np.ndarray  # [S] the common error


def make_scenario(
    lane_map: LaneMap,
    lanes: np.ndarray,
    *,
    speeds_mps=None,
    n_epochs: int = 200,
    dt_s: float = 0.1,
    bias_m=None,
    shift_xy_m=(4.0, -3.0),
    noise_sigma_m: float = 1.0,
    n_sats: int = 8,
    seed: int = 1,
    noise_tau_s: float = 0.0,
    lateral_offset_m=None,
) -> Scenario:
    """Vehicles on ``lanes`` (one each, lane index into ``lane_map``) driving along them.

    ``noise_tau_s`` > 0 makes the receivers' own errors correlated in time (an AR(1) per
    vehicle and satellite, like multipath); 0: white. ``lateral_offset_m[T, V]`` (or
    ``[T, 1]``): the truth that far to the left of its lane's centre line at each epoch (a
    car that leaves its lane or the map: a parking lot, a road the map does not have).
    """
    rng = np.random.default_rng(seed)
    frame = GeoFrame.ann_arbor()
    v = len(lanes)
    speeds = np.full(v, 5.0) if speeds_mps is None else np.asarray(speeds_mps, float)
    first = np.r_[0, np.flatnonzero(np.diff(lane_map.seg_lane)) + 1]
    seg = first[np.searchsorted(lane_map.seg_lane[first], lanes)]
    a, b = lane_map.seg_a_m[seg], lane_map.seg_b_m[seg]
    length = np.linalg.norm(b - a, axis=1)
    u = (b - a) / length[:, None]
    travel = speeds * dt_s * (n_epochs - 1)
    s0 = rng.uniform(5.0, np.maximum(length - travel - 5.0, 6.0))
    t = np.arange(n_epochs) * dt_s
    s = s0[None, :] + speeds[None, :] * t[:, None]
    truth = a[None] + s[..., None] * u[None]
    if lateral_offset_m is not None:  # to the left of the direction of travel
        left = np.stack([-u[:, 1], u[:, 0]], axis=-1)  # [V, 2]
        truth = truth + np.broadcast_to(np.asarray(lateral_offset_m, float), (n_epochs, v))[..., None] * left[None]
    sat0, vel = satellites(frame, n_sats, seed=seed + 100)
    sat = sat0[None] + t[:, None, None] * vel[None]
    if bias_m is None:  # a raw error of 5 m
        bias = bias_for_shift(frame, sat0, shift_xy_m, extra_sigma_m=1.0, seed=seed)
    else:
        bias = np.asarray(bias_m, float)
    ecef = frame.xy_to_ecef(truth[..., 0], truth[..., 1])  # [T, V, 3]
    rho = np.linalg.norm(sat[:, None, :, :] - ecef[:, :, None, :], axis=-1)
    clock = rng.uniform(-3e4, 3e4, v)[None, :] + rng.normal(0, 2.0, v)[None, :] * t[:, None]
    sigma = np.full((v, n_sats), noise_sigma_m)
    noise = noise_sigma_m * rng.standard_normal(rho.shape)
    if noise_tau_s > 0:  # correlated (multipath-like) errors: an AR(1) of this time constant
        phi = np.exp(-dt_s / noise_tau_s)
        for k in range(1, n_epochs):
            noise[k] = phi * noise[k - 1] + np.sqrt(1.0 - phi * phi) * noise[k]
    pr = rho + clock[..., None] + bias[None, None, :] + noise
    ids = [f"veh{i}" for i in range(v)]
    return Scenario(frame, t, ids, np.arange(1, n_sats + 1) * 3, truth, sat, pr, sigma, bias)


def receiver_fixes(sc: Scenario, cfg: ReceiverConfig | None = None) -> list:
    """Each epoch's :class:`ReceiverFix` of all vehicles (their own EKFs)."""
    bank = ReceiverBank(sc.frame, cfg)
    return [bank.step(float(sc.t_s[k]), sc.ids, sc.pr_m[k], sc.sat_ecef_m[k], sigma_m=sc.sigma_m, prn=sc.prn)
            for k in range(len(sc.t_s))]


def observation(sc: Scenario, k: int, keep=None) -> GnssObservation:
    """Epoch ``k``'s :class:`GnssObservation` of the vehicles ``keep`` (default all)."""
    idx = np.arange(len(sc.ids)) if keep is None else np.asarray(keep, int)
    pr = sc.pr_m[k][idx]
    return GnssObservation(float(sc.t_s[k]), float(sc.t_s[k]), sc.prn, sc.sat_ecef_m[k], pr,
                           np.ones(pr.shape, bool), sc.sigma_m[idx])


def estimator_input(sc: Scenario, fix, k: int, channel=None, keep=None, update: bool = True) -> EstimatorInput:
    """Epoch ``k`` as the estimators see it: observations, the fixes ``fix`` (of the vehicles
    ``keep``, in that order) and the links of the packets ``channel`` (a
    :class:`~icl_sumo.comms.channel.DsrcChannel`) delivers on the true positions, ranked by
    the fixes (none if ``channel`` is None or ``update`` is false)."""
    idx = np.arange(len(sc.ids)) if keep is None else np.asarray(keep, int)
    ids = [sc.ids[i] for i in idx]
    if channel is not None and update:
        sent = np.isfinite(np.asarray(fix.xy_m, float)).all(axis=1)
        delivery = channel.deliver(float(sc.t_s[k]), ids, sc.truth_xy_m[k][idx], sent)
        links = delivery.links(fix.xy_m, channel.config.max_neighbours)
    else:
        links = Links.empty(len(idx))
    return EstimatorInput(float(sc.t_s[k]), ids, observation(sc, k, idx), fix, links)


def lossless(range_m: float = 150.0, max_neighbours: int = 30, key: int = 0) -> DsrcChannel:
    """A channel on which every packet within ``range_m`` arrives."""
    return DsrcChannel(DsrcConfig(loss=False, max_range_m=range_m, max_neighbours=max_neighbours), key)


def links_among(xy_m, channel: DsrcChannel, t_s: float = 0.0) -> Links:
    """The links ``channel`` gives vehicles standing at ``xy_m[V, 2]`` (fix = truth)."""
    xy = np.asarray(xy_m, float)
    ids = [f"v{i}" for i in range(len(xy))]
    return channel.deliver(t_s, ids, xy, np.isfinite(xy).all(axis=1)).links(xy, channel.config.max_neighbours)


def standing_crossroad(lane_map: LaneMap, seed: int, n_epochs: int = 1200) -> Scenario:
    """Four cars standing on crossing roads of the grid (two east-west, two north-south),
    common errors N(0, 4 m) per satellite, 1 m noise: the lane-level ambiguity of issue 9."""
    ew, ns = road_lanes(lane_map, "ew"), road_lanes(lane_map, "ns")
    bias = 4.0 * np.random.default_rng([seed, 12345]).standard_normal(8)
    return make_scenario(lane_map, np.r_[ew[[0, 5]], ns[[1, 6]]], speeds_mps=np.zeros(4), n_epochs=n_epochs,
                         bias_m=bias, noise_sigma_m=1.0, seed=seed)


#: The receiver tests' sky: eight satellites (elevations and azimuths [deg]) seen from a
#: point of the network (``SKY_XY_M``, network metres).
SKY_EL_DEG = (70, 45, 30, 20, 15, 35, 55, 12)
SKY_AZ_DEG = (0, 60, 130, 200, 260, 310, 170, 90)
SKY_XY_M = (5000.0, 4000.0)


def sky_satellites(frame: GeoFrame, el_deg=SKY_EL_DEG, az_deg=SKY_AZ_DEG, xy_m=SKY_XY_M) -> np.ndarray:
    """ECEF positions [S, 3] (m) of the receiver tests' sky (or of satellites at ``el_deg``,
    ``az_deg``) seen from ``xy_m`` (:func:`satellites_at`)."""
    return satellites_at(el_deg, az_deg, frame, np.asarray(xy_m, float))


def satellites_at(el_deg, az_deg, frame: GeoFrame, xy_m, range_m: float = 2.2e7) -> np.ndarray:
    """ECEF positions [S, 3] (m) of satellites at elevations ``el_deg`` [S] and azimuths
    ``az_deg`` [S] seen from the network point ``xy_m`` [2], ``range_m`` away: a synthetic
    sky for the receiver's maths."""
    el, az = np.radians(el_deg), np.radians(az_deg)
    enu = np.stack([np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el)], axis=-1) * range_m
    lon, lat = frame.xy_to_lonlat(xy_m[0], xy_m[1])
    return frame.enu_to_ecef(enu, float(lon), float(lat))


def true_pseudoranges(xy_m, clock_m, sats_ecef_m, frame: GeoFrame) -> np.ndarray:
    """Error-free pseudo-ranges [V, S] (m) of receivers at ``xy_m`` [V, 2] with clock
    biases ``clock_m`` [V] to satellites at ``sats_ecef_m`` [S, 3]."""
    r = frame.xy_to_ecef(xy_m[:, 0], xy_m[:, 1])
    return np.linalg.norm(sats_ecef_m[None] - r[:, None], axis=-1) + clock_m[:, None]


def small_bank_state(n_filters: int = 3, p: int = 8, prn=(3, 7, 11), seed: int = 0):
    """A fast-filter ``BankState`` of ``n_filters`` filters ``f0, f1, ...`` of ``p``
    particles over satellites ``prn`` (5 m prior), and the generator that drew it: the
    stages' tests start from it."""
    from icl_sumo.estimation.rbpf import BankState

    st = BankState(p, 5.0)
    rng = np.random.default_rng(seed)
    st.set_satellites(list(prn), None, rng)
    st.set_filters([f"f{i}" for i in range(n_filters)], None, rng)
    return st, rng


def small_pair_states(keys, p: int, t_s: float = 0.0, seed: int = 0):
    """``PairStates`` of members ``keys`` with ``p`` particles: seeded normal ``mu`` and
    ``log_z``, unit covariances, none standing, all last updated at ``t_s`` (the stages'
    tests of the stored pairs)."""
    from icl_sumo.estimation.rbpf import PairStates

    rng = np.random.default_rng(seed)
    k = len(keys)
    return PairStates(np.asarray(keys, np.uint64), rng.normal(size=(k, p, 2)), np.tile(np.eye(2), (k, 1, 1)),
                      rng.normal(size=(k, p)), np.zeros(k, bool), np.full(k, t_s), np.zeros(k, np.uint64))


def small_fix_input(v: int = 3, s: int = 3, seed: int = 1, keys=None, vel=None):
    """A ``FixInput`` of ``v`` vehicles over satellites 1..``s``: fixes spread 50 m, unit
    covariances, random ``G`` [V, 2, S] (seeded)."""
    from icl_sumo.estimation.rbpf import FixInput

    rng = np.random.default_rng(seed)
    g = rng.normal(0.0, 1.0, (v, 2, s))
    return FixInput(np.arange(1, s + 1), rng.normal(0.0, 50.0, (v, 2)), np.tile(np.eye(2), (v, 1, 1)), g,
                    vel_mps=vel, vehicle_key=keys)

