"""What a receiver observes in one epoch: the information barrier of the estimators.

Estimators get a :class:`GnssObservation` (and the vehicles' own fixes, and the packets
the channel delivered), never the simulation's truth
(:class:`icl_sumo.gnss.simulator.GnssTruth`), so that no estimator can use the truth even
by mistake.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GnssObservation:
    """One epoch's measurements of ``V`` receivers to ``S`` satellites.

    ``t_s`` simulated time, ``t_gps_s`` GPS time [s]; ``prn[S]``; ``sat_ecef_m[S,3]``
    satellite positions from the broadcast ephemeris (ECEF at reception); ``pr_m[V,S]``
    pseudo-ranges, satellite clock corrected [m]; ``valid[V,S]`` tracked; ``sigma_m[V,S]``
    the non-common 1-sigma a receiver assumes for its weights [m]; ``common_sigma_m[S]``
    (optional) the 1-sigma of each satellite's common error in the receivers' error budget
    (:func:`icl_sumo.gnss.errors.common_sigma_m`: broadcast accuracy, Klobuchar, troposphere)
    [m], None when unknown; ``common_tau_s[S]`` (optional) the correlation time of each
    satellite's common error in that budget (:func:`icl_sumo.gnss.errors.common_tau_s`) [s].
    """

    t_s: float
    t_gps_s: float
    prn: np.ndarray
    sat_ecef_m: np.ndarray
    pr_m: np.ndarray
    valid: np.ndarray
    sigma_m: np.ndarray
    common_sigma_m: np.ndarray | None = None
    common_tau_s: np.ndarray | None = None

    @property
    def n_vehicles(self) -> int:
        return int(np.asarray(self.pr_m).shape[0])

    def take(self, idx: np.ndarray) -> "GnssObservation":
        """The observations of vehicles ``idx`` (same satellites)."""
        i = np.asarray(idx, int)
        return GnssObservation(self.t_s, self.t_gps_s, self.prn, self.sat_ecef_m,
                               np.asarray(self.pr_m)[i], np.asarray(self.valid)[i], np.asarray(self.sigma_m)[i],
                               self.common_sigma_m, self.common_tau_s)
