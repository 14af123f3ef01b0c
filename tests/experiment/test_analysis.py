"""Intervals over seeds, their Markdown tables and a study's paired differences
(icl_sumo/experiment/analysis.py): pure table arithmetic, no SUMO."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
from scipy import stats as st

from icl_sumo.experiment.analysis import paired_differences, paired_labels, seed_intervals, stats_markdown


def _table():
    """Two penetrations x two mechanisms; 3 seeds each except one cell with a single seed."""
    rows = []
    for pen, seeds in ((0.5, (1, 2, 3)), (1.0, (1,))):
        for mech, base in (("raw", 4.0), ("icl", 2.0)):
            for s in seeds:
                rows.append({"penetration": pen, "mechanism": mech, "seed": s,
                             "rmse_m": base + 0.5 * s + pen, "p95_m": 2 * base + s})
    return pd.DataFrame(rows)


def test_seed_intervals_are_student_t_over_the_seeds():
    ci = seed_intervals(_table(), ["traffic.penetration"], statistics=("rmse_m", "p95_m"))
    # one row per cell x mechanism x statistic; traffic.penetration shown as "penetration"
    assert len(ci) == 2 * 2 * 2 and "penetration" in ci.columns
    r = ci[(ci["penetration"] == 0.5) & (ci["mechanism"] == "raw") & (ci["statistic"] == "rmse_m")].iloc[0]
    v = np.array([4.0 + 0.5 * s + 0.5 for s in (1, 2, 3)])
    half = st.t.ppf(0.975, 2) * v.std(ddof=1) / np.sqrt(3)
    assert r["n_seeds"] == 3 and r["interval"] == "t 95%"
    assert r["mean"] == pytest.approx(v.mean(), abs=1e-4)
    assert r["sd"] == pytest.approx(v.std(ddof=1), abs=1e-4)
    assert r["ci_low"] == pytest.approx(v.mean() - half, abs=1e-4)
    assert r["ci_high"] == pytest.approx(v.mean() + half, abs=1e-4)
    # a lower level gives a narrower interval, centred on the same mean
    r90 = seed_intervals(_table(), ["traffic.penetration"], level=0.90, statistics=("rmse_m",))
    r90 = r90[(r90["penetration"] == 0.5) & (r90["mechanism"] == "raw")].iloc[0]
    assert r90["interval"] == "t 90%" and r90["mean"] == r["mean"]
    assert r["ci_low"] < r90["ci_low"] < r90["ci_high"] < r["ci_high"]


def test_one_seed_gives_a_mean_and_no_interval():
    ci = seed_intervals(_table(), ["traffic.penetration"], statistics=("rmse_m",))
    one = ci[ci["penetration"] == 1.0]
    assert len(one) == 2 and (one["n_seeds"] == 1).all()
    assert one["ci_low"].isna().all() and one["ci_high"].isna().all() and one["sd"].isna().all()
    assert one.set_index("mechanism").loc["icl", "mean"] == pytest.approx(2.0 + 0.5 + 1.0)


def test_missing_and_non_numeric_values_are_left_out():
    t = _table()
    t["rmse_m"] = t["rmse_m"].astype(object)
    t.loc[0, "rmse_m"] = "n/a"  # penetration 0.5, raw, seed 1
    ci = seed_intervals(t, ["traffic.penetration"], statistics=("rmse_m", "absent_stat"))
    assert set(ci["statistic"]) == {"rmse_m"}  # a statistic not in the table gives no row
    r = ci[(ci["penetration"] == 0.5) & (ci["mechanism"] == "raw")].iloc[0]
    assert r["n_seeds"] == 2 and r["mean"] == pytest.approx(np.mean([5.5, 6.0]))
    empty = seed_intervals(t.iloc[0:0], ["traffic.penetration"])
    assert empty.empty and list(empty.columns)[:3] == ["penetration", "mechanism", "statistic"]


def test_stats_markdown_rows_intervals_and_labels():
    ci = seed_intervals(_table(), ["traffic.penetration"], statistics=("rmse_m", "p95_m"))
    md = stats_markdown(ci, ["traffic.penetration"], statistics=("rmse_m", "p95_m", "mean_m"),
                        labels={"icl": "ICL"})
    lines = md.splitlines()
    assert lines[0] == "| penetration | mechanism | rmse_m | p95_m | seeds (fewest) |"  # mean_m absent: no column
    assert lines[1] == "|---|---|---|---|---|"
    r = ci[(ci["penetration"] == 0.5) & (ci["mechanism"] == "icl") & (ci["statistic"] == "rmse_m")].iloc[0]
    row = next(l for l in lines if l.startswith("| 0.5 | ICL |"))
    assert f"{r['mean']:.2f} [{r['ci_low']:.2f}, {r['ci_high']:.2f}]" in row and row.endswith("| 3 |")
    one = next(l for l in lines if l.startswith("| 1.0 | raw |"))
    assert one == "| 1.0 | raw | 5.50 | 9.00 | 1 |"  # one seed: the mean alone
    assert md.endswith("Mean over seeds [95 % t-interval over seeds].\n")
    assert stats_markdown(ci.iloc[0:0], ["traffic.penetration"]) == "(no complete runs)\n"


def _study(**kw):
    base = dict(metrics=["rmse_m", "loss_share"], keys=["dsrc.max_range_m"], reference=None,
                compare_arms=None, labels={"centralized": "central"})
    return SimpleNamespace(**{**base, **kw})


def _runs():
    rows = []
    for arm, extra in (("cen", 0.0), ("other", 0.25)):
        for seed, offset in ((1, 0.0), (2, 3.0)):  # seed 2: everything 3 m larger
            for mech, level in (("raw", 2.0), ("centralized", 1.0), ("icl", 1.5)):
                rows.append({"arm": arm, "dsrc.max_range_m": 300.0, "seed": seed, "mechanism": mech,
                             "rmse_m": level + offset + extra * (mech == "centralized")})
            rows.append({"arm": arm, "dsrc.max_range_m": 300.0, "seed": seed, "mechanism": "run",
                         "rmse_m": np.nan, "loss_share": 0.1})
    return pd.DataFrame(rows)


def test_paired_differences_cancel_what_the_seeds_share():
    """A mechanism minus the reference in the same run, and one arm minus the other in the
    same cell and seed: a seed-wide offset (a seed's larger common errors) cancels."""
    d = paired_differences(_study(reference="centralized", compare_arms=("cen", "other")), _runs())
    ref = d[d["mechanism"].str.endswith(" - centralized")]
    assert set(ref["mechanism"]) == {"icl - centralized"}  # raw's difference is the reduction the levels show
    assert set(ref["arm"]) == {"cen", "other"} and np.allclose(ref[ref["arm"] == "cen"]["rmse_m"], 0.5)
    assert np.allclose(ref[ref["arm"] == "other"]["rmse_m"], 0.25)
    arms = d[d["arm"] == "cen - other"].set_index(["mechanism", "seed"])["rmse_m"]
    assert np.allclose(arms.loc["centralized"], -0.25) and np.allclose(arms.loc["raw"], 0.0)
    assert "run" not in set(d["mechanism"]) and "loss_share" not in d  # the run's figures are not paired
    assert paired_labels(_study(), ["centralized - icl", "raw"]) == {"centralized - icl": "central - icl",
                                                                      "raw": "raw"}


def test_paired_differences_with_nothing_to_pair_is_empty():
    runs = _runs()
    assert paired_differences(_study(), runs).empty  # neither a reference nor arms to compare
    assert paired_differences(_study(metrics=["loss_share"], reference="centralized"), runs).empty
    assert paired_differences(_study(reference="centralized"), runs.iloc[0:0]).empty
