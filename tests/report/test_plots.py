"""A run's figures from its tables: every mechanism's error drawn, files written as PNG."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from icl_sumo.report.plots import (
    CALIBRATION_LEVELS,
    _mechanisms,
    calibration_curve,
    plot_calibration,
    plot_error_cdf,
    plot_error_time,
    setting_column,
    vehicle_mean_errors,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _table(n_epochs=50, seed=0):
    rng = np.random.default_rng(seed)
    rows = []
    for vid, n in (("v1", n_epochs), ("v2", n_epochs // 2), ("v3", 5)):
        t = np.arange(n) * 0.1
        rows.append(pd.DataFrame({"t_s": t, "vehicle_id": vid, "x_m": 0.0, "y_m": 0.0,
                                  "raw_err_m": np.abs(rng.normal(3.0, 1.0, n)),
                                  "icl_err_m": np.abs(rng.normal(1.0, 0.3, n))}))
    return pd.concat(rows, ignore_index=True)


def test_mechanisms_are_read_from_the_error_columns_and_vehicle_means():
    table = _table()
    assert _mechanisms(table.columns) == ["raw", "icl"]
    means = vehicle_mean_errors(table, "icl")
    assert list(means.index) == ["v1", "v2", "v3"]
    assert means["v2"] == pytest.approx(table.loc[table.vehicle_id == "v2", "icl_err_m"].mean())
    assert setting_column("traffic.penetration") == "penetration" and setting_column("dsrc.max_range_m") == "dsrc.max_range_m"


@pytest.mark.parametrize("plot", [plot_error_cdf, plot_error_time])
def test_figures_are_written_as_png(tmp_path, plot):
    png = plot(_table(), tmp_path / "fig.png")
    assert png == tmp_path / "fig.png" and png.read_bytes()[:8] == PNG_MAGIC and png.stat().st_size > 10_000


def test_a_mechanism_without_errors_is_left_out_of_the_cdf(tmp_path):
    table = _table()
    table["icl_err_m"] = np.nan  # no estimate at all: no curve, no failure
    png = plot_error_cdf(table, tmp_path / "cdf.png", title="only raw")
    assert png.read_bytes()[:8] == PNG_MAGIC


def test_calibration_curve_is_the_diagonal_when_honest_and_above_it_when_too_wide():
    rng = np.random.default_rng(7)
    honest = rng.chisquare(2, 20_000)
    assert calibration_curve(np.r_[honest, np.nan]) == pytest.approx(CALIBRATION_LEVELS, abs=0.01)
    wide = calibration_curve(0.25 * honest)
    assert (wide > CALIBRATION_LEVELS).all() and wide[-2] == pytest.approx(1.0, abs=0.002)  # the 95 % ellipse
    assert (calibration_curve(4.0 * honest) < CALIBRATION_LEVELS).all()
    assert np.isnan(calibration_curve(np.array([np.nan]))).all()


def test_calibration_figure_is_written(tmp_path):
    rng = np.random.default_rng(3)
    table = _table()
    table["icl_nees"] = rng.chisquare(2, len(table))
    table.loc[:4, "icl_nees"] = np.nan  # epochs without a covariance
    png = plot_calibration(table, tmp_path / "calibration.png")
    assert png == tmp_path / "calibration.png" and png.read_bytes()[:8] == PNG_MAGIC and png.stat().st_size > 10_000
    table["icl_nees"] = np.nan  # no covariance at all: the diagonal and the chi2(2) density only, no failure
    assert plot_calibration(table, tmp_path / "empty.png").stat().st_size > 0
