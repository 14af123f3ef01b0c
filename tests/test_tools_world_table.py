"""tools/world_table.py: the worlds' settings, the paired interval and the like-for-like seeds."""

from __future__ import annotations

import pandas as pd
import pytest
from scipy import stats


@pytest.fixture(scope="module")
def wt(load_tool):
    with load_tool("world_table") as mod:
        yield mod


def test_an_element_alone_is_the_ideal_world_with_its_settings(wt):
    from icl_sumo.scenario import WORLD_ELEMENTS, load_scenario
    from icl_sumo.settings import PROJECT_ROOT

    assert wt.world_sets("realistic") == ["world=realistic"]
    sets = wt.world_sets("sky")
    assert sets[0] == "world=ideal"
    s = load_scenario(PROJECT_ROOT / "scenarios" / "crossroad4", sets)
    assert s.gnss.canyon == WORLD_ELEMENTS["sky"]["gnss.canyon"] and s.lateral.model == "none"
    with pytest.raises(SystemExit, match="unknown world 'moon'"):
        wt.world_sets("moon")


def test_the_paired_difference_and_its_t_interval(wt):
    a = pd.Series([1.0, 2.0, 4.0], index=[1, 2, 3])
    b = pd.Series([0.5, 1.0, 2.0, 9.0], index=[1, 2, 3, 4])  # seed 4 has no pair: left out
    d = pd.Series([0.5, 1.0, 2.0])
    half = stats.t.ppf(0.975, 2) * d.std(ddof=1) / 3**0.5
    assert wt.paired(a, b) == f"{d.mean():+.2f} ± {half:.2f}"
    assert wt.paired(a.iloc[:1], b) == "+0.50 (1 seed)"


def test_the_table_compares_the_worlds_on_the_seeds_they_all_have(wt):
    rows = [dict(world=w, case="c", row="ALL", mechanism="raw", seed=s, rmse_m=r, p95_m=r, coverage95=1.0)
            for w, s, r in [("ideal", 1, 1.0), ("ideal", 2, 3.0), ("ideal", 3, 5.0), ("realistic", 1, 2.0)]]
    text = wt.table(pd.DataFrame(rows), ["ideal", "realistic"])
    assert "| raw | ideal | 1 | 1.00 |" in text  # seeds 2 and 3 are the ideal world's alone: left out
    assert "| raw | realistic | 1 | 2.00 |" in text and "+1.00 (1 seed)" in text


def test_the_figure_draws_every_case_from_the_cells(wt, tmp_path):
    rows = [dict(world=w, case=c, row="ALL", mechanism=m, seed=s, rmse_m=r * s, p95_m=r, coverage95=0.9)
            for c in ("a", "b") for w, r in [("ideal", 1.0), ("realistic", 2.0)] for m in ("raw", "icl")
            for s in (1, 2)]
    png = tmp_path / "world.png"
    wt.figure(pd.DataFrame(rows), ["ideal", "realistic"], png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
