"""The lateral offset of the Safety Pilot host from the map's lane centre lines, and the
heavy-tailed lateral road model fitted to it (issue 24, item 3).

    python tools/fit_road_tails.py [--scenario scenarios/host_rush_hour] [--s-m 0.5]
        [--s-grid 0,0.3,0.5,1] [--boot 500] [--block-s 10] [--parts 63,115,135,185,210]
        [--png FIGURE.png] [--csv OFFSETS.csv] [--seed 1]

For every message of the scenario's recorded trip from ``host.start_s`` on (10 Hz), the
signed lateral offset ``u`` (m, positive to the left of the lane's direction) of the
recorded position from the centre line of the nearest lane of the car's direction of
travel, and that lane's width ``w``. The direction rule is the filter's
(``estimation.road.use_heading``, ``heading_tol_deg``, ``heading_min_speed_mps``, the
memory of :meth:`icl_sumo.estimation.runner.MechanismRunner._headings`), with the direction
taken from the recording (its ``Heading`` in the network plane, used where its ``Speed``
exceeds ``heading_min_speed_mps``). The network, its frame, the lane map and the trip
come from the project's own functions (the shared cache: ``ICL_SUMO_CACHE``).

The model (the filter's heavy-tailed lateral road model): with probability ``1 - eps`` the
car is in its lane, ``u`` uniform on ``[-w/2, w/2]``; with probability ``eps`` it is off
the mapped lane, ``u ~ N(0, sigma_off^2)``. The recording's own position noise ``s`` is
convolved with both parts (the uniform becomes a difference of two normal CDFs, the
Gaussian ``N(0, sigma_off^2 + s^2)``)::

    p(u) = (1 - eps) / w * [Phi((w/2 - u) / s) - Phi((-w/2 - u) / s)]
           + eps * N(u; 0, sigma_off^2 + s^2)

``(eps, sigma_off)`` are fitted by maximum likelihood (scipy L-BFGS-B, bounded), for each
``s`` of ``--s-grid`` (and once with ``s`` free as well); the uncertainty of the fit at
``--s-m`` is a bootstrap over non-overlapping blocks of ``--block-s`` seconds (the 10 Hz
epochs are strongly correlated: a block bootstrap, not an i.i.d. one). Prints a markdown
summary: the fit, its uncertainty, the share outside the lane, RMS / median / p95 of
``|u|``, the model's quantiles of ``|u|`` against the recording's, and the fit per part
of the trip (``--parts``: trip-time edges).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import optimize, stats

#: bounds of the fitted parameters: eps (share off the lane) and sigma_off (m)
EPS_BOUNDS = (1e-6, 1.0 - 1e-6)
SIGMA_BOUNDS_M = (0.05, 200.0)
#: bounds of the recording's noise when it is fitted too (m)
S_BOUNDS_M = (0.0, 5.0)
#: bounds of the one lane width when it is fitted too (m)
WIDTH_BOUNDS_M = (0.5, 20.0)
#: below this the uniform is not smoothed (a convolution with a point mass)
_S_MIN_M = 1e-9
#: the quantiles of |u| the summary compares
QUANTILES = (0.25, 0.5, 0.75, 0.9, 0.95, 0.99)


# ------------------------------------------------------------------------ the model


def mixture_log_pdf(u_m, width_m, eps: float, sigma_off_m: float, s_m: float = 0.0,
                    keep_sigma_m: float | None = None) -> np.ndarray:
    """log p(u) of the model (module docstring) at offsets ``u_m`` [N] with lane widths
    ``width_m`` (broadcast to [N]); ``s_m`` the recording's noise (0: none). Returns [N].
    ``keep_sigma_m``: the in-lane part is the filter's lane keeping instead
    (``estimation.road.lateral_model = "gaussian"``), ``N(0, keep^2 + s^2)``, not uniform."""
    u = np.asarray(u_m, float)
    w = np.broadcast_to(np.asarray(width_m, float), u.shape)
    half = 0.5 * w
    if keep_sigma_m is not None:
        log_in = stats.norm.logpdf(u, scale=np.hypot(keep_sigma_m, s_m))
    elif s_m > _S_MIN_M:
        # (1/w) [Phi((h - u)/s) - Phi((-h - u)/s)], in logs for the far tail (log_ndtr);
        # symmetric in u, taken at |u| (both arguments then fall in the far tail together,
        # never both near 1, where the difference would cancel)
        u = np.abs(u)
        a = stats.norm.logcdf((half - u) / s_m)
        b = stats.norm.logcdf((-half - u) / s_m)
        with np.errstate(divide="ignore", invalid="ignore"):
            log_in = a + np.log1p(-np.exp(np.minimum(b - a, 0.0))) - np.log(w)
        log_in = np.where(np.isfinite(log_in), log_in, -np.inf)
    else:
        log_in = np.where(np.abs(u) <= half, -np.log(w), -np.inf)
    sd = np.sqrt(sigma_off_m ** 2 + s_m ** 2)
    log_off = stats.norm.logpdf(u, scale=sd)
    return np.logaddexp(np.log1p(-eps) + log_in, np.log(eps) + log_off)


def mixture_abs_cdf(a_m, width_m, eps: float, sigma_off_m: float, s_m: float = 0.0) -> np.ndarray:
    """P(|u| <= a) of the model, averaged over the epochs' widths ``width_m`` [N], at
    thresholds ``a_m`` [M] (>= 0). Returns [M]."""
    a = np.asarray(a_m, float)[:, None]
    w = np.asarray(width_m, float)[None, :]
    half = 0.5 * w
    if s_m > _S_MIN_M:
        # P(|x + n| <= a), x ~ U(-h, h), n ~ N(0, s^2): the integral of the smoothed
        # uniform, with G(z) = z Phi(z / s) + s^2 phi(z; s) the antiderivative of Phi(z / s)
        def g(z):
            return z * stats.norm.cdf(z / s_m) + s_m * stats.norm.pdf(z / s_m)

        # P(x + n <= a) = (1/w) int_{-h}^{h} Phi((a - x)/s) dx = (G(a + h) - G(a - h)) / w
        cdf = lambda t: (g(t + half) - g(t - half)) / w  # noqa: E731
        p_in = cdf(a) - cdf(-a)
    else:
        p_in = np.minimum(a / half, 1.0)
    sd = np.sqrt(sigma_off_m ** 2 + s_m ** 2)
    p_off = 2.0 * stats.norm.cdf(a / sd) - 1.0
    return ((1.0 - eps) * p_in + eps * p_off).mean(axis=1)


def mixture_abs_quantiles(q, width_m, eps: float, sigma_off_m: float, s_m: float = 0.0) -> np.ndarray:
    """The model's quantiles of |u| at probabilities ``q`` [M] (widths as in
    :func:`mixture_abs_cdf`), by bisection. Returns [M] (m)."""
    q = np.asarray(q, float)
    w = np.unique(np.asarray(width_m, float))  # the average over epochs only needs the distinct widths' shares
    counts = np.array([np.sum(np.asarray(width_m, float) == v) for v in w], float)
    wt = counts / counts.sum()
    lo = np.zeros_like(q)
    hi = np.full_like(q, 0.5 * w.max() + 10.0 * np.sqrt(sigma_off_m ** 2 + s_m ** 2) + 10.0 * s_m + 1.0)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        c = sum(f * mixture_abs_cdf(mid, [v], eps, sigma_off_m, s_m) for v, f in zip(w, wt))
        lo = np.where(c < q, mid, lo)
        hi = np.where(c < q, hi, mid)
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class Fit:
    """A maximum-likelihood fit: ``eps``, ``sigma_off_m``, the recording's noise ``s_m``
    (given, or fitted), the lane width used (``width_m``: NaN when the epochs' own widths
    were used, else the one fitted width), the log-likelihood, the number of epochs and
    whether the optimiser converged."""

    eps: float
    sigma_off_m: float
    s_m: float
    log_lik: float
    n: int
    converged: bool
    width_m: float = float("nan")


def fit_mixture(u_m, width_m, *, s_m: float | None = 0.0, x0: tuple[float, float] | None = None,
                fit_width: bool = False, keep_sigma_m: float | None = None) -> Fit:
    """Maximum-likelihood ``(eps, sigma_off)`` of the model for offsets ``u_m`` [N] and
    widths ``width_m`` (broadcast to [N]) with the recording's noise ``s_m`` (None: fitted
    as a further parameter in :data:`S_BOUNDS_M`); ``fit_width``: one lane width for all
    epochs fitted as well (in :data:`WIDTH_BOUNDS_M`; the "effective" width of the in-lane
    part), instead of the epochs' own. L-BFGS-B within :data:`EPS_BOUNDS` and
    :data:`SIGMA_BOUNDS_M`, started from ``x0`` (default: the share outside the lane and
    the RMS of the offsets outside it) and from two other starts (the best kept).
    ``keep_sigma_m``: the filter's lane-keeping core instead of the uniform
    (:func:`mixture_log_pdf`)."""
    u = np.asarray(u_m, float)
    w = np.broadcast_to(np.asarray(width_m, float), u.shape)
    ok = np.isfinite(u) & np.isfinite(w)
    u, w = u[ok], w[ok]
    if u.size < 3:
        raise ValueError(f"fit_mixture needs at least 3 finite offsets, got {u.size}")
    out = np.abs(u) > 0.5 * w
    if x0 is None:
        e0 = float(np.clip(out.mean(), 0.05, 0.95))
        s0 = float(np.sqrt(np.mean(u[out] ** 2))) if out.any() else float(np.std(u)) + 0.5
        x0 = (e0, float(np.clip(s0, *SIGMA_BOUNDS_M)))
    free_s = s_m is None
    starts = [x0, (0.5, 3.0 * float(np.std(u)) + 0.5), (0.1, float(np.std(u)) + 0.1)]
    i_w = 3 if free_s else 2

    def nll(p):
        s = p[2] if free_s else float(s_m)
        ww = p[i_w] if fit_width else w
        return -float(np.sum(mixture_log_pdf(u, ww, p[0], p[1], s, keep_sigma_m)))

    bounds = [EPS_BOUNDS, SIGMA_BOUNDS_M] + ([S_BOUNDS_M] if free_s else []) + ([WIDTH_BOUNDS_M] if fit_width else [])
    best = None
    for e, sg in starts:
        p0 = ([float(np.clip(e, *EPS_BOUNDS)), float(np.clip(sg, *SIGMA_BOUNDS_M))] + ([0.5] if free_s else [])
              + ([float(np.median(w))] if fit_width else []))
        res = optimize.minimize(nll, p0, method="L-BFGS-B", bounds=bounds)
        if best is None or res.fun < best.fun:
            best = res
    s_fit = float(best.x[2]) if free_s else float(s_m)
    w_fit = float(best.x[i_w]) if fit_width else float("nan")
    return Fit(float(best.x[0]), float(best.x[1]), s_fit, -float(best.fun), int(u.size), bool(best.success), w_fit)


def block_bootstrap(u_m, width_m, t_s, *, s_m: float | None, block_s: float, n_boot: int,
                    rng: np.random.Generator) -> np.ndarray:
    """``[n_boot, 3]`` (eps, sigma_off, s) refitted (:func:`fit_mixture`, ``s_m`` as there:
    None fits it too) on resamples of the epochs by whole blocks of ``block_s`` seconds of
    ``t_s`` [N] (non-overlapping blocks drawn with replacement, as many as there are): the
    epochs are correlated at 10 Hz, an i.i.d. bootstrap would understate the spread."""
    u = np.asarray(u_m, float)
    w = np.broadcast_to(np.asarray(width_m, float), u.shape)
    t = np.asarray(t_s, float)
    block = np.floor((t - t.min()) / block_s).astype(int)
    ids = np.unique(block)
    members = [np.flatnonzero(block == b) for b in ids]
    full = fit_mixture(u, w, s_m=s_m)
    out = np.empty((n_boot, 3))
    for i in range(n_boot):
        pick = rng.integers(0, len(ids), len(ids))
        sel = np.concatenate([members[j] for j in pick])
        f = fit_mixture(u[sel], w[sel], s_m=s_m, x0=(full.eps, full.sigma_off_m))
        out[i] = (f.eps, f.sigma_off_m, f.s_m)
    return out


# ------------------------------------------------------------------------ the recording


@dataclass(frozen=True)
class Offsets:
    """The recording against the map, one entry per message ``[N]``: trip time, position
    (network m), speed, direction of travel used (deg, NaN: unknown, both directions),
    the matched lane's id, the signed lateral offset ``u_m`` (positive to the left), the
    lane's width, and the offset to the nearest lane of either direction (``u_any_m``)."""

    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    speed_mps: np.ndarray
    heading_deg: np.ndarray
    lane_id: np.ndarray
    u_m: np.ndarray
    width_m: np.ndarray
    u_any_m: np.ndarray


def travel_direction(t_s, speed_mps, heading_deg, *, min_speed_mps: float, memory_s: float) -> np.ndarray:
    """``[N]`` the direction the filter's heading rule gives a car with this recorded speed
    and heading: the heading while faster than ``min_speed_mps``; when slower, the last
    heading it held after driving for at least ``memory_s``; NaN before it ever did (the
    rule of ``MechanismRunner._headings``, with the recording's heading for the velocity's)."""
    t = np.asarray(t_s, float)
    moving = np.asarray(speed_mps, float) > min_speed_mps
    h = np.asarray(heading_deg, float)
    out = np.full(t.size, np.nan)
    since, known = None, np.nan
    for i in range(t.size):
        if moving[i]:
            since = t[i] if since is None else since
            if t[i] - since >= memory_s - 1e-9:
                known = h[i]
            out[i] = h[i]
        else:
            since = None
            out[i] = known
    return out


def recorded_offsets(scenario_path: str | Path, *, start_s: float | None = None, end_s: float = np.inf,
                     overrides: tuple[str, ...] = ()) -> Offsets:
    """:class:`Offsets` of the scenario's host trip (``[host]``) from ``start_s`` (default
    ``host.start_s``) to ``end_s`` against the scenario's network, with its
    ``estimation.road`` heading rule."""
    from icl_sumo.api import load_scenario
    from icl_sumo.errors import ConfigError
    from icl_sumo.estimation.runner import MechanismRunner
    from icl_sumo.network.build import ensure_network
    from icl_sumo.network.geo import GeoFrame
    from icl_sumo.network.lanes import LaneMap
    from icl_sumo.settings import data_dir, inside
    from icl_sumo.truth.trajectory import project_trip, read_trip

    sc = load_scenario(scenario_path, list(overrides))
    if not sc.host.enabled:
        raise ConfigError(f"{scenario_path}: the scenario has no [host] trajectory to measure")
    net_path = ensure_network(sc.network.name)
    frame = GeoFrame.from_net_file(net_path, sc.network.ground_height_m)
    path = inside(data_dir(), sc.host.trajectory, "host.trajectory", root_name="the data folder (ICL_SUMO_DATA)")
    track = project_trip(read_trip(path, sc.host.trip_id), frame)
    lanes = LaneMap.from_net_cached(net_path)
    m = track.window(sc.host.start_s if start_s is None else start_s, end_s)
    t, x, y, v = track.t_s[m], track.x_m[m], track.y_m[m], track.speed_mps[m]
    road = sc.estimation.road
    if road.use_heading:
        head = travel_direction(t, v, track.heading_deg[m], min_speed_mps=road.heading_min_speed_mps,
                                memory_s=MechanismRunner.HEADING_MEMORY_AFTER_S)
    else:
        head = np.full(t.size, np.nan)
    group = np.arange(t.size)  # each epoch its own group: one direction each
    q = lanes.nearest_grouped(x, y, group, heading_deg=head if np.isfinite(head).any() else None,
                              heading_tol_deg=road.heading_tol_deg)
    q_any = lanes.nearest(x, y)
    lane_id = np.where(q.lane >= 0, lanes.lane_ids[np.maximum(q.lane, 0)], "")
    return Offsets(t, x, y, v, head, lane_id, q.lateral_m, q.width_m, q_any.lateral_m)


# ------------------------------------------------------------------------ the summary


def abs_stats(u_m, width_m) -> dict:
    """RMS, median, p95 of |u|, the mean of u, and the share of epochs outside the lane."""
    u = np.asarray(u_m, float)
    a = np.abs(u)
    return dict(n=int(u.size), rms=float(np.sqrt(np.mean(u ** 2))), median=float(np.median(a)),
                p95=float(np.percentile(a, 95)), mean=float(np.mean(u)),
                outside=float(np.mean(a > 0.5 * np.asarray(width_m, float))))


def parse_floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v.strip()]


def summary(off: Offsets, *, s_m: float, s_grid: list[float], n_boot: int, block_s: float, parts: list[float],
            seed: int) -> tuple[str, list[Fit]]:
    """The markdown summary (module docstring) and the fits at ``s_m`` and with s fitted."""
    u, w, t = off.u_m, off.width_m, off.t_s
    ok = np.isfinite(u)
    u, w, t = u[ok], w[ok], t[ok]
    lines = [f"## Lateral offset of the recorded host from the map ({u.size} epochs, trip time "
             f"{t.min():.1f}-{t.max():.1f} s)", ""]
    st, st_any = abs_stats(u, w), abs_stats(off.u_any_m[ok], w)
    widths = ", ".join(f"{v:g} m ({np.mean(w == v):.0%})" for v in np.unique(w))
    lines += ["| lane matched | RMS |u| m | median m | p95 m | mean u m | outside the lane |", "|---|---|---|---|---|---|",
              f"| nearest of the direction of travel (the filter's rule) | {st['rms']:.2f} | {st['median']:.2f} | "
              f"{st['p95']:.2f} | {st['mean']:+.2f} | {st['outside']:.1%} |",
              f"| nearest of either direction | {st_any['rms']:.2f} | {st_any['median']:.2f} | {st_any['p95']:.2f} | "
              f"{st_any['mean']:+.2f} | {st_any['outside']:.1%} |", "",
              f"Lane widths: {widths}. u > 0: left of the lane's direction. Unknown direction (both directions "
              f"matched): {np.mean(~np.isfinite(off.heading_deg[ok])):.1%} of the epochs.", ""]
    lines += ["### Maximum-likelihood fit per recording noise s", "",
              "| s m | lane width w m | eps | sigma_off m | log-lik | converged |", "|---|---|---|---|---|---|"]
    fits = {}

    def row(f: Fit, s_text: str) -> str:
        w_text = "the map's" if np.isnan(f.width_m) else f"{f.width_m:.2f} (fitted)"
        return f"| {s_text} | {w_text} | {f.eps:.3f} | {f.sigma_off_m:.2f} | {f.log_lik:.1f} | {f.converged} |"

    for s in sorted(set(s_grid) | {s_m}):
        fits[s] = fit_mixture(u, w, s_m=s)
        lines.append(row(fits[s], f"{s:g}"))
    ff = fit_mixture(u, w, s_m=None)
    fw = fit_mixture(u, w, s_m=s_m, fit_width=True)
    lines += [row(ff, f"{ff.s_m:.2f} (fitted)"), row(fw, f"{s_m:g}"), "",
              "The last two rows are diagnostics, not the model: how much smoothing (s) or how wide a lane (w) "
              "the recording's core asks for.", ""]
    from icl_sumo.estimation.config import RoadConfig

    keep = RoadConfig().lane_keeping_sigma_m
    lines += [f"### The filter's model: lane keeping ({keep:g} m, estimation.road.lateral_model = gaussian) with "
              "an off-lane Gaussian", "", "| s m | eps | sigma_off m | log-lik |", "|---|---|---|---|"]
    for s in sorted(set(s_grid) | {s_m}):
        f = fit_mixture(u, w, s_m=s, keep_sigma_m=keep)
        lines.append(f"| {s:g} | {f.eps:.3f} | {f.sigma_off_m:.2f} | {f.log_lik:.1f} |")
    fk = fit_mixture(u, w, s_m=None, keep_sigma_m=keep)
    lines += [f"| {fk.s_m:.2f} (fitted) | **{fk.eps:.3f}** | **{fk.sigma_off_m:.2f}** | {fk.log_lik:.1f} |", "",
              "With s fitted, s is the recording's own position error (a consumer receiver's, metres) and the "
              "stretch-long offsets of a chord map on straights; eps and sigma_off are the tail beyond it "
              "(the bends and the turn where the map's chords leave the street): the defaults of "
              "estimation.road.off_lane_weight and off_lane_sigma_m.", ""]
    main = fits[s_m]
    n_blocks = len(np.unique(np.floor((t - t.min()) / block_s)))
    lines += [f"### Uncertainty: block bootstrap ({n_boot} resamples of {n_blocks} blocks of {block_s:g} s, seed {seed})",
              "", "The 10 Hz epochs are correlated (the offsets hold for tens of seconds on a stretch of road): the "
              "resamples draw whole blocks, so the spread counts blocks, not epochs.", "",
              "| s m | eps (sd; 95 %) | sigma_off m (sd; 95 %) | s m (sd; 95 %) |", "|---|---|---|---|"]
    for k, (s_fit, f) in enumerate(((s_m, main), (None, ff))):
        boot = block_bootstrap(u, w, t, s_m=s_fit, block_s=block_s, n_boot=n_boot, rng=np.random.default_rng(seed + k))
        lo, hi = np.percentile(boot, [2.5, 97.5], axis=0)
        sd = boot.std(axis=0, ddof=1)
        cell = lambda j, v: f"**{v:.3g}** ({sd[j]:.2g}; {lo[j]:.3g}-{hi[j]:.3g})"  # noqa: E731
        s_cell = f"{s_m:g} (given)" if s_fit is not None else cell(2, f.s_m)
        lines.append(f"| {s_m:g} | {cell(0, f.eps)} | {cell(1, f.sigma_off_m)} | {s_cell} |" if s_fit is not None
                     else f"| fitted | {cell(0, f.eps)} | {cell(1, f.sigma_off_m)} | {s_cell} |")
    lines.append("")
    qe = np.quantile(np.abs(u), QUANTILES)
    models = [(f"model, s = {s_m:g} m", main), (f"model, s = {ff.s_m:.2f} m (fitted)", ff)]
    qm = [mixture_abs_quantiles(QUANTILES, w, f.eps, f.sigma_off_m, f.s_m) for _, f in models]
    lines += ["| quantile of abs(u) (m) | recording | " + " | ".join(name for name, _ in models) + " |",
              "|---|---|" + "---|" * len(models)]
    lines += [f"| {q:.2f} | {a:.2f} | " + " | ".join(f"{m[i]:.2f}" for m in qm) + " |"
              for i, (q, a) in enumerate(zip(QUANTILES, qe))]
    half = np.array([0.5 * np.median(w)])
    outs = ", ".join(f"{name} {1.0 - float(mixture_abs_cdf(half, w, f.eps, f.sigma_off_m, f.s_m)[0]):.1%}"
                     for name, f in models)
    lines += ["", f"Share outside the lane (abs(u) > w/2): recording {st['outside']:.1%}, {outs}.", ""]
    if len(parts) >= 2:
        lines += [f"### Per part of the trip (s = {s_m:g} m; no bootstrap)", "",
                  "| trip time s | epochs | RMS abs(u) m | median m | p95 m | mean u m | outside | eps | sigma_off m |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for a, b in zip(parts[:-1], parts[1:]):
            sel = (t >= a) & (t < b)
            if sel.sum() < 10:
                continue
            ps = abs_stats(u[sel], w[sel])
            pf = fit_mixture(u[sel], w[sel], s_m=s_m)
            lines.append(f"| {a:g}-{b:g} | {ps['n']} | {ps['rms']:.2f} | {ps['median']:.2f} | {ps['p95']:.2f} | "
                         f"{ps['mean']:+.2f} | {ps['outside']:.0%} | {pf.eps:.3f} | {pf.sigma_off_m:.2f} |")
        lines.append("")
    return "\n".join(lines), [main, ff]


def figure(off: Offsets, fits: list[Fit], path: Path) -> None:
    """Histogram of u (density, log y) with the fitted densities at the median width."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    u = off.u_m[np.isfinite(off.u_m)]
    w = float(np.median(off.width_m[np.isfinite(off.width_m)]))
    fig, ax = plt.subplots(figsize=(7, 4))
    lim = max(20.0, float(np.abs(u).max()) + 1.0)
    ax.hist(u, bins=np.arange(-lim, lim + 0.5, 0.5), density=True, color="0.7", label="recording (10 Hz epochs)")
    g = np.linspace(-lim, lim, 2001)
    for k, fit in enumerate(fits):
        ax.plot(g, np.exp(mixture_log_pdf(g, w, fit.eps, fit.sigma_off_m, fit.s_m)), f"C{3 + k}",
                label=f"fit: eps={fit.eps:.2f}, sigma_off={fit.sigma_off_m:.1f} m, s={fit.s_m:.2g} m, w={w:g} m")
    ax.set_yscale("log")
    ax.set_ylim(1e-4, 3.0)  # room for the legend above the histogram
    ax.set_xlabel("lateral offset u from the matched lane's centre line [m] (+ left)")
    ax.set_ylabel("density [1/m]")
    ax.legend(fontsize=8, loc="upper left", framealpha=0.9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default=str(Path(__file__).resolve().parents[1] / "scenarios" / "host_rush_hour"))
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="scenario overrides (e.g. estimation.road.heading_tol_deg=45)")
    ap.add_argument("--start-s", type=float, default=None, help="trip time to start at (default host.start_s)")
    ap.add_argument("--s-m", type=float, default=0.5, help="the recording's noise of the main fit (m)")
    ap.add_argument("--s-grid", default="0,0.3,0.5,1", help="noises to fit at (m, comma-separated)")
    ap.add_argument("--boot", type=int, default=500, help="bootstrap resamples")
    ap.add_argument("--block-s", type=float, default=10.0, help="bootstrap block length (s)")
    ap.add_argument("--parts", default="63,115,135,185,210",
                    help="trip-time edges of the parts (s; '' for none); the default's parts of trip 1158355: the "
                         "straight run south, the bend near y = 8,100 m, the straight run SSW, the final right turn")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--png", type=Path, default=None, help="write the histogram with the fitted density here")
    ap.add_argument("--csv", type=Path, default=None, help="write the per-epoch offsets here")
    args = ap.parse_args(argv)
    off = recorded_offsets(args.scenario, start_s=args.start_s, overrides=tuple(args.set))
    text, fits = summary(off, s_m=args.s_m, s_grid=parse_floats(args.s_grid), n_boot=args.boot, block_s=args.block_s,
                        parts=parse_floats(args.parts), seed=args.seed)
    print(text)
    if args.csv is not None:
        import pandas as pd

        pd.DataFrame(dict(t_s=off.t_s, x_m=off.x_m, y_m=off.y_m, speed_mps=off.speed_mps, heading_deg=off.heading_deg,
                          lane_id=off.lane_id, u_m=off.u_m, width_m=off.width_m, u_any_m=off.u_any_m)
                     ).to_csv(args.csv, index=False)
    if args.png is not None:
        figure(off, fits, args.png)
        print(f"figure: {args.png}")


if __name__ == "__main__":
    main()
