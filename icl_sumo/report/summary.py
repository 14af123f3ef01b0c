"""Summary metrics of a run, computed from its ``vehicles.csv`` (and ``agreement.csv``).

Every column ``<mech>_err_m`` (horizontal error of a mechanism: raw, centralized, ...)
gives, per vehicle and over all rows, the RMSE, the mean and the 95th percentile; every
mechanism other than ``raw`` also gets its reduction of the RMSE against ``raw`` in percent.
With ``agreement.csv``, the overall row of each filter mechanism also gets
``spread_m`` (the mean over recorded epochs of the spread of the vehicles' position-domain
common-error estimates) and ``common_rmse_m`` (their RMSE against the true common errors,
pooled over vehicle-epochs).
Every ``<mech>_nees`` column gives the consistency of that mechanism's reported covariances:
the coverage of its 50, 68, 95 and 99 % ellipses and the median NEES (:func:`consistency`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

ERR_SUFFIX = "_err_m"


def nees_quantile(p):
    """The ``p`` quantile of chi2 with 2 degrees of freedom, the NEES of an honest 2-D
    covariance, in closed form: the chi2(2) CDF is ``1 - exp(-x / 2)``, so the quantile is
    ``-2 ln(1 - p)`` (exact; equal to ``scipy.stats.chi2.ppf(p, 2)`` to rounding). ``p``:
    a float or an array of levels in [0, 1)."""
    if np.ndim(p) == 0:
        return -2.0 * math.log1p(-float(p))
    return -2.0 * np.log1p(-np.asarray(p, dtype=float))


#: The ellipse levels whose coverage the summary keeps (column ``coverage<percent>``).
COVERAGE_LEVELS = (0.50, 0.68, 0.95, 0.99)

#: NEES below which an honest 2-D covariance holds the truth 95 % of the time (chi2(2) 95 %).
NEES_95 = nees_quantile(0.95)


def coverage_column(level: float) -> str:
    """``coverage95`` for 0.95: the summary's column of the coverage of that ellipse."""
    return f"coverage{round(100 * level):d}"


#: The consistency columns of the summary, in their order (:func:`consistency`).
CONSISTENCY_COLUMNS = (*(coverage_column(q) for q in COVERAGE_LEVELS), "nees_median", "n_nees")


def error_columns(columns) -> list[str]:
    """The ``<mech>_err_m`` columns (horizontal errors only, not along/cross components)."""
    return [c for c in columns if c.endswith(ERR_SUFFIX) and not c.endswith(("_along_err_m", "_cross_err_m"))]


def stats(err: pd.Series) -> dict:
    """rmse_m, mean_m, p95_m and n of the finite errors."""
    e = err.dropna().to_numpy()
    if e.size == 0:
        return {"rmse_m": np.nan, "mean_m": np.nan, "p95_m": np.nan, "n": 0}
    return {
        "rmse_m": float(np.sqrt(np.mean(e**2))),
        "mean_m": float(np.mean(e)),
        "p95_m": float(np.percentile(e, 95)),
        "n": int(e.size),
    }


def consistency(nees: pd.Series) -> dict:
    """coverage50, coverage68, coverage95 and coverage99 (share of finite NEES inside the
    ellipse of that level, NEES <= :func:`nees_quantile`; the level itself when the
    covariances are honest, more when they are too wide, less when too narrow),
    nees_median (1.39 for chi2(2), the median of an honest NEES) and n_nees (how many
    finite values they rest on: epochs without a covariance, e.g. held ones, have none)."""
    v = nees.dropna().to_numpy()
    if v.size == 0:
        return {**{coverage_column(q): np.nan for q in COVERAGE_LEVELS}, "nees_median": np.nan, "n_nees": 0}
    cover = {coverage_column(q): float(np.mean(v <= nees_quantile(q))) for q in COVERAGE_LEVELS}
    return {**cover, "nees_median": float(np.median(v)), "n_nees": int(v.size)}


def summarize(table: pd.DataFrame) -> pd.DataFrame:
    """Long table: one row per (vehicle_id or ``ALL``, mechanism) with rmse/mean/p95/n.

    ``reduction_pct`` = 100 * (1 - rmse / rmse_raw) for the same vehicle (or overall); with
    ``<mech>_nees`` columns also :data:`CONSISTENCY_COLUMNS` (coverage50 .. coverage99,
    nees_median, n_nees; :func:`consistency`).
    """
    rows = []
    cols = error_columns(table.columns)
    for col in cols:
        mech = col[: -len(ERR_SUFFIX)]
        nees_col = f"{mech}_nees"
        extra = (lambda t: consistency(t[nees_col])) if nees_col in table.columns else (lambda t: {})
        rows.append({"vehicle_id": "ALL", "mechanism": mech, **stats(table[col]), **extra(table)})
        for vid, group in table.groupby("vehicle_id", sort=True):
            rows.append({"vehicle_id": str(vid), "mechanism": mech, **stats(group[col]), **extra(group)})
    columns = ["vehicle_id", "mechanism", "rmse_m", "mean_m", "p95_m", "n"]
    if any(f"{c[: -len(ERR_SUFFIX)]}_nees" in table.columns for c in cols):
        columns += list(CONSISTENCY_COLUMNS)
    out = pd.DataFrame(rows, columns=columns)
    if "raw" in set(out["mechanism"]):
        raw = out[out["mechanism"] == "raw"].set_index("vehicle_id")["rmse_m"]
        base = out["vehicle_id"].map(raw)
        out["reduction_pct"] = np.where(out["mechanism"] == "raw", 0.0, 100.0 * (1.0 - out["rmse_m"] / base))
    digits = {"rmse_m": 4, "mean_m": 4, "p95_m": 4, "reduction_pct": 2, "nees_median": 3}
    return out.round({**digits, **{coverage_column(q): 4 for q in COVERAGE_LEVELS}})


def agreement_summary(agreement: pd.DataFrame) -> pd.DataFrame:
    """Per mechanism: ``spread_m`` (mean over epochs) and ``common_rmse_m`` (pooled RMSE)."""
    a = agreement.dropna(subset=["spread_m"])
    a = a[a["n"] > 0]
    if a.empty:
        return pd.DataFrame(columns=["mechanism", "spread_m", "common_rmse_m"])
    g = a.assign(sq=a["common_rmse_m"] ** 2 * a["n"]).groupby("mechanism", sort=False)
    out = pd.DataFrame({"spread_m": g["spread_m"].mean(), "common_rmse_m": np.sqrt(g["sq"].sum() / g["n"].sum())})
    return out.reset_index().round({"spread_m": 4, "common_rmse_m": 4})


def summarize_file(vehicles_csv: Path, agreement_csv: Path | None = None) -> pd.DataFrame:
    """:func:`summarize` of a ``vehicles.csv`` (reads only the columns it needs), with the
    agreement columns when ``agreement_csv`` exists."""
    header = pd.read_csv(vehicles_csv, nrows=0).columns
    errs = error_columns(header)
    cols = ["vehicle_id"] + errs + [c for c in (f"{e[: -len(ERR_SUFFIX)]}_nees" for e in errs) if c in header]
    table = pd.read_csv(vehicles_csv, usecols=cols, dtype={"vehicle_id": str})
    out = summarize(table)
    if agreement_csv is not None and Path(agreement_csv).is_file():
        agg = agreement_summary(pd.read_csv(agreement_csv))
        if not agg.empty:
            agg = agg.assign(vehicle_id="ALL")
            out = out.merge(agg, on=["vehicle_id", "mechanism"], how="left")
    return out


def format_overall(summary: pd.DataFrame) -> str:
    """A few lines for the terminal: the overall row of each mechanism."""
    overall = summary[summary["vehicle_id"] == "ALL"]
    if overall.empty:
        return "no errors recorded"
    spread = "spread_m" in overall.columns
    cover = "coverage95" in overall.columns
    head = f"{'mechanism':<24}{'RMSE m':>9}{'mean m':>9}{'p95 m':>9}{'reduction':>11}"
    head += f"{'in 95 %':>9}" if cover else ""
    head += f"{'spread m':>10}" if spread else ""
    lines = [head]
    for _, r in overall.iterrows():
        red = r.get("reduction_pct", np.nan)
        red_s = "" if r["mechanism"] == "raw" or not np.isfinite(red) else f"{red:9.1f} %"
        line = f"{r['mechanism']:<24}{r['rmse_m']:9.2f}{r['mean_m']:9.2f}{r['p95_m']:9.2f}{red_s:>11}"
        if cover:
            c = r.get("coverage95", np.nan)
            line += f"{c:9.2f}" if np.isfinite(c) else f"{'':>9}"
        if spread and np.isfinite(r.get("spread_m", np.nan)):
            line += f"{r['spread_m']:10.2f}"
        lines.append(line)
    return "\n".join(lines)


def neighbours_within(table: pd.DataFrame, host: str, ranges_m) -> list[float]:
    """Mean over the epochs where ``host`` is present of the number of other vehicles within
    each of ``ranges_m`` of it. ``table``: rows of ``t_s, vehicle_id, x_m, y_m`` (true
    positions); NaN for a host never seen."""
    h = table[table["vehicle_id"] == host][["t_s", "x_m", "y_m"]]
    if h.empty:
        return [float("nan")] * len(ranges_m)
    j = table[table["vehicle_id"] != host].merge(h, on="t_s", suffixes=("", "_host"))
    d = np.hypot(j["x_m"] - j["x_m_host"], j["y_m"] - j["y_m_host"]).to_numpy()
    t = j["t_s"].to_numpy()
    epochs = h["t_s"].to_numpy()
    out = []
    for r in ranges_m:
        counts = pd.Series(d <= float(r)).groupby(t).sum().reindex(epochs, fill_value=0)
        out.append(float(counts.mean()))
    return out
