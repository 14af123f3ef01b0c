"""GPS satellite positions and clocks from broadcast ephemeris (RINEX 2 nav) or a YUMA almanac.

Algorithm: IS-GPS-200 (Rev. N, 20.3.3.4.3, Table 20-IV): mean motion, Kepler's equation
(Newton iterations), true anomaly, second-harmonic corrections (Cuc/Cus, Crc/Crs,
Cic/Cis), rotation to ECEF with the corrected longitude of the ascending node; satellite
clock (20.3.3.3.3.1) ``dt_sv = af0 + af1 (t - toc) + af2 (t - toc)^2 + dt_r`` with the
relativistic term ``dt_r = F e sqrt(A) sin(E)``, minus ``T_GD`` for a single-frequency
L1 C/A user (20.3.3.3.3.2).

Signal travel time: when a receiver position is given, the satellite position is taken
at the transmission time ``t - tau`` (tau = range / c, iterated) and rotated by the Earth
rotation during tau (Sagnac), i.e. expressed in the ECEF frame at the reception time.
The simulator uses ONE reference receiver point (the city centre) for all vehicles: a
receiver 10 km away has a travel time differing by at most ~33 us, so its satellite
position is off by <= 0.13 m (satellite motion 3.9 km/s) plus <= 0.07 m (Earth rotation),
well below the modelled errors; the same positions are used to generate and to solve the
pseudo-ranges, so the simulation stays self-consistent to the millimetre.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from ..constants import C_MPS
from ..errors import DataError
from .time import SECONDS_PER_WEEK, gps_datetime_to_s, gps_s_to_utc

MU_M3_S2 = 3.986005e14  # WGS 84 gravitational constant (IS-GPS-200)
OMEGA_E_RAD_S = 7.2921151467e-5  # WGS 84 Earth rotation rate
F_REL = -4.442807633e-10  # relativistic constant [s / sqrt(m)]

_KEPLER_FIELDS = (
    "sqrtA", "e", "M0", "DeltaN", "Omega0", "OmegaDot", "i0", "IDOT", "omega",
    "Cuc", "Cus", "Crc", "Crs", "Cic", "Cis",
)  # fmt: skip


@dataclass(frozen=True)
class SatStates:
    """States of ``S`` satellites at one epoch.

    ``prn[S]`` (int), ``ecef_m[S,3]`` (at transmission, in the ECEF frame of the
    reception time if a receiver position was given), ``clock_s[S]`` broadcast satellite
    clock offset incl. relativistic term, minus T_GD (add ``c * clock_s`` to a raw
    pseudo-range to correct it), ``rel_s[S]`` the relativistic part, ``age_s[S]`` time
    since the record's reference epoch, ``tx_gps_s[S]`` transmission time.
    """

    prn: np.ndarray
    ecef_m: np.ndarray
    clock_s: np.ndarray
    rel_s: np.ndarray
    age_s: np.ndarray
    tx_gps_s: np.ndarray


def kepler_positions(el: dict, tk_s: np.ndarray, *, harmonics: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """IS-GPS-200 Table 20-IV for arrays of elements ``el[name][S]`` and ``tk_s[S]``.

    ``Omega0`` is the longitude of the ascending node at the start of the week of
    ``toe``; ``el['toe_tow_s']`` the time of week of the reference epoch.
    Returns ``(ecef_m[S,3], E_rad[S])`` in the ECEF frame at the time ``toe + tk``.
    """
    a = el["sqrtA"] ** 2
    n = np.sqrt(MU_M3_S2 / a**3) + el["DeltaN"]
    m = el["M0"] + n * tk_s
    e = el["e"]
    big_e = m.copy()
    for _ in range(30):
        d = (big_e - e * np.sin(big_e) - m) / (1.0 - e * np.cos(big_e))
        big_e = big_e - d
        if np.all(np.abs(d) < 1e-15):
            break
    nu = np.arctan2(np.sqrt(1.0 - e * e) * np.sin(big_e), np.cos(big_e) - e)
    phi = nu + el["omega"]
    if harmonics:
        s2, c2 = np.sin(2 * phi), np.cos(2 * phi)
        du = el["Cus"] * s2 + el["Cuc"] * c2
        dr = el["Crs"] * s2 + el["Crc"] * c2
        di = el["Cis"] * s2 + el["Cic"] * c2
    else:
        du = dr = di = 0.0
    u = phi + du
    r = a * (1.0 - e * np.cos(big_e)) + dr
    inc = el["i0"] + di + el["IDOT"] * tk_s
    xp, yp = r * np.cos(u), r * np.sin(u)
    om = el["Omega0"] + (el["OmegaDot"] - OMEGA_E_RAD_S) * tk_s - OMEGA_E_RAD_S * el["toe_tow_s"]
    co, so, ci = np.cos(om), np.sin(om), np.cos(inc)
    ecef = np.stack([xp * co - yp * ci * so, xp * so + yp * ci * co, yp * np.sin(inc)], axis=-1)
    return ecef, big_e


def _rotate_z(ecef_m: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    """Rotate ECEF vectors about z by ``-angle`` (frame rotation by +angle)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    x, y = ecef_m[..., 0], ecef_m[..., 1]
    return np.stack([c * x + s * y, -s * x + c * y, ecef_m[..., 2]], axis=-1)


#: Two broadcast records of one satellite whose orbits differ by more than this at the
#: middle of their fit intervals' overlap disagree grossly (consecutive records agree to a
#: few metres, see tests/gnss/test_simulator.py).
ORBIT_DISAGREEMENT_M = 1000.0


class _OrbitSource:
    """Shared record selection and travel-time handling for ephemeris and almanac.

    Record selection follows what a receiver does: at time ``t`` it uses, per satellite,
    the record transmitted last (``trans_gps_s <= t``) whose fit interval
    (``|t - toe| <= half_fit_s``) holds ``t``; when that record says the satellite is
    unhealthy the satellite is not used. Records whose orbit disagrees grossly with every
    neighbouring record of the same satellite (:attr:`flagged`, see
    :func:`_flag_outliers`) are treated as never received.
    """

    path: Path
    prn: np.ndarray  # [R] per record
    ref_gps_s: np.ndarray  # [R] toe (or toa) in GPS seconds
    toc_gps_s: np.ndarray  # [R]
    trans_gps_s: np.ndarray  # [R] transmission time of the record
    half_fit_s: np.ndarray  # [R] half the fit interval
    healthy: np.ndarray  # [R]
    flagged: np.ndarray  # [R] orbit disagrees grossly with its neighbours: not used
    max_age_s: float
    harmonics: bool
    el: dict

    def __init__(self, path: Path, records: dict, ref_key: str, toc_key: str, max_age_s: float, harmonics: bool):
        self.path = Path(path)
        self.prn = records["prn"]
        self.ref_gps_s = records[ref_key]
        self.toc_gps_s = records[toc_key]
        self.healthy = records["health"] == 0
        self.max_age_s = float(max_age_s)
        self.harmonics = harmonics
        self.el = {k: records[k] for k in _KEPLER_FIELDS + ("toe_tow_s", "af0", "af1", "af2", "tgd")}
        n = self.prn.size
        half = np.asarray(records.get("half_fit_s", np.full(n, self.max_age_s)), float)
        self.half_fit_s = np.where(np.isfinite(half) & (half > 0), half, self.max_age_s)
        trans = np.asarray(records.get("trans_gps_s", np.full(n, np.nan)), float)
        # unknown transmission time: assume it was on the air from the start of its fit interval
        self.trans_gps_s = np.where(np.isfinite(trans), trans, self.ref_gps_s - self.half_fit_s)
        self.flagged, self.flag_distance_m = _flag_outliers(self)

    # -- record selection -------------------------------------------------------------
    def _in_use(self, t_gps_s: float) -> np.ndarray:
        """Per satellite, the record a receiver uses at ``t_gps_s`` (healthy or not), by PRN."""
        ok = ~self.flagged & (self.trans_gps_s <= t_gps_s) & (np.abs(t_gps_s - self.ref_gps_s) <= self.half_fit_s)
        idx = np.flatnonzero(ok)
        if idx.size:
            # per PRN: the latest transmitted first, then the latest toe
            idx = idx[np.lexsort((-self.ref_gps_s[idx], -self.trans_gps_s[idx], self.prn[idx]))]
            _, first = np.unique(self.prn[idx], return_index=True)
            idx = idx[first]
        return idx

    def covered_interval(self, min_sats: int = 4) -> tuple[float, float]:
        """``(first, last)`` GPS seconds (on a 60 s grid) at which at least ``min_sats``
        satellites have a healthy record in use."""
        lo = float(np.min(self.trans_gps_s))
        hi = float(np.max(self.ref_gps_s + self.half_fit_s))
        grid = np.arange(lo, hi + 60.0, 60.0)
        good = [t for t in grid if np.count_nonzero(self.healthy[self._in_use(t)]) >= min_sats]
        if not good:
            return float("nan"), float("nan")
        return float(good[0]), float(good[-1])

    def _covered_text(self) -> str:
        lo, hi = self.covered_interval()
        if not np.isfinite(lo):
            return "no time with 4 healthy satellites"
        f = "%Y-%m-%dT%H:%M:%SZ"
        return f"{gps_s_to_utc(lo).strftime(f)} .. {gps_s_to_utc(hi).strftime(f)}"

    def flag_notes(self) -> list[str]:
        """One line per flagged record: satellite, reference time, disagreement."""
        f = "%Y-%m-%dT%H:%M:%SZ"
        return [
            f"{self.path.name}: PRN {int(self.prn[i])} record of {gps_s_to_utc(self.ref_gps_s[i]).strftime(f)} "
            f"disagrees with its neighbours by {self.flag_distance_m[i] / 1000:.0f} km; not used"
            for i in np.flatnonzero(self.flagged)
        ]

    def select(self, t_gps_s: float, min_sats: int = 4) -> np.ndarray:
        """Record index per usable satellite at ``t_gps_s``: the record in use
        (:meth:`_in_use`: latest transmitted, inside its fit interval, not flagged), kept
        only if it is healthy.

        Returns record indices sorted by PRN. Fewer than ``min_sats`` -> DataError.
        """
        idx = self._in_use(t_gps_s)
        idx = idx[self.healthy[idx]]
        if idx.size < min_sats:
            when = gps_s_to_utc(t_gps_s).strftime("%Y-%m-%dT%H:%M:%SZ")
            raise DataError(
                f"{self.path.name} has no valid orbits for {when} (it covers {self._covered_text()}); "
                f"set gnss.start_utc inside that interval or gnss.ephemeris_file to a file for that date"
            )
        return idx

    # -- states -----------------------------------------------------------------------
    def _states_at(self, idx: np.ndarray, t_tx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        el = {k: v[idx] for k, v in self.el.items()}
        tk = t_tx - self.ref_gps_s[idx]
        pos, big_e = kepler_positions(el, tk, harmonics=self.harmonics)
        rel = F_REL * el["e"] * el["sqrtA"] * np.sin(big_e)
        dtc = t_tx - self.toc_gps_s[idx]
        clk = el["af0"] + el["af1"] * dtc + el["af2"] * dtc**2 + rel - el["tgd"]
        return pos, clk, rel

    def sat_states(self, t_gps_s: float, *, rx_ecef_m=None, prns=None) -> SatStates:
        """Satellite states at reception time ``t_gps_s`` (GPS seconds).

        ``rx_ecef_m[3]``: a reference receiver; then positions are at the transmission
        time and rotated into the ECEF frame of the reception time. ``prns``: restrict to
        these satellites (those without a valid record are left out).
        """
        idx = self.select(t_gps_s)
        if prns is not None:
            idx = idx[np.isin(self.prn[idx], np.asarray(prns))]
        t = np.full(idx.size, float(t_gps_s))
        if rx_ecef_m is None:
            pos, clk, rel = self._states_at(idx, t)
            return SatStates(self.prn[idx].copy(), pos, clk, rel, t - self.ref_gps_s[idx], t)
        rx = np.asarray(rx_ecef_m, float).reshape(3)
        tau = np.full(idx.size, 0.075)
        for _ in range(4):
            pos, clk, rel = self._states_at(idx, t - tau)
            rot = _rotate_z(pos, OMEGA_E_RAD_S * tau)
            tau_new = np.linalg.norm(rot - rx, axis=-1) / C_MPS
            if np.max(np.abs(tau_new - tau)) < 1e-12:
                tau = tau_new
                break
            tau = tau_new
        pos, clk, rel = self._states_at(idx, t - tau)
        rot = _rotate_z(pos, OMEGA_E_RAD_S * tau)
        return SatStates(self.prn[idx].copy(), rot, clk, rel, t - self.ref_gps_s[idx], t - tau)


def _flag_outliers(src: "_OrbitSource") -> tuple[np.ndarray, np.ndarray]:
    """``(flagged[R], distance_m[R])``: records whose orbit disagrees with every
    neighbouring record of the same satellite (previous and next by toe, when their fit
    intervals overlap) by more than ``ORBIT_DISAGREEMENT_M`` at the middle of the two
    toes; ``distance_m`` is the smallest such disagreement (0 where not flagged)."""
    n = src.prn.size
    order = np.lexsort((src.ref_gps_s, src.prn))
    a, b = order[:-1], order[1:]
    pair = (src.prn[a] == src.prn[b]) & (np.abs(src.ref_gps_s[b] - src.ref_gps_s[a]) <= src.half_fit_s[a] + src.half_fit_s[b])
    a, b = a[pair], b[pair]
    flagged = np.zeros(n, bool)
    dist = np.zeros(n)
    if a.size == 0:
        return flagged, dist
    tm = 0.5 * (src.ref_gps_s[a] + src.ref_gps_s[b])
    pa, _, _ = src._states_at(a, tm)
    pb, _, _ = src._states_at(b, tm)
    d = np.linalg.norm(pa - pb, axis=-1)  # [pairs]
    bad = d > ORBIT_DISAGREEMENT_M
    n_pairs = np.bincount(np.r_[a, b], minlength=n)
    n_bad = np.bincount(np.r_[a[bad], b[bad]], minlength=n)
    flagged = (n_pairs > 0) & (n_bad == n_pairs)
    smallest = np.full(n, np.inf)
    np.minimum.at(smallest, np.r_[a, b], np.r_[d, d])
    dist = np.where(flagged, smallest, 0.0)
    return flagged, dist


class Ephemeris(_OrbitSource):
    """Broadcast ephemeris records of a RINEX 2 GPS navigation file.

    ``klobuchar_alpha[4]``, ``klobuchar_beta[4]`` from the header (ION ALPHA / ION BETA),
    None when the header has none. ``max_age_s`` default 2 h (records every 2 h, 4 h fit).
    """

    def __init__(self, path: Path, records: dict, alpha, beta, max_age_s: float = 7200.0):
        super().__init__(path, records, "toe_gps_s", "toc_gps_s", max_age_s, harmonics=True)
        self.klobuchar_alpha = alpha
        self.klobuchar_beta = beta

    @classmethod
    def from_rinex(cls, path: str | Path, max_age_s: float = 7200.0) -> "Ephemeris":
        """Read a RINEX 2 GPS nav file with georinex (xarray -> numpy records)."""
        import georinex

        path = Path(path)
        try:
            ds = georinex.load(str(path))
        except Exception as exc:  # georinex raises many kinds on bad files
            raise DataError(f"cannot read RINEX navigation file {path}: {exc} (give a RINEX 2/3 GPS nav file)") from exc
        if "sqrtA" not in ds:
            raise DataError(f"{path} has no GPS ephemeris records (give a GPS RINEX navigation file)")
        sv = np.asarray(ds["sv"].values).astype(str)
        gps_cols = np.array([s.startswith("G") for s in sv], dtype=bool)
        if not gps_cols.any() or ds["time"].size == 0:
            raise DataError(f"{path} holds no GPS ephemeris record (a header only, or other systems' records); give "
                            f"a GPS RINEX navigation file with its records")
        toc = gps_datetime_to_s(ds["time"].values)  # [T]
        sqrt_a = ds["sqrtA"].values[:, gps_cols]
        ti, si = np.nonzero(np.isfinite(sqrt_a))

        def col(name):
            return np.asarray(ds[name].values[:, gps_cols][ti, si], float)

        names = {
            "sqrtA": "sqrtA", "e": "Eccentricity", "M0": "M0", "DeltaN": "DeltaN", "Omega0": "Omega0",
            "OmegaDot": "OmegaDot", "i0": "Io", "IDOT": "IDOT", "omega": "omega", "Cuc": "Cuc", "Cus": "Cus",
            "Crc": "Crc", "Crs": "Crs", "Cic": "Cic", "Cis": "Cis", "af0": "SVclockBias", "af1": "SVclockDrift",
            "af2": "SVclockDriftRate", "tgd": "TGD", "health": "health",
        }  # fmt: skip
        rec = {k: col(v) for k, v in names.items()}
        rec["tgd"] = np.nan_to_num(rec["tgd"])
        rec["prn"] = np.array([int(s[1:]) for s in sv[gps_cols][si]], dtype=np.int64)
        rec["toc_gps_s"] = toc[ti]
        rec["toe_tow_s"] = col("Toe")
        rec["toe_gps_s"] = col("GPSWeek") * SECONDS_PER_WEEK + rec["toe_tow_s"]
        # GPSWeek is the week of toe; guard against a week number off by one at a week end
        off = rec["toe_gps_s"] - rec["toc_gps_s"]
        rec["toe_gps_s"] -= np.round(off / SECONDS_PER_WEEK) * SECONDS_PER_WEEK
        # transmission time of the message (seconds of the week), in the week nearest toe;
        # fit interval in hours (RINEX 2: 0 = not known, taken as 4 h)
        if "TransTime" in ds:
            tow = col("TransTime")
            week_start = rec["toe_gps_s"] - rec["toe_tow_s"]
            trans = week_start + tow
            trans -= np.round((trans - rec["toe_gps_s"]) / SECONDS_PER_WEEK) * SECONDS_PER_WEEK
            rec["trans_gps_s"] = np.where((tow >= 0) & (tow <= SECONDS_PER_WEEK), trans, np.nan)
        if "FitIntvl" in ds:
            fit_h = col("FitIntvl")
            rec["half_fit_s"] = np.where(np.isfinite(fit_h) & (fit_h > 0), fit_h, 4.0) * 3600.0 / 2.0
        iono = ds.attrs.get("ionospheric_corr_GPS")
        alpha = beta = None
        if iono is not None and len(iono) >= 8:
            alpha, beta = np.asarray(iono[:4], float), np.asarray(iono[4:8], float)
        return cls(path, rec, alpha, beta, max_age_s)


class Almanac(_OrbitSource):
    """GPS almanac (YUMA format): reduced Kepler elements, no harmonic corrections.

    The 10-bit week number is resolved to the most recent rollover not in the future
    (``week_rollovers`` overrides). ``max_age_s`` default 7 days (almanac positions
    degrade to km-level within days).
    """

    def __init__(self, path: Path, records: dict, max_age_s: float = 7 * 86400.0):
        super().__init__(path, records, "toa_gps_s", "toa_gps_s", max_age_s, harmonics=False)

    @classmethod
    def from_yuma(cls, path: str | Path, week_rollovers: int | None = None, max_age_s: float = 7 * 86400.0) -> "Almanac":
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise DataError(f"cannot read almanac {path}: {exc} (give a YUMA almanac file)") from exc
        keys = {
            "ID": "prn", "Health": "health", "Eccentricity": "e", "Time of Applicability": "toa",
            "Orbital Inclination": "i0", "Rate of Right Ascen": "OmegaDot", "SQRT(A)": "sqrtA",
            "Right Ascen at Week": "Omega0", "Argument of Perigee": "omega", "Mean Anom": "M0",
            "Af0": "af0", "Af1": "af1", "week": "week",
        }  # fmt: skip
        blocks = [b for b in re.split(r"\*{4,}[^\n]*\n", text) if ":" in b]
        rows = []
        for b in blocks:
            row = {}
            for line in b.splitlines():
                if ":" not in line:
                    continue
                name, val = line.split(":", 1)
                name = name.strip()
                for k, v in keys.items():
                    if name.startswith(k):
                        row[v] = float(val.strip())
                        break
            if "sqrtA" in row:
                rows.append(row)
        if not rows:
            raise DataError(f"{path} holds no YUMA almanac records (give a YUMA almanac file)")
        rec = {k: np.array([r.get(k, 0.0) for r in rows], float) for k in keys.values()}
        week10 = rec["week"].astype(np.int64) % 1024
        if week_rollovers is None:
            now_week = (datetime.now(timezone.utc) - datetime(1980, 1, 6, tzinfo=timezone.utc)).days // 7
            week_rollovers = int((now_week - week10.max()) // 1024)
        week = week10 + 1024 * week_rollovers
        out = {k: rec[k] for k in ("sqrtA", "e", "M0", "Omega0", "OmegaDot", "i0", "omega", "af0", "af1")}
        zeros = np.zeros(len(rows))
        out.update({k: zeros for k in ("DeltaN", "IDOT", "Cuc", "Cus", "Crc", "Crs", "Cic", "Cis", "af2", "tgd")})
        out["prn"] = rec["prn"].astype(np.int64)
        out["health"] = rec["health"]
        out["toe_tow_s"] = rec["toa"]
        out["toa_gps_s"] = week * SECONDS_PER_WEEK + rec["toa"]
        return cls(path, out, max_age_s)
