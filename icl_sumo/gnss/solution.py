"""GNSS solution maths shared by the receivers and the estimators: geometry, WLS, DOP, EKF.

All functions are pure and vectorised over ``N`` receivers (vehicles, or particles x
vehicles flattened into one axis) and ``S`` satellites. Masked satellites get zero weight;
there is no Python loop over receivers. The per-vehicle receiver bank
(:mod:`icl_sumo.gnss.receiver`) and the estimators (:mod:`icl_sumo.estimation`) both build
on this module; it knows nothing of either.

Measurement model (docs/design.md, "The measurement model")::

    pr[n, s] = || r(x_n, y_n, h) - sat[s] || + b_n  (+ errors)

with ``r(x, y, h)`` the ECEF position of network point (x, y) at ellipsoidal height ``h``
(the frame's ground height unless the height is estimated) and ``b`` the receiver clock
bias in metres. Satellite positions must already be expressed in the ECEF frame at the
reception time (Earth rotation during the signal travel time applied), as
:mod:`icl_sumo.gnss.ephemeris` provides them.

Geometry row (2-D, known height): ``H[s] = [-u_s . dr/dx, -u_s . dr/dy, 1]`` with ``u_s``
the unit line of sight receiver -> satellite and ``dr/dx, dr/dy`` from
:meth:`GeoFrame.xy_basis_ecef`.

Kalman filter state (the paper): ``X = [x, vx, y, vy, b, bdot]`` (m, m/s, m, m/s, m, m/s);
its time update takes a motion model (:mod:`icl_sumo.gnss.motion`; constant velocity and
clock drift by default).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..network.geo import GeoFrame

#: Indices of the paper's state vector.
IX, IVX, IY, IVY, IB, IBD = 0, 1, 2, 3, 4, 5
#: Number of states.
N_STATE = 6


# ---------------------------------------------------------------------------------------
# geometry helpers
# ---------------------------------------------------------------------------------------
def broadcast_satellites(sat_ecef_m, n: int) -> np.ndarray:
    """Satellite positions broadcast to ``[N, S, 3]``."""
    sat = np.asarray(sat_ecef_m, float)
    if sat.ndim == 2:
        sat = np.broadcast_to(sat[None], (n,) + sat.shape)
    return sat


def valid_mask(pr_m: np.ndarray, valid) -> np.ndarray:
    ok = np.isfinite(pr_m)
    if valid is not None:
        ok &= np.asarray(valid, bool)
    return ok


def receiver_geometry(frame: GeoFrame, x_m, y_m, h_m, sat_nsk: np.ndarray, basis=None, want_up: bool = False):
    """Ranges, lines of sight and xy-Jacobians of receivers at (x, y, h).

    Returns ``rho[N,S]`` (m), ``u[N,S,3]`` (unit receiver->satellite), ``hxy[N,S,2]``
    (d range / d(x, y)), ``basis[N,3,2]``, ``lon[N]``, ``lat[N]`` and (if ``want_up``)
    ``h_up[N,S]`` (d range / d h).
    """
    lon, lat = frame.xy_to_lonlat(x_m, y_m)
    r = frame.lonlat_to_ecef(lon, lat, h_m)  # [N,3]
    if basis is None:
        basis = frame.xy_basis_ecef(x_m, y_m, h_m)  # [N,3,2]
    d = sat_nsk - r[:, None, :]
    rho = np.sqrt(np.einsum("nsk,nsk->ns", d, d))
    u = d / rho[..., None]
    hxy = -np.einsum("nsk,nkj->nsj", u, basis)
    h_up = None
    if want_up:
        up = GeoFrame.enu_rotation(lon, lat)[:, 2, :]  # [N,3]
        h_up = -np.einsum("nsk,nk->ns", u, up)
    return rho, u, hxy, basis, lon, lat, h_up


def dops(u_ecef: np.ndarray, lon_deg, lat_deg, valid: np.ndarray) -> tuple[np.ndarray, ...]:
    """Dilutions of precision from the 4-state (east, north, up, clock) geometry.

    ``u_ecef[N,S,3]`` unit lines of sight receiver -> satellite, ``valid[N,S]``. Equal
    weights over the valid satellites. Returns ``(hdop, vdop, pdop, gdop)`` each ``[N]``;
    NaN where fewer than 4 satellites are valid.
    """
    rot = GeoFrame.enu_rotation(lon_deg, lat_deg)  # [N,3,3]
    u_enu = np.einsum("nij,nsj->nsi", rot, u_ecef)
    g = np.concatenate([-u_enu, np.ones(u_enu.shape[:-1] + (1,))], axis=-1)  # [N,S,4]
    w = valid.astype(float)
    n_ok = valid.sum(axis=1)
    bad = n_ok < 4
    gtg = np.einsum("nsi,ns,nsj->nij", g, w, g)
    gtg[bad] += np.eye(4)  # keep the solve finite; result set to NaN below
    q = np.linalg.inv(gtg)
    dq = np.diagonal(q, axis1=1, axis2=2)
    hdop = np.sqrt(dq[:, 0] + dq[:, 1])
    vdop = np.sqrt(dq[:, 2])
    pdop = np.sqrt(dq[:, 0] + dq[:, 1] + dq[:, 2])
    gdop = np.sqrt(dq.sum(axis=1))
    for a in (hdop, vdop, pdop, gdop):
        a[bad] = np.nan
    return hdop, vdop, pdop, gdop


def _wls_normal(hmat: np.ndarray, w: np.ndarray, n_state: int, n_ok: np.ndarray):
    """``(H^T W H)^-1`` [N,k,k] and ``(H^T W H)^-1 H^T W`` [N,k,S]; singular rows regularised."""
    htw = hmat.transpose(0, 2, 1) * w[:, None, :]  # [N,k,S]
    nmat = htw @ hmat
    bad = n_ok < n_state
    if np.any(bad):
        nmat[bad] += np.eye(n_state)
    ninv = np.linalg.inv(nmat)
    return ninv, ninv @ htw, bad


def bias_to_xy_map(hxy: np.ndarray, sigma_m: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """WLS map from a pseudo-range bias vector to the xy fix change, ``[N,2,S]``.

    ``hxy[N,S,2]`` range Jacobians (``-u . dr/dx, -u . dr/dy``), ``sigma_m[N,S]``,
    ``valid[N,S]``. State (x, y, clock); NaN where fewer than 3 satellites are valid.
    This is the ``G_i`` of docs/design.md: a constant bias ``c[S]`` moves the fix by ``G @ c``.
    """
    n, s = valid.shape
    hmat = np.concatenate([hxy, np.ones((n, s, 1))], axis=-1)
    w = np.where(valid, 1.0 / np.square(np.where(valid, sigma_m, 1.0)), 0.0)
    _, gain, bad = _wls_normal(hmat, w, 3, valid.sum(axis=1))
    g = gain[:, :2, :]
    g[bad] = np.nan
    return g


def bias_to_state_map(hxy: np.ndarray, sigma_m: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """WLS map from a pseudo-range bias vector to the (x, y, clock) solution, ``[N,3,S]``.

    As :func:`bias_to_xy_map` (whose rows are the first two), with the receiver clock's
    row too: a constant bias ``c[S]`` moves the solution by ``M @ c``.
    """
    n, s = valid.shape
    hmat = np.concatenate([hxy, np.ones((n, s, 1))], axis=-1)
    w = np.where(valid, 1.0 / np.square(np.where(valid, sigma_m, 1.0)), 0.0)
    _, gain, bad = _wls_normal(hmat, w, 3, valid.sum(axis=1))
    gain = np.array(gain)
    gain[bad] = np.nan
    return gain


# ---------------------------------------------------------------------------------------
# weighted least squares
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class WlsFix:
    """A batch of weighted-least-squares fixes (``N`` receivers, ``S`` satellites).

    ``xy_m[N,2]`` network x/y; ``h_m[N]`` ellipsoidal height (the frame's ground height
    unless estimated); ``clock_m[N]`` receiver clock bias (m); ``n_sats[N]`` satellites
    used; ``hdop/vdop/pdop/gdop[N]`` (4-state geometry, equal weights);
    ``residual_m[N,S]`` post-fit residuals (NaN where not used); ``cov_xy_m2[N,2,2]``
    formal covariance of x, y given ``sigma_m``; ``bias_to_xy[N,2,S]`` the map from a
    pseudo-range bias vector to the change of the xy fix (zero columns for unused
    satellites). Receivers with too few satellites have NaN fixes.
    """

    xy_m: np.ndarray
    h_m: np.ndarray
    clock_m: np.ndarray
    n_sats: np.ndarray
    hdop: np.ndarray
    vdop: np.ndarray
    pdop: np.ndarray
    gdop: np.ndarray
    residual_m: np.ndarray
    cov_xy_m2: np.ndarray
    bias_to_xy: np.ndarray


def wls_fix(
    pr_m,
    sat_ecef_m,
    frame: GeoFrame,
    *,
    sigma_m=None,
    x0_xy_m=None,
    valid=None,
    iterations: int = 8,
    estimate_height: bool = False,
    tol_m: float = 1e-5,
) -> WlsFix:
    """Gauss-Newton weighted least squares fix of ``N`` receivers.

    Parameters
    ----------
    pr_m: ``[N,S]`` pseudo-ranges (m); NaN = not measured.
    sat_ecef_m: ``[S,3]`` or ``[N,S,3]`` satellite ECEF at reception (m).
    frame: the network's :class:`GeoFrame`.
    sigma_m: ``[N,S]`` (or broadcastable) 1-sigma pseudo-range noise for the weights;
        None = 1 m for all (the covariance is then per metre of noise).
    x0_xy_m: ``[N,2]`` start point; None = the network origin (0, 0), which lies in
        the network for netconvert's offsets; a few kilometres off converges in 3-4
        iterations.
    valid: ``[N,S]`` bool; False (or a NaN pseudo-range) = satellite not used.
    iterations: maximum Gauss-Newton iterations (stops early below ``tol_m``).
    estimate_height: also estimate the ellipsoidal height (state x, y, h, clock);
        by default the height is known (the frame's ground height).
    """
    pr = np.atleast_2d(np.asarray(pr_m, float))
    n, s = pr.shape
    ok = valid_mask(pr, valid)
    sat = broadcast_satellites(sat_ecef_m, n)
    sig = np.broadcast_to(np.asarray(1.0 if sigma_m is None else sigma_m, float), (n, s))
    w = np.where(ok, 1.0 / np.square(np.where(ok, sig, 1.0)), 0.0)
    pr0 = np.where(ok, pr, 0.0)
    n_ok = ok.sum(axis=1)
    k = 4 if estimate_height else 3

    xy = np.zeros((n, 2)) if x0_xy_m is None else np.array(np.broadcast_to(np.asarray(x0_xy_m, float), (n, 2)))
    xy = np.where(np.isfinite(xy), xy, 0.0)
    h = np.full(n, frame.ground_height_m)
    clk = np.zeros(n)
    basis = None
    for _ in range(max(int(iterations), 1)):
        rho, u, hxy, basis, lon, lat, h_up = receiver_geometry(frame, xy[:, 0], xy[:, 1], h, sat, basis, estimate_height)
        cols = [hxy] + ([h_up[..., None]] if estimate_height else []) + [np.ones((n, s, 1))]
        hmat = np.concatenate(cols, axis=-1)
        resid = np.where(ok, pr0 - rho - clk[:, None], 0.0)
        _, gain, bad = _wls_normal(hmat, w, k, n_ok)
        dx = np.einsum("nks,ns->nk", gain, resid)
        dx[bad] = 0.0
        xy += dx[:, :2]
        if estimate_height:
            h += dx[:, 2]
        clk += dx[:, -1]
        step = np.max(np.abs(dx[:, :-1])) if n else 0.0
        if step > 1.0:
            basis = None  # moved far: recompute the Jacobian basis at the new point
        if step < tol_m:
            break

    # final geometry at the solution: residuals, covariance, bias map, DOP
    rho, u, hxy, basis, lon, lat, h_up = receiver_geometry(frame, xy[:, 0], xy[:, 1], h, sat, None, estimate_height)
    cols = [hxy] + ([h_up[..., None]] if estimate_height else []) + [np.ones((n, s, 1))]
    hmat = np.concatenate(cols, axis=-1)
    ninv, gain, bad = _wls_normal(hmat, w, k, n_ok)
    residual = np.where(ok, pr0 - rho - clk[:, None], np.nan)
    hdop, vdop, pdop, gdop = dops(u, lon, lat, ok)
    cov_xy = np.array(ninv[:, :2, :2])
    g = np.array(gain[:, :2, :])
    xy[bad] = np.nan
    clk[bad] = np.nan
    h = h.copy()
    h[bad] = np.nan
    cov_xy[bad] = np.nan
    g[bad] = np.nan
    return WlsFix(xy, h, clk, n_ok, hdop, vdop, pdop, gdop, residual, cov_xy, g)


# ---------------------------------------------------------------------------------------
# the paper's 6-state Kalman filter
# ---------------------------------------------------------------------------------------
def kf_predict(mean, cov, dt_s, model) -> tuple[np.ndarray, np.ndarray]:
    """Predict ``mean[N,6]``, ``cov[N,6,6]`` over ``dt_s`` (scalar or ``[N]`` seconds).

    ``X <- A X``, ``P <- A P A^T + Q`` with ``A = model.transition(dt)`` and ``Q =
    model.noise(dt)`` (a motion model such as :class:`icl_sumo.gnss.motion.ConstantVelocity`).
    """
    mean = np.asarray(mean, float)
    cov = np.asarray(cov, float)
    dt = np.broadcast_to(np.asarray(dt_s, float), mean.shape[:-1])
    a = model.transition(dt)
    m = np.einsum("nij,nj->ni", a, mean)
    p = a @ cov @ a.transpose(0, 2, 1) + model.noise(dt)
    return m, 0.5 * (p + p.transpose(0, 2, 1))


@dataclass(frozen=True)
class KfUpdate:
    """Result of :func:`kf_update` for ``N`` filters and ``S`` satellites.

    ``mean[N,6]``, ``cov[N,6,6]`` posterior; ``innovation_m[N,S]`` measured minus
    predicted pseudo-range (0 for invalid satellites); ``innovation_cov[N,S,S]``
    (identity rows/cols for invalid satellites); ``loglik[N]`` Gaussian log-likelihood of
    the valid innovations; ``gain[N,6,S]`` Kalman gain (zero columns for invalid);
    ``h[N,S,6]`` measurement Jacobian (zero rows for invalid); ``n_sats[N]``;
    ``predicted_m[N,S]`` the predicted pseudo-ranges at the linearisation point.
    """

    mean: np.ndarray
    cov: np.ndarray
    innovation_m: np.ndarray
    innovation_cov: np.ndarray
    loglik: np.ndarray
    gain: np.ndarray
    h: np.ndarray
    n_sats: np.ndarray
    predicted_m: np.ndarray = field(repr=False)


def kf_update(
    mean,
    cov,
    pr_m,
    sat_ecef_m,
    frame: GeoFrame,
    sigma_m,
    valid=None,
    *,
    lin_xy_m=None,
    lin_clock_m=None,
) -> KfUpdate:
    """EKF measurement update with pseudo-ranges.

    Model ``pr = || r(x, y) - sat || + b + noise(sigma)`` at the frame's ground height,
    linearised at the predicted mean, or at ``lin_xy_m[N,2]`` (and ``lin_clock_m[N]``)
    when given (e.g. one point shared by all particles of a vehicle, so that the gain
    and covariance are the same for all of them and only the mean differs):
    ``pr ~ h(x_lin) + H (X - X_lin)``.

    ``mean[N,6]``, ``cov[N,6,6]``, ``pr_m[N,S]``, ``sat_ecef_m[S,3]|[N,S,3]``,
    ``sigma_m[N,S]`` (broadcastable), ``valid[N,S]`` (None = finite pseudo-ranges).
    Joseph-form covariance update.
    """
    mean = np.asarray(mean, float)
    cov = np.asarray(cov, float)
    pr = np.atleast_2d(np.asarray(pr_m, float))
    n, s = pr.shape
    ok = valid_mask(pr, valid)
    sat = broadcast_satellites(sat_ecef_m, n)
    sig = np.broadcast_to(np.asarray(sigma_m, float), (n, s))

    if lin_xy_m is None:
        lin = np.stack([mean[:, IX], mean[:, IY]], axis=-1)
        lin_b = mean[:, IB]
    else:
        lin = np.broadcast_to(np.asarray(lin_xy_m, float), (n, 2))
        lin_b = mean[:, IB] if lin_clock_m is None else np.broadcast_to(np.asarray(lin_clock_m, float), (n,))
    h_m = np.full(n, frame.ground_height_m)
    rho, _u, hxy, _b, _lon, _lat, _ = receiver_geometry(frame, lin[:, 0], lin[:, 1], h_m, sat)

    hmat = np.zeros((n, s, 6))
    hmat[..., IX] = hxy[..., 0]
    hmat[..., IY] = hxy[..., 1]
    hmat[..., IB] = 1.0
    hmat[~ok] = 0.0
    # predicted measurement at the mean, linearised about the linearisation point
    dx = np.zeros_like(mean)
    dx[:, IX] = mean[:, IX] - lin[:, 0]
    dx[:, IY] = mean[:, IY] - lin[:, 1]
    dx[:, IB] = mean[:, IB] - lin_b
    pred = rho + lin_b[:, None] + np.einsum("nsk,nk->ns", hmat, dx)
    nu = np.where(ok, pr - pred, 0.0)
    r_diag = np.where(ok, np.square(np.where(ok, sig, 1.0)), 1.0)

    pht = cov @ hmat.transpose(0, 2, 1)  # [N,6,S]
    smat = hmat @ pht
    smat[:, np.arange(s), np.arange(s)] += r_diag
    chol = np.linalg.cholesky(smat)
    # K = P H^T S^-1  (solve S K^T = H P)
    eye = np.broadcast_to(np.eye(s), (n, s, s))
    linv = np.linalg.solve(chol, eye)  # L^-1
    sinv = linv.transpose(0, 2, 1) @ linv
    gain = pht @ sinv  # [N,6,S]
    m_new = mean + np.einsum("nks,ns->nk", gain, nu)
    ikh = np.eye(6)[None] - gain @ hmat
    p_new = ikh @ cov @ ikh.transpose(0, 2, 1) + (gain * r_diag[:, None, :]) @ gain.transpose(0, 2, 1)
    p_new = 0.5 * (p_new + p_new.transpose(0, 2, 1))
    # log-likelihood of the valid innovations (invalid: nu = 0, S_ii = 1 -> no contribution)
    white = np.einsum("nij,nj->ni", linv, nu)
    logdet = 2.0 * np.sum(np.log(np.diagonal(chol, axis1=1, axis2=2)), axis=1)
    n_ok = ok.sum(axis=1)
    loglik = -0.5 * (np.sum(white**2, axis=1) + logdet + n_ok * np.log(2.0 * np.pi))
    return KfUpdate(m_new, p_new, nu, smat, loglik, gain, hmat, n_ok, pred)


def kf_init_from_fix(
    fix: WlsFix, *, vel_sigma_mps: float = 15.0, drift_sigma_mps: float = 300.0, pos_sigma_floor_m: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Initial ``mean[N,6]``, ``cov[N,6,6]`` from a WLS fix (velocity and drift zero).

    Position covariance = the fix's formal covariance (plus a floor); clock variance from
    the fix, inflated by 10 m^2; velocity and clock drift from the given priors (a TCXO's
    frequency offset of ~1 ppm is 300 m/s of drift).
    """
    n = fix.xy_m.shape[0]
    mean = np.zeros((n, 6))
    mean[:, IX] = fix.xy_m[:, 0]
    mean[:, IY] = fix.xy_m[:, 1]
    mean[:, IB] = fix.clock_m
    cov = np.zeros((n, 6, 6))
    cxy = np.where(np.isfinite(fix.cov_xy_m2), fix.cov_xy_m2, 100.0**2 * np.eye(2))
    cov[:, IX, IX] = cxy[:, 0, 0] + pos_sigma_floor_m**2
    cov[:, IY, IY] = cxy[:, 1, 1] + pos_sigma_floor_m**2
    cov[:, IX, IY] = cov[:, IY, IX] = cxy[:, 0, 1]
    cov[:, IVX, IVX] = cov[:, IVY, IVY] = vel_sigma_mps**2
    cov[:, IB, IB] = 100.0**2
    cov[:, IBD, IBD] = drift_sigma_mps**2
    return mean, cov
