"""The statistics of sweeps and studies, in one place: intervals over seeds
(:func:`seed_intervals`), their Markdown tables (:func:`stats_markdown`,
:func:`study_markdown`) and a study's paired differences (:func:`paired_differences`).

They work on the tidy tables :func:`icl_sumo.experiment.sweep.collect` and
:func:`icl_sumo.experiment.study.collect_study` gather from the run folders, and read no
file themselves. ``study`` is a :class:`icl_sumo.experiment.study.Study` (not imported:
study.py imports this module).
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd

#: The statistics a study may name: a summary row's (the overall row of each mechanism),
#: the host vehicle's (``host_`` + a summary statistic) and the run's: the channel's
#: figures and what the run cost (wall seconds per simulated second, peak memory), so a
#: study can weigh a setting's accuracy against its price.
SUMMARY_STATISTICS = ("rmse_m", "mean_m", "p95_m", "reduction_pct", "coverage50", "coverage68", "coverage95",
                      "coverage99", "nees_median", "spread_m", "common_rmse_m")
HOST_STATISTICS = tuple(f"host_{s}" for s in ("rmse_m", "mean_m", "p95_m", "reduction_pct"))
CHANNEL_STATISTICS = ("loss_share", "host_within_er", "host_within_mr", "connected_mean")
COST_STATISTICS = ("wall_per_sim_s", "peak_rss_mb")
RUN_STATISTICS = CHANNEL_STATISTICS + COST_STATISTICS
STATISTICS = SUMMARY_STATISTICS + HOST_STATISTICS + RUN_STATISTICS
_RUN = "run"


def _column(key: str) -> str:
    """The table column of a grid setting (:func:`icl_sumo.report.plots.setting_column`)."""
    from ..report.plots import setting_column

    return setting_column(key)


#: the per-seed statistics the interval table summarises
SEED_STATISTICS = ("rmse_m", "p95_m", "mean_m", "reduction_pct")


def seed_intervals(table: pd.DataFrame, keys: Sequence[str], level: float = 0.95,
                   statistics: Sequence[str] = SEED_STATISTICS) -> pd.DataFrame:
    """Per grid cell, mechanism and statistic (``statistics``, by default :data:`SEED_STATISTICS`): the mean over
    seeds and its ``level`` confidence interval, a Student-t interval over the seeds'
    values (``mean +- t_{n-1} sd / sqrt(n)``: the seeds are independent replications; with
    one seed the interval is empty, NaN). One row per cell x mechanism x statistic, the
    settings as columns (tidy: ``pd.read_csv`` and one ``seaborn`` call away from a
    figure)."""
    from scipy import stats as st

    cols = [_column(k) for k in keys]
    out_cols = [*cols, "mechanism", "statistic", "mean", "ci_low", "ci_high", "sd", "n_seeds", "interval"]
    if table.empty:
        return pd.DataFrame(columns=out_cols)
    rows = []
    for key, g in table.groupby([*cols, "mechanism"], sort=False, dropna=False):
        cell, mech = key[:-1], key[-1]
        for stat in statistics:
            if stat not in g:
                continue
            v = pd.to_numeric(g[stat], errors="coerce").dropna().to_numpy(float)
            n = v.size
            mean = float(v.mean()) if n else np.nan
            sd = float(v.std(ddof=1)) if n > 1 else np.nan
            half = float(st.t.ppf(0.5 + level / 2, n - 1) * sd / np.sqrt(n)) if n > 1 else np.nan
            rows.append({**dict(zip(cols, cell)), "mechanism": mech, "statistic": stat, "mean": round(mean, 4),
                         "ci_low": round(mean - half, 4), "ci_high": round(mean + half, 4),
                         "sd": round(sd, 4), "n_seeds": n, "interval": f"t {level:.0%}"})
    return pd.DataFrame(rows, columns=out_cols)


def stats_markdown(ci: pd.DataFrame, keys: Sequence[str], statistics: Sequence[str] = SEED_STATISTICS,
                   labels: Mapping[str, str] | None = None) -> str:
    """The interval table as Markdown: one row per cell and mechanism (shown by its
    ``labels`` entry when it has one), ``mean [low, high]`` per statistic."""
    cols = [_column(k) for k in keys]
    if ci.empty:
        return "(no complete runs)\n"
    stats_ = [s for s in statistics if s in set(ci["statistic"])]
    head = [*cols, "mechanism", *stats_, "seeds (fewest)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key, g in ci.groupby([*cols, "mechanism"], sort=False, dropna=False):
        key = key if isinstance(key, tuple) else (key,)
        by = g.set_index("statistic")
        cells = []
        for stat in stats_:
            if stat not in by.index:  # a statistic of other rows (the channel's, a host's)
                cells.append("")
                continue
            r = by.loc[stat]
            cells.append(f"{r['mean']:.2f}" if not np.isfinite(r["ci_low"]) else
                         f"{r['mean']:.2f} [{r['ci_low']:.2f}, {r['ci_high']:.2f}]")
        shown = [("" if isinstance(k, float) and np.isnan(k) else str(k)) for k in key]
        if labels:
            shown[-1] = labels.get(shown[-1], shown[-1])
        lines.append("| " + " | ".join([*shown, *cells, str(int(by["n_seeds"].min()))]) + " |")
    return "\n".join(lines) + "\n\nMean over seeds [95 % t-interval over seeds].\n"


def paired_labels(study: Any, names) -> dict[str, str]:
    """Labels of the paired rows' mechanisms (``"<m> - <reference>"`` or ``"<m>"``) from the
    study's labels."""
    out = {}
    for name in set(names):
        parts = str(name).split(" - ", 1)
        out[name] = " - ".join(study.labels.get(p, p) for p in parts)
    return out


def _paired_metrics(study: Any) -> list[str]:
    return [m for m in study.metrics if m not in RUN_STATISTICS]


def paired_differences(study: Any, runs: pd.DataFrame) -> pd.DataFrame:
    """Per run and seed, the differences that cancel what the seeds share (the same
    vehicles, GNSS errors and packets): each mechanism minus ``[table] reference`` in the
    same run (mechanism ``"<m> - <reference>"``), and the first of ``[table] compare_arms``
    minus the second in the same cell and seed (arm ``"<a> - <b>"``). Their intervals over
    seeds are far narrower than those of the levels when the seeds differ in how large
    their common errors are. Same columns as :func:`collect_study`."""
    metrics = [m for m in _paired_metrics(study) if m in runs]
    if runs.empty or not metrics:
        return runs.iloc[0:0]
    keys = ["arm", *(_column(k) for k in study.keys), "seed"]
    rows = runs[runs["mechanism"] != _RUN]
    out = []
    if study.reference is not None:
        ref = rows[rows["mechanism"] == study.reference][[*keys, *metrics]]
        # raw minus the reference is the reduction the levels already show
        d = rows[~rows["mechanism"].isin([study.reference, "raw"])].merge(ref, on=keys, suffixes=("", "_ref"))
        for m in metrics:
            d[m] = d[m] - d[f"{m}_ref"]
        d["mechanism"] = d["mechanism"] + f" - {study.reference}"
        out.append(d[[*keys, "mechanism", *metrics]])
    if study.compare_arms is not None:
        a, b = study.compare_arms
        cell = [k for k in keys if k != "arm"]
        d = rows[rows["arm"] == a].merge(rows[rows["arm"] == b][[*cell, "mechanism", *metrics]],
                                         on=[*cell, "mechanism"], suffixes=("", "_b"))
        for m in metrics:
            d[m] = d[m] - d[f"{m}_b"]
        d["arm"] = f"{a} - {b}"
        out.append(d[[*keys, "mechanism", *metrics]])
    if not out:
        return runs.iloc[0:0]
    return pd.concat(out, ignore_index=True)


def study_markdown(study: Any, ci: pd.DataFrame) -> str:
    """The study's table: one row per cell and mechanism (mechanisms by their labels), the
    per-run figures (channel, cost) in a second table; intervals as ``mean [low, high]``."""
    keys = ["arm", *study.keys]
    head = f"## {study.name}\n\n{study.description}\n\n" if study.description else f"## {study.name}\n\n"
    if ci.empty:
        return head + "(no complete runs)\n"
    mech = [m for m in study.metrics if m not in RUN_STATISTICS]
    chan = [m for m in study.metrics if m in RUN_STATISTICS]
    paired = ci["paired"].astype(bool) if "paired" in ci else pd.Series(False, index=ci.index)
    levels = ci[~paired]
    parts = [head]
    if mech:
        parts.append(stats_markdown(levels[levels["mechanism"] != _RUN], keys, statistics=mech,
                                    labels=study.labels))
    if paired.any():
        parts.append("\nPaired differences (the same runs: a mechanism minus the reference, or one arm minus the "
                     "other, per seed; negative = smaller):\n\n")
        parts.append(stats_markdown(ci[paired], keys, statistics=mech,
                                    labels=paired_labels(study, ci[paired]["mechanism"])))
    if chan:
        parts.append("\nPer run (the channel, the host's neighbourhood, what the run cost):\n\n")
        parts.append(stats_markdown(levels[levels["mechanism"] == _RUN], keys, statistics=chan))
    return "".join(parts)
