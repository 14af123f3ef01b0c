"""Figures of a run (matplotlib, Agg backend), made from its ``vehicles.csv``.

- ``error_cdf.png``: CDF of the horizontal error per mechanism (all vehicles, all steps);
- ``error_time.png``: horizontal error over time for a few vehicles, raw and corrected;
- ``error_scatter.png``: error scatter, north vs east, of one vehicle per mechanism
  (network x/y errors rotated into the local east/north frame by the GeoFrame: the UTM
  grid is turned ~1.9 deg from true north in Ann Arbor);
- ``agreement.png``: per filter mechanism over time, the spread across vehicles of the
  position-domain common-error estimates and their RMSE against the truth;
- ``dsrc_pdr.png``: the measured packet delivery ratio by distance (95 % intervals)
  against the configured curve;
- ``consistency.png``: per mechanism over time, the share of vehicles whose truth lies
  inside their 95 % ellipse (0.95 when the covariances are honest) and the median NEES;
- ``calibration.png``: per mechanism, the coverage of its ellipses against their nominal
  level (a reliability diagram) and the NEES histogram against the chi2(2) density;
- ``host_track.png``: a replayed host's recorded track and SUMO's positions of it over
  the network's lanes (runs with a ``[host]``).

Every figure built from an OSM-derived network carries the OSM attribution.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..constants import OSM_ATTRIBUTION
from .summary import error_columns

ATTRIBUTION = f"network: {OSM_ATTRIBUTION}"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, png: Path) -> Path:
    """Attribution in the corner, tight layout, write, close."""
    fig.text(0.99, 0.005, ATTRIBUTION, ha="right", va="bottom", fontsize=6, color="0.4")
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
    return png


def _mechanisms(columns) -> list[str]:
    return [c[: -len("_err_m")] for c in error_columns(columns)]


def _read(vehicles_csv: Path) -> pd.DataFrame:
    header = pd.read_csv(vehicles_csv, nrows=0).columns
    mechs = _mechanisms(header)
    cols = ["t_s", "vehicle_id", "x_m", "y_m"]
    for m in mechs:
        cols += [f"{m}_err_m"] + [c for c in (f"{m}_x_m", f"{m}_y_m", f"{m}_nees") if c in header]
    return pd.read_csv(vehicles_csv, usecols=cols, dtype={"vehicle_id": str})


def plot_error_cdf(table: pd.DataFrame, png: Path, title: str = "") -> Path:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    right = 0.0
    for m in _mechanisms(table.columns):
        e = np.sort(table[f"{m}_err_m"].dropna().to_numpy())
        if e.size == 0:
            continue
        ax.plot(e, np.arange(1, e.size + 1) / e.size,
                label=f"{m} (RMSE {np.sqrt(np.mean(e**2)):.2f} m, p95 {np.percentile(e, 95):.2f} m)")
        right = max(right, float(np.percentile(e, 99.5)))
    if right > 0:
        ax.set_xlim(0, 1.15 * right)  # the last half percent would squeeze the curves
    ax.set_xlabel("horizontal error [m]")
    ax.set_ylabel("cumulative share of vehicle-epochs")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(title or "Horizontal error CDF per mechanism")
    return _save(plt, fig, png)


def _longest_vehicles(table: pd.DataFrame, n: int) -> list[str]:
    counts = table.groupby("vehicle_id").size().sort_values(ascending=False, kind="stable")
    return list(counts.index[:n])


def plot_error_time(table: pd.DataFrame, png: Path, n_vehicles: int = 3, title: str = "") -> Path:
    plt = _pyplot()
    mechs = _mechanisms(table.columns)
    vids = _longest_vehicles(table, n_vehicles)
    fig, axes = plt.subplots(len(vids), 1, figsize=(7.0, 2.2 * max(1, len(vids)) + 0.6), dpi=120,
                             sharex=True, squeeze=False)
    for ax, vid in zip(axes[:, 0], vids):
        g = table[table["vehicle_id"] == vid]
        for m in mechs:
            ax.plot(g["t_s"], g[f"{m}_err_m"], lw=1.0, label=m)
        ax.set_ylabel("error [m]")
        ax.set_title(f"vehicle {vid}", fontsize=9)
        ax.grid(alpha=0.3)
        ax.set_ylim(bottom=0)
    axes[0, 0].legend(loc="upper right", fontsize=8, ncol=len(mechs))
    axes[-1, 0].set_xlabel("simulation time [s]")
    fig.suptitle(title or "Horizontal error over time")
    return _save(plt, fig, png)


def plot_error_scatter(table: pd.DataFrame, png: Path, frame=None, title: str = "") -> Path:
    """Error scatter of the vehicle with the most rows; east/north if a GeoFrame is given."""
    plt = _pyplot()
    mechs = [m for m in _mechanisms(table.columns) if f"{m}_x_m" in table.columns]
    vids = _longest_vehicles(table, 1)
    fig, ax = plt.subplots(figsize=(5.2, 5.2), dpi=120)
    axis = ("east", "north") if frame is not None else ("network x (~east)", "network y (~north)")
    if vids:
        g = table[table["vehicle_id"] == vids[0]]
        inv = np.linalg.inv(frame.en_to_xy_jacobian(g["x_m"].to_numpy(), g["y_m"].to_numpy())) if frame else None
        for m in mechs:
            d = np.stack([g[f"{m}_x_m"] - g["x_m"], g[f"{m}_y_m"] - g["y_m"]], axis=-1)
            if inv is not None:
                d = np.einsum("nij,nj->ni", inv, d)
            ax.scatter(d[:, 0], d[:, 1], s=3, alpha=0.5, label=m)
        ax.set_title(title or f"Error scatter, vehicle {vids[0]}", fontsize=10)
    ax.axhline(0, color="0.5", lw=0.5)
    ax.axvline(0, color="0.5", lw=0.5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(f"error {axis[0]} [m]")
    ax.set_ylabel(f"error {axis[1]} [m]")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", markerscale=3)
    return _save(plt, fig, png)


def plot_agreement(agreement: pd.DataFrame, png: Path, title: str = "") -> Path:
    """Spread across vehicles and RMSE against the truth of the position-domain common-error
    estimates, over time, one line per filter mechanism."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(7.0, 5.2), dpi=120, sharex=True)
    for mech, g in agreement.groupby("mechanism", sort=False):
        axes[0].plot(g["t_s"], g["spread_m"], lw=1.0, label=str(mech))
        axes[1].plot(g["t_s"], g["common_rmse_m"], lw=1.0, label=str(mech))
    axes[0].set_ylabel("spread across vehicles [m]")
    axes[1].set_ylabel("RMSE against truth [m]")
    axes[1].set_xlabel("simulation time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.set_ylim(bottom=0)
    axes[0].legend(fontsize=8, ncol=3)
    fig.suptitle(title or "Agreement of the common-error estimates (position domain, G_i c_i)", fontsize=10)
    return _save(plt, fig, png)


def plot_consistency(table: pd.DataFrame, png: Path, n_bins: int = 40, title: str = "") -> Path:
    """Coverage of the 95 % ellipse and median NEES over time (``n_bins`` time bins), one
    line per mechanism with ``<mech>_nees`` (epochs without a covariance left out)."""
    from .summary import NEES_95

    plt = _pyplot()
    t = table["t_s"].to_numpy(float)
    edges = np.linspace(t.min(), t.max() + 1e-9, n_bins + 1) if t.size else np.zeros(2)
    mid = 0.5 * (edges[:-1] + edges[1:])
    b = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, n_bins - 1)
    fig, axes = plt.subplots(2, 1, figsize=(7.0, 5.2), dpi=120, sharex=True)
    for mech in _mechanisms(table.columns):
        col = f"{mech}_nees"
        if col not in table.columns:
            continue
        v = table[col].to_numpy(float)
        ok = np.isfinite(v)
        frame = pd.DataFrame({"bin": b[ok], "inside": v[ok] <= NEES_95, "nees": v[ok]}).groupby("bin")
        cov, med = frame["inside"].mean(), frame["nees"].median()
        axes[0].plot(mid[cov.index], cov.to_numpy(), lw=1.0, label=mech)
        axes[1].plot(mid[med.index], med.to_numpy(), lw=1.0, label=mech)
    axes[0].axhline(0.95, color="0.3", ls="--", lw=0.8)
    axes[1].axhline(2.0 * np.log(2.0), color="0.3", ls="--", lw=0.8)  # the median of chi2(2)
    axes[0].set_ylabel("truth inside 95 % ellipse")
    axes[0].set_ylim(0, 1.02)
    axes[1].set_ylabel("median NEES (honest: 1.39)")
    axes[1].set_yscale("log")
    axes[1].set_xlabel("simulation time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=3)
    fig.suptitle(title or "Consistency of the reported covariances", fontsize=10)
    return _save(plt, fig, png)


#: The nominal levels of the reliability diagram of :func:`plot_calibration`.
CALIBRATION_LEVELS = np.r_[np.arange(1, 20) / 20, 0.99]


def calibration_curve(nees: np.ndarray, levels=CALIBRATION_LEVELS) -> np.ndarray:
    """The empirical coverage of the ellipses of each of ``levels`` (shape (L,)): the share
    of the finite ``nees`` (shape (N,)) at or below the chi2(2) quantile of the level; NaN
    at every level without a finite value. Honest covariances give ``levels`` back."""
    from .summary import nees_quantile

    v = np.asarray(nees, dtype=float)
    v = np.sort(v[np.isfinite(v)])
    if v.size == 0:
        return np.full(len(levels), np.nan)
    return np.searchsorted(v, nees_quantile(levels), side="right") / v.size


def plot_calibration(table: pd.DataFrame, png: Path, n_bins: int = 48, title: str = "") -> Path:
    """Calibration of the reported covariances, one line per mechanism with ``<mech>_nees``
    (all vehicles and epochs; epochs without a covariance left out).

    Left: the empirical coverage of the ellipses against their nominal level, 0.05 .. 0.99
    (:func:`calibration_curve`; on the diagonal when honest, above it when the ellipses are
    too wide, below when too narrow). Right: the NEES histogram over ``n_bins`` log-spaced
    bins, as a density per unit ln NEES (``x f(x)``, so that areas read off a log axis),
    against that of chi2(2), ``x exp(-x / 2) / 2``; the bins span at least 0.01 .. 30 and
    the finite positive NEES between their 0.1 and 99.9 % quantiles (values beyond are
    left out of the histogram, not of the coverage)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10.0, 4.4), dpi=120)
    mechs = [m for m in _mechanisms(table.columns) if f"{m}_nees" in table.columns]
    values = {m: table[f"{m}_nees"].to_numpy(float) for m in mechs}
    values = {m: v[np.isfinite(v)] for m, v in values.items()}
    values = {m: v for m, v in values.items() if v.size}
    positive = np.concatenate([v[v > 0] for v in values.values()] or [np.zeros(0)])
    lo, hi = 1e-2, 30.0
    if positive.size:
        lo = min(lo, float(np.quantile(positive, 0.001)))
        hi = max(hi, float(np.quantile(positive, 0.999)))
    edges = np.geomspace(lo, hi, n_bins + 1)
    width = np.diff(np.log(edges))
    for k, (mech, v) in enumerate(values.items()):
        colour = f"C{k % 10}"
        axes[0].plot(CALIBRATION_LEVELS, calibration_curve(v), "o-", ms=3, lw=1.2, color=colour,
                     label=f"{mech} (n {v.size:,})")
        counts, _ = np.histogram(v, bins=edges)
        axes[1].stairs(counts / (v.size * width), edges, lw=1.2, color=colour, label=mech)
    axes[0].plot([0, 1], [0, 1], color="0.3", ls="--", lw=0.8, label="honest")
    axes[0].set_xlim(0, 1)
    axes[0].set_ylim(0, 1.02)
    axes[0].set_aspect("equal")
    axes[0].set_xlabel("nominal level of the ellipse")
    axes[0].set_ylabel("share of the truth inside it")
    axes[0].set_title("coverage (above the diagonal: too wide, below: too narrow)", fontsize=9)
    axes[0].legend(fontsize=7, loc="best")
    x = np.geomspace(edges[0], edges[-1], 400)
    axes[1].plot(x, 0.5 * x * np.exp(-0.5 * x), color="0.2", ls="--", lw=1.0, label="chi2(2), honest")
    axes[1].set_xscale("log")
    axes[1].set_xlim(edges[0], edges[-1])
    axes[1].set_ylim(bottom=0)
    axes[1].set_xlabel("NEES (log scale)")
    axes[1].set_ylabel("density per unit ln NEES")
    axes[1].set_title("NEES histogram (right of chi2(2): too narrow, left: too wide)", fontsize=9)
    axes[1].legend(fontsize=7)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(title or "Calibration of the reported covariances", fontsize=10)
    return _save(plt, fig, png)


def plot_pdr(dsrc: pd.DataFrame, png: Path, title: str = "") -> Path:
    """Measured PDR per distance bin with its 95 % Clopper-Pearson interval, against the
    configured PDR (the mean of the curve over the bin's attempts)."""
    plt = _pyplot()
    d = dsrc[dsrc["attempted"] > 0]
    mid = 0.5 * (d["distance_lo_m"] + d["distance_hi_m"])
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    ax.errorbar(mid, d["measured_pdr"], yerr=[d["measured_pdr"] - d["ci95_lo"], d["ci95_hi"] - d["measured_pdr"]],
                fmt="o", ms=3, capsize=2, label="measured (95 % interval)")
    ax.plot(mid, d["configured_pdr"], "-", lw=1.5, label="configured")
    ax.set_xlabel("distance between sender and receiver [m]")
    ax.set_ylabel("packet delivery ratio")
    ax.set_ylim(0, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title or f"DSRC delivery: {int(d['delivered'].sum()):,} of {int(d['attempted'].sum()):,} packets",
                 fontsize=10)
    return _save(plt, fig, png)


def plot_host_track(host: pd.DataFrame, net_path: Path, png: Path, margin_m: float = 150.0) -> Path:
    """The replayed host (``host.csv``) over the network's lanes: its recorded track and
    SUMO's positions of it after each move, cut to the track plus ``margin_m``."""
    from ..network.info import draw_lanes

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 6.4), dpi=130)
    draw_lanes(ax, net_path, linewidth=0.5, color="0.6")
    ax.plot(host["recorded_x_m"], host["recorded_y_m"], "-", color="tab:blue", lw=1.6, label="recorded (Safety Pilot)")
    ax.plot(host["sumo_x_m"], host["sumo_y_m"], ".", color="tab:red", ms=1.5, label="SUMO (after moveToXY)")
    ax.plot(host["recorded_x_m"].iloc[:1], host["recorded_y_m"].iloc[:1], "o", color="tab:blue", label="start")
    xs = np.r_[host["recorded_x_m"], host["sumo_x_m"]]
    ys = np.r_[host["recorded_y_m"], host["sumo_y_m"]]
    ax.set_xlim(xs.min() - margin_m, xs.max() + margin_m)
    ax.set_ylim(ys.min() - margin_m, ys.max() + margin_m)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    d = host["distance_m"]
    ax.set_title(f"host track: SUMO vs recorded, mean {d.mean():.1f} m, p95 {np.percentile(d, 95):.1f} m, "
                 f"max {d.max():.1f} m", fontsize=9)
    ax.legend(loc="best", fontsize=7)
    return _save(plt, fig, png)


def run_figures(run_dir: Path, frame=None, net_path: Path | None = None) -> list[Path]:
    """All figures of a run folder; returns the files written (none without error columns).

    ``frame``: the network's GeoFrame, for east/north errors in the scatter; ``net_path``:
    the network, for ``host_track.png`` when the run has a ``host.csv``.
    """
    run_dir = Path(run_dir)
    out = []
    if net_path is not None and (run_dir / "host.csv").is_file():
        host = pd.read_csv(run_dir / "host.csv")
        if not host.empty:
            out.append(plot_host_track(host, net_path, run_dir / "host_track.png"))
    table = _read(run_dir / "vehicles.csv")
    if table.empty or not _mechanisms(table.columns):
        return out
    out += [
        plot_error_cdf(table, run_dir / "error_cdf.png"),
        plot_error_time(table, run_dir / "error_time.png"),
        plot_error_scatter(table, run_dir / "error_scatter.png", frame),
    ]
    if any(c.endswith("_nees") for c in table.columns):
        out.append(plot_consistency(table, run_dir / "consistency.png"))
        out.append(plot_calibration(table, run_dir / "calibration.png"))
    if (run_dir / "agreement.csv").is_file():
        agreement = pd.read_csv(run_dir / "agreement.csv")
        if not agreement.empty:
            out.append(plot_agreement(agreement, run_dir / "agreement.png"))
    if (run_dir / "dsrc.csv").is_file():
        dsrc = pd.read_csv(run_dir / "dsrc.csv")
        if dsrc["attempted"].sum() > 0:
            out.append(plot_pdr(dsrc, run_dir / "dsrc_pdr.png"))
    return out


def setting_column(key: str) -> str:
    """The table column of a grid setting: ``penetration`` for ``traffic.penetration`` (the
    column of the earliest sweeps), else the full key."""
    return "penetration" if key == "traffic.penetration" else key


def plot_grid(ci: pd.DataFrame, keys, png: Path, statistic: str = "rmse_m") -> Path:
    """A sweep's ``statistic`` per mechanism against the first grid setting (mean over
    seeds, bars: the 95 % t-interval over seeds, :func:`icl_sumo.experiment.analysis.seed_intervals`),
    one panel per combination of the other settings."""
    plt = _pyplot()
    cols = [setting_column(k) for k in keys]
    d = ci[ci["statistic"] == statistic]
    x_col, rest = cols[0], cols[1:]
    panels = [((), d)] if not rest else list(d.groupby(rest, sort=True, dropna=False))
    n = len(panels)
    ncol = min(n, 3)
    nrow = (n + ncol - 1) // ncol
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 3.8 * nrow), dpi=110, squeeze=False)
    numeric = pd.api.types.is_numeric_dtype(d[x_col])
    for ax, (key, g) in zip(axes.ravel(), panels):
        for mech, m in g.groupby("mechanism", sort=False):
            m = m.sort_values(x_col) if numeric else m
            x = m[x_col].to_numpy(float) if numeric else np.arange(len(m))
            y = m["mean"].to_numpy(float)
            err = np.vstack([y - m["ci_low"].to_numpy(float), m["ci_high"].to_numpy(float) - y])
            ax.errorbar(x, y, yerr=np.nan_to_num(err), marker="o", capsize=3, label=str(mech))
            if not numeric:
                ax.set_xticks(x, [str(v) for v in m[x_col]], rotation=20, fontsize=8)
        key = key if isinstance(key, tuple) else (key,)
        ax.set_title(", ".join(f"{c} = {v}" for c, v in zip(rest, key)) or "", fontsize=9)
        ax.set_xlabel(x_col)
        ax.set_ylabel(statistic.replace("_m", " [m]").replace("_pct", " [%]"))
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    fig.suptitle(f"{statistic} per mechanism: mean over seeds, bars = 95 % t-interval over seeds", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.06 / nrow))  # room for the title
    return _save(plt, fig, png)


def plot_sweep(table: pd.DataFrame, png: Path, paired: pd.DataFrame | None = None) -> Path:
    """RMSE against penetration rate per mechanism: mean over seeds, bars = min..max;
    with ``paired`` (:func:`icl_sumo.experiment.sweep.collect_paired`) also, dashed, the
    RMSE of the vehicles connected at the lowest rate."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    colours = {}
    for mech, g in table.groupby("mechanism", sort=False):
        stats = g.groupby("penetration")["rmse_m"].agg(["mean", "min", "max"]).sort_index()
        x = stats.index.to_numpy(float)
        line = ax.errorbar(x, stats["mean"], yerr=[stats["mean"] - stats["min"], stats["max"] - stats["mean"]],
                           marker="o", capsize=3, label=str(mech))
        colours[mech] = line[0].get_color()
    if paired is not None and not paired.empty and paired["penetration"].nunique() > 1:
        for mech, g in paired.groupby("mechanism", sort=False):
            m = g.groupby("penetration")["rmse_m"].mean().sort_index()
            ax.plot(m.index.to_numpy(float), m.to_numpy(), ls="--", marker=".", color=colours.get(mech),
                    label=f"{mech}, same vehicles")
    ax.set_xlabel("penetration rate (share of vehicles connected)")
    ax.set_ylabel("horizontal RMSE [m]")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Localization error against penetration rate (mean over seeds, min-max bars;\n"
                 "dashed: the vehicles connected at the lowest rate)", fontsize=9)
    return _save(plt, fig, png)


def vehicle_mean_errors(table: pd.DataFrame, mechanism: str) -> pd.Series:
    """Each vehicle's mean horizontal error of ``mechanism`` over its recorded epochs [m]."""
    return table.groupby("vehicle_id")[f"{mechanism}_err_m"].mean()


def plot_error_map(table: pd.DataFrame, lanes, out, mechanisms, *, margin_m: float = 40.0,
                   max_points_per_vehicle: int = 400, title: str = ""):
    """Where each connected vehicle drove, coloured by its mean error: one panel per mechanism.

    ``table``: rows of ``vehicles.csv`` (``vehicle_id``, true ``x_m``, ``y_m``,
    ``<mechanism>_err_m``); ``lanes``: the network's lane shapes
    (:func:`icl_sumo.network.info.lane_polylines`), drawn light grey, or None; ``out``: a
    path or a binary file object the PNG goes to (as ``savefig`` takes it);
    ``mechanisms``: the panels, e.g. ``["raw", "icl"]``. Every recorded position is a dot
    (at most ``max_points_per_vehicle`` per vehicle, evenly spaced) in the colour of that
    vehicle's mean error (:func:`vehicle_mean_errors`) on one colour scale shared by the
    panels, with a colour bar in metres, and its last position a larger dot ringed in
    black (a standing vehicle is that dot); the view is the vehicles' extent plus
    ``margin_m``. Returns ``out``.
    """
    from matplotlib.collections import LineCollection

    plt = _pyplot()
    pts = _thinned_positions(table, max_points_per_vehicle)
    last = table.groupby("vehicle_id", sort=False)[["x_m", "y_m"]].last().reset_index()
    means = {m: vehicle_mean_errors(table, m) for m in mechanisms}
    vmax = max(float(np.nanmax(s.to_numpy(float))) for s in means.values()) if len(pts) else 1.0
    vmax = vmax if np.isfinite(vmax) and vmax > 0 else 1.0
    x0, x1, y0, y1 = _extent(pts["x_m"].to_numpy(float), pts["y_m"].to_numpy(float), margin_m)
    fig, axes = plt.subplots(1, len(mechanisms), figsize=(5.2 * len(mechanisms) + 1.2, 5.4), dpi=110, squeeze=False,
                             layout="constrained")
    end_size = float(np.clip(1500.0 / max(len(last), 1), 10.0, 46.0))  # smaller ends when many vehicles
    dots = None
    for i, (ax, mech) in enumerate(zip(axes.ravel(), mechanisms)):
        if lanes:
            ax.add_collection(LineCollection(lanes, linewidths=0.7, colors="0.78", zorder=1))
        colour = pts["vehicle_id"].map(means[mech]).to_numpy(float)
        order = np.argsort(colour, kind="stable")  # the largest errors drawn last, on top
        dots = ax.scatter(pts["x_m"].to_numpy(float)[order], pts["y_m"].to_numpy(float)[order], c=colour[order],
                          s=min(10.0, end_size / 2), cmap="viridis", vmin=0.0, vmax=vmax, linewidths=0, zorder=2)
        ax.scatter(last["x_m"], last["y_m"], c=last["vehicle_id"].map(means[mech]).to_numpy(float), s=end_size,
                   cmap="viridis", vmin=0.0, vmax=vmax, edgecolors="k", linewidths=0.6, zorder=3)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x (m)")
        if i == 0:
            ax.set_ylabel("y (m)")
        overall = float(np.nanmean(means[mech].to_numpy(float))) if len(means[mech]) else float("nan")
        ax.set_title(f"{mech}: vehicles' mean error (mean {overall:.2f} m)", fontsize=10)
        ax.grid(alpha=0.2)
    if dots is not None:
        fig.colorbar(dots, ax=axes.ravel().tolist(), shrink=0.9, label="vehicle's mean horizontal error [m]")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.text(0.99, 0.005, ATTRIBUTION, ha="right", va="bottom", fontsize=6, color="0.4")
    fig.savefig(out)
    plt.close(fig)
    return out


def _thinned_positions(table: pd.DataFrame, per_vehicle: int) -> pd.DataFrame:
    """At most ``per_vehicle`` evenly spaced rows of each vehicle (its true x_m, y_m)."""
    d = table[["vehicle_id", "x_m", "y_m"]]
    rank = d.groupby("vehicle_id").cumcount()
    count = d.groupby("vehicle_id")["x_m"].transform("size")
    step = np.maximum(1, np.ceil(count / per_vehicle)).astype(int)
    return d[(rank % step) == 0]


def _extent(x: np.ndarray, y: np.ndarray, margin_m: float) -> tuple[float, float, float, float]:
    """The points' bounding box plus ``margin_m`` (and at least 100 m wide and high)."""
    if len(x) == 0:
        return 0.0, 100.0, 0.0, 100.0
    cx, cy = (x.min() + x.max()) / 2, (y.min() + y.max()) / 2
    hw = max((x.max() - x.min()) / 2 + margin_m, 50.0)
    hh = max((y.max() - y.min()) / 2 + margin_m, 50.0)
    return cx - hw, cx + hw, cy - hh, cy + hh


def _axis_label(stat: str) -> str:
    """``rmse_m`` -> ``rmse [m]``, ``reduction_pct`` -> ``reduction [%]`` (suffixes only)."""
    for suffix, unit in (("_m", " [m]"), ("_pct", " [%]")):
        if stat.endswith(suffix):
            return stat[: -len(suffix)] + unit
    return stat


def plot_study(ci: pd.DataFrame, x: str | None, statistics, png: Path, labels=None, title: str = "",
               zero_line: bool = False) -> Path:
    """A study's statistics (one panel each) per arm and mechanism: mean over seeds with the
    95 % t-interval as bars (:func:`icl_sumo.experiment.analysis.seed_intervals`).

    With ``x`` (a grid setting) the lines run against it; an arm without that setting is
    drawn as a horizontal line with its interval as a band (e.g. varmin weights beside
    constant alphas). Without ``x`` every cell is a point on a categorical axis.
    """
    plt = _pyplot()
    labels = labels or {}
    x_col = None if x is None else setting_column(x)
    stats_ = [s for s in statistics if s in set(ci["statistic"])]
    n = max(1, len(stats_))
    ncol = min(n, 3)
    nrow = (n + ncol - 1) // ncol
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.4 * ncol, 4.0 * nrow), dpi=110, squeeze=False)
    multi_arm = ci["arm"].nunique() > 1
    colours = {m: f"C{k % 10}" for k, m in enumerate(dict.fromkeys(ci["mechanism"]))}
    styles = {a: ("-", "--", ":", "-.")[k % 4] for k, a in enumerate(dict.fromkeys(ci["arm"]))}
    setting_cols = [c for c in ci.columns if c not in ("arm", "mechanism", "statistic", "mean", "ci_low", "ci_high",
                                                       "sd", "n_seeds", "interval", "paired")]
    for ax, stat in zip(axes.ravel(), stats_):
        d = ci[ci["statistic"] == stat]
        if x_col is None:
            cells = d[["arm", *setting_cols]].apply(
                lambda r: ", ".join(str(v) for v in r if not (isinstance(v, float) and np.isnan(v))), axis=1)
            order = list(dict.fromkeys(cells))
            groups = list(d.assign(_cell=cells).groupby("mechanism", sort=False))
            for j, (mech, m) in enumerate(groups):
                pos = np.array([order.index(c) for c in m["_cell"]]) + (j - (len(groups) - 1) / 2) * 0.08
                y = m["mean"].to_numpy(float)
                err = np.vstack([y - m["ci_low"].to_numpy(float), m["ci_high"].to_numpy(float) - y])
                ax.errorbar(pos, y, yerr=np.nan_to_num(err), fmt="o", capsize=3, label=labels.get(mech, mech))
            ax.set_xticks(range(len(order)), order, rotation=25, fontsize=7, ha="right")
        else:
            xs = pd.to_numeric(d[x_col], errors="coerce")
            lo_x, hi_x = (float(xs.min()), float(xs.max())) if xs.notna().any() else (0.0, 1.0)
            # the arms are named when some mechanism is drawn in more than one of them
            tag = multi_arm and d.groupby("mechanism")["arm"].nunique().max() > 1
            others = [c for c in setting_cols if c != x_col]  # one line per cell of the other settings
            for key, m in d.groupby(["arm", "mechanism", *others], sort=False, dropna=False):
                arm, mech, rest = key[0], key[1], key[2:]
                rest_text = ", ".join(f"{c} {v}" for c, v in zip(others, rest)
                                      if not (isinstance(v, float) and np.isnan(v)))
                name = labels.get(mech, mech) + (f" ({arm})" if tag else "") + (f" [{rest_text}]" if rest_text else "")
                colour = colours[mech]
                style = styles[arm]
                mx = pd.to_numeric(m[x_col], errors="coerce")
                if mx.notna().any():
                    m = m.assign(_x=mx).sort_values("_x")
                    y = m["mean"].to_numpy(float)
                    err = np.vstack([y - m["ci_low"].to_numpy(float), m["ci_high"].to_numpy(float) - y])
                    ax.errorbar(m["_x"].to_numpy(float), y, yerr=np.nan_to_num(err), marker="o", capsize=3,
                                label=name, color=colour, ls=style)
                else:  # an arm without the x setting: its value across the axis, its interval as a band
                    for _, r in m.iterrows():
                        ax.axhline(r["mean"], ls="--", lw=1.2, label=name, color=colour)
                        if np.isfinite(r["ci_low"]):
                            ax.axhspan(r["ci_low"], r["ci_high"], color=colour, alpha=0.12)
            ax.set_xlim(lo_x - 0.05 * (hi_x - lo_x or 1), hi_x + 0.05 * (hi_x - lo_x or 1))
            ax.set_xlabel(x_col)
        ax.set_ylabel(_axis_label(stat))
        if zero_line:
            ax.axhline(0.0, color="black", lw=0.8)
        elif (d["mean"] >= 0).all():  # a size (an error, a count, a share): no room below zero
            ax.set_ylim(bottom=0)
        ax.set_title(stat, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in axes.ravel()[len(stats_):]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.06 / nrow) if title else None)
    return _save(plt, fig, png)


def cost_points(ci: pd.DataFrame, keys, statistic: str = "rmse_m") -> pd.DataFrame:
    """One row per cell and filter mechanism: ``ci``'s rows of ``statistic`` with the cell's
    mean ``wall_per_sim_s`` (mechanism ``run``) as column ``_cost``. ``keys``: the cells'
    settings (``arm``, grid keys; ``traffic.penetration`` is column ``penetration``); a
    key ``ci`` lacks is an error, not a coarser join."""
    keys = [setting_column(k) for k in keys]
    missing = [k for k in keys if k not in ci.columns]
    if missing:
        raise KeyError(f"cost_points: the intervals have no column {missing[0]!r} (columns: {list(ci.columns)})")
    cost = ci[(ci["mechanism"] == "run") & (ci["statistic"] == "wall_per_sim_s")]
    # raw is the same whatever the filters' settings: left out, it would only set the scale
    acc = ci[~ci["mechanism"].isin(["run", "raw"]) & (ci["statistic"] == statistic)]
    # NaN settings (an arm without that grid key) must meet their own: merge treats NaN keys as equal
    return acc.merge(cost[[*keys, "mean"]].rename(columns={"mean": "_cost"}), on=keys, how="inner")


def plot_cost_tradeoff(ci: pd.DataFrame, keys, png: Path, statistic: str = "rmse_m", labels=None,
                       title: str = "") -> Path:
    """A study's accuracy against its cost: per cell (arm and settings) and mechanism, the
    mean ``statistic`` over seeds (y, 95 % t-interval as bars) against the cell's mean wall
    seconds per simulated second (x, log scale; mechanism ``run``'s ``wall_per_sim_s``);
    the filter mechanisms only (raw does not depend on their settings).
    One panel per penetration rate when the study varies it (else one panel); each point
    is labelled with its cell's other settings (the key's last part and value), so that a
    setting's price in accuracy and its gain in speed read off together. ``ci``: tidy
    intervals (:func:`icl_sumo.experiment.analysis.seed_intervals`); ``keys``: the cells'
    columns (``arm`` and the grid settings)."""
    plt = _pyplot()
    labels = labels or {}
    keys = [setting_column(k) for k in keys]
    d = cost_points(ci, keys, statistic)
    panel_col = "penetration" if "penetration" in d and d["penetration"].nunique() > 1 else None
    panels = sorted(d[panel_col].dropna().unique()) if panel_col else [None]
    if panel_col and d[panel_col].isna().any():  # an arm that does not vary penetration: a panel of its own
        panels.append(np.nan)
    fig, axes = plt.subplots(1, len(panels), figsize=(5.6 * len(panels), 4.4), dpi=110, squeeze=False)
    colours = {m: f"C{k % 10}" for k, m in enumerate(dict.fromkeys(d["mechanism"]))}
    others = [k for k in keys if k not in ("arm", panel_col)]

    def cell_label(row) -> str:
        parts = [f"{k.rsplit('.', 1)[-1]} {row[k]:g}"
                 if isinstance(row[k], (int, float)) and not isinstance(row[k], bool)
                 else f"{k.rsplit('.', 1)[-1]} {row[k]}"
                 for k in others if pd.notna(row[k])]
        return ", ".join(parts) or str(row["arm"])

    from matplotlib.ticker import ScalarFormatter

    for ax, pv in zip(axes[0], panels):
        dd = d if panel_col is None else d[d[panel_col].isna()] if pd.isna(pv) else d[d[panel_col] == pv]
        for mech, g in dd.groupby("mechanism", sort=False):
            g = g.sort_values("_cost")
            err = np.vstack([g["mean"] - g["ci_low"], g["ci_high"] - g["mean"]])
            ax.errorbar(g["_cost"], g["mean"], yerr=np.where(np.isfinite(err), err, 0.0), fmt="o", ms=4,
                        capsize=2, elinewidth=0.6, color=colours[mech], label=labels.get(mech, mech))
        hi = np.r_[dd["ci_high"].to_numpy(float), dd["mean"].to_numpy(float)]  # one seed: no interval
        top = float(np.nanmax(hi)) if np.isfinite(hi).any() and np.nanmax(hi) > 0 else 1.0
        for _, r in dd.drop_duplicates(keys).iterrows():  # each cell's settings, upright above its cost
            ax.annotate(cell_label(r), (r["_cost"], top), xytext=(0, 4), textcoords="offset points", rotation=90,
                        fontsize=6.5, color="0.3", ha="center", va="bottom")
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.set_xlabel("wall seconds per simulated second (log)")
        ax.set_ylabel(_axis_label(statistic))
        ax.set_ylim(0, top * 1.45)
        ax.set_title(statistic if not panel_col else "penetration: the scenario's" if pd.isna(pv)
                     else f"penetration {pv:g}", fontsize=9)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.94) if title else None)
    return _save(plt, fig, png)
