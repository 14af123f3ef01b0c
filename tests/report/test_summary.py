"""The summary's numbers: error statistics and reduction per vehicle and overall, and the
consistency of the reported covariances (coverage of the 50 / 68 / 95 / 99 % ellipses,
NEES median)."""

from __future__ import annotations

import types

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from icl_sumo.experiment.record import nees
from icl_sumo.report.summary import (
    COVERAGE_LEVELS,
    NEES_95,
    consistency,
    coverage_column,
    nees_quantile,
    summarize,
)


def test_nees_is_the_mahalanobis_distance_of_the_error():
    snap = types.SimpleNamespace(x_m=np.array([0.0, 10.0, 0.0, 0.0]), y_m=np.array([0.0, 0.0, 0.0, 5.0]))
    est = np.array([[1.0, 2.0], [13.0, 0.0], [1.0, 1.0], [0.0, 5.0]])
    cov = np.array([[[4.0, 1.0], [1.0, 2.0]], np.diag([9.0, 1.0]), np.diag([1.0, 0.0]), np.eye(2)])
    got = nees(est, cov, snap)
    e = np.array([1.0, 2.0])
    assert got[0] == pytest.approx(e @ np.linalg.solve(cov[0], e))
    assert got[1] == pytest.approx(1.0)  # 3 m along an axis whose sd is 3 m
    assert np.isnan(got[2])  # a singular covariance says nothing
    assert got[3] == 0.0
    assert np.isnan(nees(est, None, snap)).all()


def test_consistency_of_honest_and_overconfident_covariances():
    rng = np.random.default_rng(4)
    honest = pd.Series(sps.chi2(2).rvs(20_000, random_state=rng))
    c = consistency(pd.concat([honest, pd.Series([np.nan] * 7)]))
    assert c["n_nees"] == 20_000
    assert c["coverage95"] == pytest.approx(0.95, abs=0.005)
    assert c["nees_median"] == pytest.approx(sps.chi2(2).median(), rel=0.03)
    over = consistency(honest * 4.0)  # an ellipse half as wide as it should be
    assert over["coverage95"] == pytest.approx(sps.chi2(2).cdf(NEES_95 / 4.0), abs=0.01)
    assert consistency(pd.Series([np.nan]))["n_nees"] == 0


def test_nees_quantiles_are_those_of_chi2_with_two_degrees_of_freedom():
    levels = np.array([0.05, 0.5, 0.68, 0.95, 0.99])
    assert nees_quantile(levels) == pytest.approx(sps.chi2.ppf(levels, 2), rel=1e-12)
    assert nees_quantile(0.95) == NEES_95 == pytest.approx(5.991464547107979, rel=1e-14)
    assert [coverage_column(q) for q in COVERAGE_LEVELS] == ["coverage50", "coverage68", "coverage95", "coverage99"]


def test_coverage_at_every_level_is_nominal_when_honest_and_one_when_too_wide():
    rng = np.random.default_rng(24)
    honest = pd.Series(rng.chisquare(2, 20_000))
    c = consistency(honest)
    for q in COVERAGE_LEVELS:
        assert c[coverage_column(q)] == pytest.approx(q, abs=0.01)
    wide = consistency(honest * 0.25)  # ellipses twice as wide as they should be
    assert wide["coverage95"] == pytest.approx(1.0, abs=0.002)
    assert wide["coverage50"] == pytest.approx(sps.chi2(2).cdf(nees_quantile(0.5) / 0.25), abs=0.01)
    empty = consistency(pd.Series([np.nan, np.nan]))
    assert empty["n_nees"] == 0 and all(np.isnan(empty[coverage_column(q)]) for q in COVERAGE_LEVELS)


def test_summary_rows_reduction_and_consistency_columns():
    t = pd.DataFrame({
        "vehicle_id": ["a", "a", "b", "b"],
        "raw_err_m": [4.0, 4.0, 2.0, 2.0],
        "cen_err_m": [1.0, 1.0, 2.0, 2.0],
        "cen_nees": [1.0, 7.0, np.nan, 2.0],
    })
    s = summarize(t).set_index(["vehicle_id", "mechanism"])
    assert s.loc[("ALL", "raw"), "rmse_m"] == pytest.approx(np.sqrt(10.0), abs=1e-4)
    assert s.loc[("a", "cen"), "reduction_pct"] == pytest.approx(75.0)
    assert s.loc[("b", "cen"), "reduction_pct"] == pytest.approx(0.0)
    assert s.loc[("ALL", "cen"), "reduction_pct"] == pytest.approx(100 * (1 - np.sqrt(2.5) / np.sqrt(10.0)), abs=0.01)
    assert s.loc[("ALL", "cen"), "n_nees"] == 3 and s.loc[("ALL", "cen"), "coverage95"] == pytest.approx(2 / 3, abs=1e-4)
    assert s.loc[("b", "cen"), "n_nees"] == 1
    assert s.loc[("ALL", "cen"), "coverage50"] == pytest.approx(1 / 3, abs=1e-4)  # NEES 1.0 <= 1.386
    assert s.loc[("ALL", "cen"), "coverage99"] == pytest.approx(1.0)
    assert s.loc[("a", "cen"), "coverage68"] == 0.5  # 1.0 inside 2.28, 7.0 outside
    # the existing columns keep their order, the new coverages around coverage95
    assert list(s.reset_index().columns) == ["vehicle_id", "mechanism", "rmse_m", "mean_m", "p95_m", "n",
                                             "coverage50", "coverage68", "coverage95", "coverage99",
                                             "nees_median", "n_nees", "reduction_pct"]
    assert summarize(t.drop(columns=["cen_nees"])).columns[-1] == "reduction_pct"
