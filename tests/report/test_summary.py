"""The summary's numbers: error statistics and reduction per vehicle and overall, and the
consistency of the reported covariances (coverage of the 95 % ellipse, NEES median)."""

from __future__ import annotations

import types

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from icl_sumo.experiment.record import nees
from icl_sumo.report.summary import NEES_95, consistency, summarize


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
