"""Each vehicle's own receiver: the "raw GNSS" fix, one filter per vehicle id.

:class:`ReceiverBank` keeps the paper's 6-state EKF (or epoch-wise WLS) of every vehicle
present, starting a vehicle from its WLS fix when it appears (or after a gap) and
forgetting vehicles that leave. The maths (geometry, WLS, DOP, the EKF steps, the
bias-to-position map) is in :mod:`icl_sumo.gnss.solution`, shared with the estimators;
the settings are :class:`icl_sumo.gnss.config.ReceiverConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..network.geo import GeoFrame
from .config import ReceiverConfig
from .errors import MAX_PRN
from .motion import ConstantVelocity
from .solution import (
    IB,
    IVX,
    IVY,
    IX,
    IY,
    receiver_geometry,
    broadcast_satellites,
    valid_mask,
    bias_to_state_map,
    bias_to_xy_map,
    dops,
    kf_init_from_fix,
    kf_predict,
    kf_update,
    wls_fix,
)


@dataclass(frozen=True)
class ReceiverFix:
    """Per-epoch fixes of ``V`` vehicles (order of the ``vehicle_ids`` passed in).

    ``xy_m[V,2]``, ``cov_xy_m2[V,2,2]``, ``clock_m[V]``, ``n_sats[V]``, ``hdop[V]``,
    ``bias_to_xy[V,2,S]``: how a constant pseudo-range bias on each satellite moves the xy
    fix. For WLS the WLS map at the fix's position; for the EKF, when the satellites'
    PRNs are given, the filter's own sensitivity to each satellite's bias, carried from
    epoch to epoch (``M <- (I - K H) A M + K``): a satellite just taken in moves the fix
    only as far as the filter has taken it in, and the map settles to the WLS one (the
    filter's response to a constant offset) within a few seconds. Without the PRNs, the
    WLS map (the steady state). ``vel_mps[V,2]`` (EKF; NaN for WLS).
    """

    xy_m: np.ndarray
    cov_xy_m2: np.ndarray
    clock_m: np.ndarray
    n_sats: np.ndarray
    hdop: np.ndarray
    bias_to_xy: np.ndarray
    vel_mps: np.ndarray


class ReceiverBank:
    """One receiver filter per vehicle id: initialises, updates and forgets vehicles.

    ``motion``: the EKF's motion model (default :class:`ConstantVelocity` from ``cfg``).

    ``step`` takes the vehicles present this epoch; a new id (or one unseen for more
    than ``max_gap_s``) starts from its WLS fix; ids not passed are dropped.
    """

    def __init__(self, frame: GeoFrame, cfg: ReceiverConfig | None = None, motion=None):
        self.frame = frame
        self.cfg = cfg or ReceiverConfig()
        if self.cfg.kind not in ("ekf", "wls"):
            raise ConfigError(f"gnss receiver kind {self.cfg.kind!r} is unknown (use 'ekf' or 'wls')")
        self.motion = motion if motion is not None else ConstantVelocity.from_config(self.cfg)
        self._index: dict = {}
        self._mean = np.zeros((0, 6))
        self._cov = np.zeros((0, 6, 6))
        self._t = np.zeros(0)
        self._sens = np.zeros((0, 6, MAX_PRN + 1))  # EKF: d(state)/d(bias of each PRN's pseudo-range)

    def __len__(self) -> int:
        return len(self._index)

    def step(self, t_s: float, vehicle_ids, pr_m, sat_ecef_m, valid=None, sigma_m=None, prn=None) -> ReceiverFix:
        """Fixes for ``vehicle_ids[V]`` from ``pr_m[V,S]`` at time ``t_s`` (s).

        ``sat_ecef_m[S,3]`` (or ``[V,S,3]``), ``valid[V,S]``, ``sigma_m[V,S]``
        (None = 1 m), ``prn[S]`` the satellites (for the EKF's bias sensitivity, see
        :class:`ReceiverFix`; None: the steady-state map).
        """
        ids = list(vehicle_ids)
        pr = np.atleast_2d(np.asarray(pr_m, float)).reshape(len(ids), -1)
        v, s = pr.shape
        sig = np.broadcast_to(np.asarray(1.0 if sigma_m is None else sigma_m, float), (v, s))
        ok = valid_mask(pr, valid)
        prev = np.array([self._index.get(i, -1) for i in ids], dtype=np.int64)
        have = prev >= 0
        if np.any(have):
            stale = t_s - self._t[prev[have]] > self.cfg.max_gap_s
            idx = np.flatnonzero(have)
            have[idx[stale]] = False
        x0 = np.zeros((v, 2))
        if np.any(have):
            x0[have] = self._mean[prev[have]][:, [IX, IY]]
        n_prev = np.asarray(ok.sum(axis=1))

        if self.cfg.kind == "wls" or not np.all(have):
            sel = slice(None) if self.cfg.kind == "wls" else ~have
            sat_sel = sat_ecef_m if np.ndim(sat_ecef_m) == 2 else np.asarray(sat_ecef_m)[sel]
            fix = wls_fix(pr[sel], sat_sel, self.frame, sigma_m=sig[sel], x0_xy_m=x0[sel], valid=ok[sel])
        if self.cfg.kind == "wls":
            mean = np.zeros((v, 6))
            mean[:, IX], mean[:, IY], mean[:, IB] = fix.xy_m[:, 0], fix.xy_m[:, 1], fix.clock_m
            cov = np.zeros((v, 6, 6))
            cov[:, :2, :2] = fix.cov_xy_m2  # only the xy block is reported
            cov_xy = fix.cov_xy_m2
            vel = np.full((v, 2), np.nan)
            good = np.isfinite(fix.xy_m[:, 0])
        else:
            mean = np.empty((v, 6))
            cov = np.empty((v, 6, 6))
            sens = np.zeros((v, 6, MAX_PRN + 1))
            cols = None if prn is None else np.asarray(prn, np.int64)
            if np.any(have):
                dt = t_s - self._t[prev[have]]
                mean[have], cov[have] = kf_predict(self._mean[prev[have]], self._cov[prev[have]], dt, self.motion)
                if cols is not None:
                    sens[have] = self.motion.transition(dt) @ self._sens[prev[have]]
            if not np.all(have):
                m0, c0 = kf_init_from_fix(
                    fix, vel_sigma_mps=self.cfg.init_vel_sigma_mps, drift_sigma_mps=self.cfg.init_drift_sigma_mps
                )
                mean[~have], cov[~have] = m0, c0
                if cols is not None:  # a new filter starts from the WLS fix: its map
                    sat_n = sat_ecef_m if np.ndim(sat_ecef_m) == 2 else np.asarray(sat_ecef_m)[~have]
                    xy0 = np.nan_to_num(m0[:, [IX, IY]])
                    _r, _u, h0, _b, _lo, _la, _ = receiver_geometry(
                        self.frame, xy0[:, 0], xy0[:, 1], np.full(len(xy0), self.frame.ground_height_m),
                        broadcast_satellites(sat_n, len(xy0)))
                    m_map = np.nan_to_num(bias_to_state_map(h0, sig[~have], ok[~have]))  # [n, 3, S]
                    new_rows = np.flatnonzero(~have)
                    for r_i, st_i in enumerate((IX, IY, IB)):
                        sens[new_rows[:, None], st_i, cols[None, :]] = m_map[:, r_i, :]
            good = np.isfinite(mean[:, IX])
            # vehicles whose initial fix failed are not kept; the others are updated
            upd_rows = good & have  # new vehicles were just initialised from this epoch's fix
            if np.any(upd_rows):
                sat_u = sat_ecef_m if np.ndim(sat_ecef_m) == 2 else np.asarray(sat_ecef_m)[upd_rows]
                up = kf_update(mean[upd_rows], cov[upd_rows], pr[upd_rows], sat_u, self.frame, sig[upd_rows], ok[upd_rows])
                mean[upd_rows], cov[upd_rows] = up.mean, up.cov
                if cols is not None:
                    # M <- (I - K H) M + K on the PRNs' columns (K: zero columns for unused satellites)
                    m_u = sens[upd_rows]
                    m_u = m_u - up.gain @ (up.h @ m_u)
                    m_u[:, :, cols] += up.gain
                    sens[upd_rows] = m_u
            cov_xy = cov[:, [IX, IY]][:, :, [IX, IY]]
            vel = mean[:, [IVX, IVY]]

        # geometry at the reported position: bias map and HDOP
        xy = mean[:, [IX, IY]]
        xg = np.where(np.isfinite(xy), xy, 0.0)
        sat = broadcast_satellites(sat_ecef_m, v)
        _rho, u, hxy, _b, lon, lat, _ = receiver_geometry(self.frame, xg[:, 0], xg[:, 1], np.full(v, self.frame.ground_height_m), sat)
        if self.cfg.kind == "ekf" and prn is not None:
            g = sens[:, [IX, IY]][:, :, np.asarray(prn, np.int64)].copy()
        else:
            g = bias_to_xy_map(hxy, sig, ok)
        hdop = dops(u, lon, lat, ok)[0]
        g[~good] = np.nan
        hdop = np.where(good, hdop, np.nan)

        # keep the filters of the vehicles present (drop the others)
        keep = np.flatnonzero(good)
        self._index = {ids[j]: k for k, j in enumerate(keep)}
        self._mean = mean[keep].copy()
        self._cov = cov[keep].copy()
        self._t = np.full(keep.size, float(t_s))
        if self.cfg.kind == "ekf" and prn is not None:
            self._sens = sens[keep].copy()
        else:  # not carried this step: the rows would no longer match the vehicles (restart from zero)
            self._sens = np.zeros((keep.size, 6, MAX_PRN + 1))
        return ReceiverFix(xy.copy(), np.array(cov_xy), mean[:, IB].copy(), n_prev, hdop, g, np.array(vel))
