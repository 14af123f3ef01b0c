"""Per-epoch GNSS simulation: satellites, common and non-common errors, pseudo-ranges.

``GnssSimulator.epoch(t_s, vehicle_ids, x_m, y_m)`` returns the pseudo-ranges of every
vehicle to every satellite above the elevation mask at the city reference point::

    pr[i, s] = || r_i - sat_s || + b_i + C_s (+ g_s . (p_i - p_ref)) + n[i, s]

with the broadcast satellite clock correction already applied (so the remaining common
error ``C_s`` is the modelled residual), ``r_i`` the vehicle on the ground at the frame's
ground height, ``sat_s`` at transmission time in the ECEF frame of reception (travel
time computed for the reference point, see :mod:`icl_sumo.gnss.ephemeris`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..network.geo import GeoFrame, elevation_azimuth
from ..settings import data_file
from .config import GnssConfig
from .ephemeris import Ephemeris
from .errors import CommonErrorModel, NonCommonErrorModel, common_sigma_m, common_tau_s
from .observation import GnssObservation
from .receiver import ReceiverBank, ReceiverFix
from .time import utc_to_gps_s

ANN_ARBOR_LON_DEG, ANN_ARBOR_LAT_DEG = -83.7430, 42.2808


@dataclass(frozen=True)
class GnssTruth:
    """What only the simulation knows of one epoch (``V`` vehicles, ``S`` satellites).

    ``el_deg[S]``, ``az_deg[S]`` at the city reference point; ``common_m[S]`` common error
    at the reference point; ``common_vs_m[V,S]`` the common error each vehicle sees (=
    ``common_m`` without a spatial gradient); ``noncommon_m[V,S]``; ``clock_m[V]`` true
    receiver clock bias; ``truth_xy_m[V,2]`` true positions.
    """

    el_deg: np.ndarray
    az_deg: np.ndarray
    common_m: np.ndarray
    common_vs_m: np.ndarray
    noncommon_m: np.ndarray
    clock_m: np.ndarray
    truth_xy_m: np.ndarray


@dataclass(frozen=True)
class GnssEpoch:
    """One simulated epoch: what the receivers observe, and the truth behind it.

    ``observed`` (:class:`GnssObservation`) is all a vehicle, and so every estimator,
    may use; ``truth`` (:class:`GnssTruth`) is for the recorder and the tests.
    """

    observed: GnssObservation
    truth: GnssTruth


class GnssSimulator:
    """Pseudo-ranges for moving vehicles on real GPS orbits, with seeded error processes.

    Parameters
    ----------
    cfg: settings; frame: the network's GeoFrame; seed_seq: spawns the common error
    model's generator and the non-common model's hash key (no global RNG).
    ref_xy_m: city reference point (network x/y) for satellite visibility, travel time,
    Klobuchar and the gradient origin; None = downtown Ann Arbor (42.2808 N, 83.7430 W)
    in this frame. Callers with another network should pass its centre.
    ephemeris: an already loaded :class:`Ephemeris` (default: ``cfg.ephemeris_file``).
    """

    def __init__(
        self,
        cfg: GnssConfig,
        frame: GeoFrame,
        seed_seq: np.random.SeedSequence,
        *,
        ref_xy_m=None,
        ephemeris: Ephemeris | None = None,
    ):
        self.cfg = cfg
        self.frame = frame
        self.eph = ephemeris if ephemeris is not None else Ephemeris.from_rinex(data_file(cfg.ephemeris_file, "gnss.ephemeris_file"))
        self.t0_gps_s = utc_to_gps_s(cfg.start_utc)
        self.eph.select(self.t0_gps_s)  # fail early (DataError) if the start is not covered
        seq_c, seq_n = seed_seq.spawn(2)
        self.common = CommonErrorModel(cfg, np.random.default_rng(seq_c))
        self.noncommon = NonCommonErrorModel(cfg, int(seq_n.generate_state(1, np.uint64)[0]))
        if ref_xy_m is None:
            ref_xy_m = np.array(frame.lonlat_to_xy(ANN_ARBOR_LON_DEG, ANN_ARBOR_LAT_DEG), float)
        self.ref_xy_m = np.asarray(ref_xy_m, float).reshape(2)
        self.ref_lon_deg, self.ref_lat_deg = (float(v) for v in frame.xy_to_lonlat(*self.ref_xy_m))
        self.ref_ecef_m = frame.lonlat_to_ecef(self.ref_lon_deg, self.ref_lat_deg)

    def satellites(self, t_s: float):
        """Visible satellites at simulated time ``t_s``: ``(t_gps, SatStates, el, az)``."""
        t_gps = self.t0_gps_s + float(t_s)
        st = self.eph.sat_states(t_gps, rx_ecef_m=self.ref_ecef_m)
        el, az = elevation_azimuth(self.ref_ecef_m[None], st.ecef_m)
        vis = el[0] >= self.cfg.elevation_mask_deg
        return t_gps, st, el[0, vis], az[0, vis], vis

    def epoch(self, t_s: float, vehicle_ids, x_m, y_m) -> GnssEpoch:
        """Pseudo-ranges of vehicles ``vehicle_ids[V]`` at true network ``x_m[V]``, ``y_m[V]``.

        Returns the observation (for the receivers and estimators) and the truth behind it.
        """
        t_gps, st, el, az, vis = self.satellites(t_s)
        prn = st.prn[vis]
        sat = st.ecef_m[vis]
        x = np.asarray(x_m, float).reshape(-1)
        y = np.asarray(y_m, float).reshape(-1)
        common = self.common.step(
            t_s, prn, el, az, t_gps, self.ref_lat_deg, self.ref_lon_deg, self.eph.klobuchar_alpha, self.eph.klobuchar_beta
        )
        noncommon, clock, sigma = self.noncommon.step(t_s, vehicle_ids, prn, el, self.common.components_m.get("iono_divergence"))
        r = self.frame.xy_to_ecef(x, y)  # [V,3] at ground height
        rho = np.linalg.norm(sat[None] - r[:, None], axis=-1) if x.size else np.zeros((0, prn.size))
        dxy = np.stack([x, y], axis=-1) - self.ref_xy_m
        common_vs = common[None, :] + dxy @ self.common.gradient_m_per_m.T
        pr = rho + clock[:, None] + common_vs + noncommon
        valid = np.ones(pr.shape, bool)
        klob = self.common.components_m.get("klobuchar", np.zeros(prn.size))
        budget, budget_tau = common_sigma_m(self.cfg, el, klob), common_tau_s(self.cfg, el, klob)
        observed = GnssObservation(float(t_s), t_gps, prn, sat, pr, valid, sigma, budget, budget_tau)
        truth = GnssTruth(el, az, common, common_vs, noncommon, clock, np.stack([x, y], axis=-1))
        return GnssEpoch(observed, truth)

    def receiver_bank(self, motion=None) -> ReceiverBank:
        """A :class:`ReceiverBank` configured from ``cfg`` (each vehicle's own fix); ``motion``:
        its EKF's motion model (default: constant velocity from ``cfg.receiver``)."""
        return ReceiverBank(self.frame, self.cfg.receiver, motion)


def raw_fixes(bank: ReceiverBank, obs: GnssObservation, vehicle_ids) -> ReceiverFix:
    """Each vehicle's own receiver fix for one epoch (the "raw GNSS" baseline)."""
    return bank.step(obs.t_s, vehicle_ids, obs.pr_m, obs.sat_ecef_m, obs.valid, obs.sigma_m, prn=obs.prn)
