"""tools/particles_figure.py: the particles per filter over time from runs' particles.csv, and a
one-line error (no figure) for a run without one."""

from __future__ import annotations

import pandas as pd
import pytest


@pytest.fixture(scope="module")
def tool(load_tool):
    with load_tool("particles_figure") as mod:
        yield mod


def test_draws_each_runs_counts(tool, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    pd.DataFrame({"t_s": [0.1, 0.6, 0.1, 0.6], "mechanism": ["icl", "icl", "centralized", "centralized"],
                  "filters": [10, 10, 1, 1], "particles": [2000, 1500, 200, 50],
                  "particles_per_filter": [200.0, 150.0, 200.0, 50.0]}).to_csv(run / "particles.csv", index=False)
    out = tmp_path / "fig.png"
    assert tool.main([str(run), "--out", str(out)]) == 0
    assert out.stat().st_size > 1000


def test_a_run_without_counts_is_named_and_nothing_written(tool, tmp_path, capsys):
    (tmp_path / "run").mkdir()
    out = tmp_path / "fig.png"
    assert tool.main([str(tmp_path / "run"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "particles.csv" in err and "fix:" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
