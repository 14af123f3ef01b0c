"""Named studies (studies/*.toml): arms of sweeps, intervals over seeds, host and channel
statistics, checked input; and the stationary layout at traffic lights."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from icl_sumo.cli import main
from icl_sumo.errors import ConfigError
from icl_sumo.experiment.study import STATISTICS, load_study, run_study
from icl_sumo.experiment.sweep import parse_ints
from icl_sumo.report.summary import neighbours_within
from icl_sumo.settings import PROJECT_ROOT

STUDIES = PROJECT_ROOT / "studies"


def _write(tmp_path, text: str, name: str = "s.toml"):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


SMALL = f"""
[study]
name = "small"
description = "two arms on the crossroad"
scenario = "{(PROJECT_ROOT / 'scenarios' / 'crossroad4').as_posix()}"
seeds = "1-2"
duration_s = 2.0
set = ["output.figures=false"]
metrics = ["rmse_m", "host_rmse_m", "loss_share", "host_within_er", "connected_mean", "wall_per_sim_s", "peak_rss_mb"]
host = "st000"
x = "dsrc.max_range_m"

[table]
labels = {{ "centralized" = "central" }}

[[arms]]
name = "cen"
set = ['estimation.mechanisms=["raw", "centralized"]']
grid = {{ "dsrc.max_range_m" = [300.0, 600.0] }}

[[arms]]
name = "raw_only"
set = ['estimation.mechanisms=["raw", "decentralized"]']
"""


@pytest.mark.slow
def test_a_study_runs_its_arms_and_writes_intervals_host_and_channel_figures(tmp_path, isolated_cache):
    """Each arm is a sweep in its own folder; study_table.csv holds, per arm x cell x
    mechanism x metric, the mean over the seeds' values and its t-interval; the host's
    row and the channel's figures are there; a second run resumes without running."""
    from scipy import stats

    study = load_study(_write(tmp_path, SMALL))
    out = tmp_path / "out"
    md = run_study(study, out, workers=1, progress=False)
    assert (out / "cen" / "max_range_m600_seed2" / "summary.csv").exists()
    assert (out / "raw_only" / "seed1" / "summary.csv").exists()
    runs = pd.read_csv(out / "study_runs.csv")
    ci = pd.read_csv(out / "study_table.csv")
    # the interval is the t-interval over the seeds' own summary values
    v = runs[(runs["arm"] == "cen") & (runs["dsrc.max_range_m"] == 600.0) & (runs["mechanism"] == "centralized")]
    assert sorted(v["seed"]) == [1, 2]
    row = ci[(ci["arm"] == "cen") & (ci["dsrc.max_range_m"] == 600.0) & (ci["mechanism"] == "centralized")
             & (ci["statistic"] == "rmse_m")].iloc[0]
    vals = v["rmse_m"].to_numpy(float)
    half = stats.t.ppf(0.975, 1) * vals.std(ddof=1) / np.sqrt(2)
    assert row["mean"] == pytest.approx(vals.mean(), abs=1e-4) and row["ci_high"] == pytest.approx(vals.mean() + half, abs=1e-4)
    # the host's row is the summary row of st000 in that run
    s = pd.read_csv(out / "cen" / "max_range_m600_seed1" / "summary.csv", dtype={"vehicle_id": str})
    want = s[(s["vehicle_id"] == "st000") & (s["mechanism"] == "centralized")]["rmse_m"].iloc[0]
    got = runs[(runs["arm"] == "cen") & (runs["dsrc.max_range_m"] == 600.0) & (runs["seed"] == 1)
               & (runs["mechanism"] == "centralized")]["host_rmse_m"].iloc[0]
    assert got == pytest.approx(want)
    # the channel: 4 cars connected, 3 within ER (150 m) of the host on the crossroad; some loss
    chan = runs[runs["mechanism"] == "run"]
    assert (chan["connected_mean"] == 4).all() and (chan["host_within_er"] == 3).all()
    assert ((chan["loss_share"] >= 0) & (chan["loss_share"] < 1)).all()
    # what each run cost: its manifest's measured wall time per simulated second, its peak memory
    man = json.loads((out / "cen" / "max_range_m300_seed2" / "manifest.json").read_text())
    got = chan[(chan["arm"] == "cen") & (chan["dsrc.max_range_m"] == 300.0) & (chan["seed"] == 2)].iloc[0]
    assert got["wall_per_sim_s"] == pytest.approx(man["measured_wall_s"] / man["simulated_s"], abs=1e-4)
    assert got["wall_per_sim_s"] > 0 and got["peak_rss_mb"] == man["peak_rss_mb"] > 100
    assert "| cen | 600.0 | central |" in md and "Per run (the channel" in md and "wall_per_sim_s" in md
    assert (out / "study.png").stat().st_size > 0 and (out / "study_table.md").read_text() == md
    assert (out / "study_cost.png").stat().st_size > 10_000  # RMSE against wall_per_sim_s, per cell
    assert json.loads((out / "study.json").read_text())["name"] == "small"
    # resumed: nothing runs again
    kept = (out / "cen" / "max_range_m300_seed1" / "vehicles.csv").stat().st_mtime_ns
    assert run_study(study, out, workers=1, progress=False) == md
    assert (out / "cen" / "max_range_m300_seed1" / "vehicles.csv").stat().st_mtime_ns == kept


@pytest.mark.parametrize("change, match", [
    (("metrics = [", 'metrics = ["bogus_m", '), "metric bogus_m is not one a study computes"),
    (('host = "st000"', ""), "host_\\* metrics need"),
    (('x = "dsrc.max_range_m"', 'x = "dsrc.loss"'), "is none of the arms' grid settings"),
    (('name = "raw_only"', 'name = "cen"'), "two arms are named alike"),
    (('name = "raw_only"', 'name = "a b"'), "needs a name of letters"),
    (('seeds = "1-2"', 'seeds = "2-1"'), "runs backwards"),
    (("[table]", "[tabel]"), "unknown table"),
    (("duration_s = 2.0", "duration_s = -1.0"), "expected seconds > 0"),
    (('set = ["output.figures=false"]', 'set = ["output.figures=maybe"]'), "arm cen: .*output.figures"),
    (('name = "small"', 'name = "../escape"'), "needs a name of letters"),
    (('[table]', '[table]\nmechanisms = ["icl"]'), "names the mechanism icl, which no arm runs"),
    (('"raw", "centralized"', '"raw"'), None),
])
def test_bad_study_files_name_the_problem(tmp_path, change, match):
    text = SMALL.replace(*change)
    if match is None:  # both arms without a filter: the channel's and the filters' metrics cannot be had
        text, match = text.replace('"raw", "decentralized"', '"raw"'), "needs a filter mechanism"
        text = text.replace('metrics = ["rmse_m", "host_rmse_m", "loss_share"', 'metrics = ["rmse_m", "spread_m"')
    with pytest.raises(ConfigError, match=match):
        load_study(_write(tmp_path, text))


def test_a_study_file_that_is_not_text_is_one_error(tmp_path):
    (tmp_path / "b.toml").write_bytes(b"\xff\xfe[study]\n")
    with pytest.raises(ConfigError, match="not a UTF-8 text file"):
        load_study(tmp_path / "b.toml")


def test_a_refused_rerun_changes_nothing_and_a_missing_host_is_an_error(tmp_path, isolated_cache, capsys):
    """Another duration into the same folder is refused before study.json is touched; a
    host no run has leaves its metric empty, which is an error, not an empty table."""
    text = SMALL.replace('host = "st000"', 'host = "nobody"').replace("seeds = \"1-2\"", "seeds = [1]")
    text = text.replace('grid = { "dsrc.max_range_m" = [300.0, 600.0] }', 'grid = { "dsrc.max_range_m" = [300.0] }')
    f = _write(tmp_path, text)
    out = tmp_path / "out"
    assert main(["study", str(f), "--out", str(out), "--workers", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "metric host_rmse_m has no value in any run of the study (no run has a vehicle 'nobody')" in err
    marker = (out / "study.json").read_bytes()
    assert main(["study", str(f), "--out", str(out), "--workers", "1", "--duration", "3", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "made with other settings" in err and "sumo.duration_s" in err and err.count("\n") == 1
    assert (out / "study.json").read_bytes() == marker


def test_study_command_line_errors_are_one_line(tmp_path, capsys):
    assert main(["study", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: study") and "no such study file" in err and err.count("\n") == 1
    assert main(["study", str(_write(tmp_path, SMALL)), "--grid", "icl.alpha=0.1,0.2"]) == 2
    assert "the study has no grid setting icl.alpha" in capsys.readouterr().err
    out = tmp_path / "o"
    assert main(["study", str(_write(tmp_path, SMALL)), "--seeds", " , ", "--out", str(out)]) == 2
    assert "--seeds ' , ' lists no number" in capsys.readouterr().err and not out.exists()
    assert main(["study", str(_write(tmp_path, SMALL)), "--scheduler", "notanaddress", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--scheduler notanaddress: cannot reach a dask scheduler" in err and err.count("\n") == 1
    assert not out.exists()


def test_shipped_studies_load(isolated_cache):
    """Every study under studies/ reads and every one of its runs' scenarios resolves."""
    names = sorted(p.stem for p in STUDIES.glob("*.toml"))
    assert {"ring4", "stationary_networks", "penetration"} <= set(names)
    for name in names:
        study = load_study(STUDIES / name)
        assert study.name == name and set(study.metrics) <= set(STATISTICS)
    ring = load_study(STUDIES / "ring4", seeds=[7], grid={"icl.alpha": [0.3]})
    assert ring.seeds == (7,) and dict(ring.arms[0].grid) == {"icl.alpha": (0.3,)}


def test_seed_ranges():
    assert parse_ints("1-3,7", "--seeds") == [1, 2, 3, 7]
    for bad, match in (("1-x", "whole numbers or ranges"), ("1_000", "whole numbers or ranges"),
                       ("\u0661", "whole numbers or ranges"), ("1,1", "lists 1 twice"), ("1-3,2", "lists 2 twice")):
        with pytest.raises(ConfigError, match=match):
            parse_ints(bad, "--seeds")


def test_neighbours_within_counts_the_others_per_epoch():
    t = pd.DataFrame({"t_s": [0, 0, 0, 1, 1], "vehicle_id": ["h", "a", "b", "h", "a"],
                      "x_m": [0.0, 50.0, 500.0, 0.0, 200.0], "y_m": [0.0] * 5})
    assert neighbours_within(t, "h", (100.0, 1000.0)) == [0.5, 1.5]
    assert np.isnan(neighbours_within(t, "nobody", (100.0,))[0])


def test_signals_layout_stands_vehicles_at_traffic_lights(annarbor_net):
    """Every place lies on an approach to a traffic light, within the queue length of its
    stop line, and the places are at least the spacing apart."""
    import sumolib
    from sumolib.geomhelper import positionAtShapeOffset

    from icl_sumo.traffic.stationary import _random_places

    net = sumolib.net.readNet(str(annarbor_net))
    places = _random_places(net, 30, 100.0, np.random.default_rng(3), queue_length_m=60.0)
    assert len(places) == 30
    for lane, pos in places:
        assert "traffic_light" in lane.getEdge().getToNode().getType()
        assert 2.0 <= lane.getLength() - pos <= 62.0
    xy = np.array([positionAtShapeOffset(lane.getShape(), pos) for lane, pos in places])
    d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
    assert d[np.triu_indices(30, 1)].min() >= 100.0


def test_a_study_s_paired_comparison_is_checked_when_loaded(tmp_path):
    """compare_arms must name two arms with the same grid (the differences themselves:
    tests/experiment/test_analysis.py)."""
    text = SMALL.replace("[table]", '[table]\nreference = "centralized"\ncompare_arms = ["cen", "other"]')
    text = text.replace('name = "raw_only"\nset = [\'estimation.mechanisms=["raw", "decentralized"]\']',
                        'name = "other"\nset = [\'estimation.mechanisms=["raw", "centralized"]\']\n'
                        'grid = { "dsrc.max_range_m" = [300.0, 600.0] }')
    study = load_study(_write(tmp_path, text))
    assert study.reference == "centralized" and tuple(study.compare_arms) == ("cen", "other")
    with pytest.raises(ConfigError, match="compare_arms must name two different arms"):
        load_study(_write(tmp_path, text.replace('compare_arms = ["cen", "other"]', 'compare_arms = ["cen", "x"]')))
    with pytest.raises(ConfigError, match="the two arms need the same grid"):
        load_study(_write(tmp_path, text.replace('[300.0, 600.0] }', '[300.0] }', 1)))


def test_cost_points_join_each_cell_to_its_own_cost(tmp_path):
    """study_cost.png's points: a cell's RMSE beside the wall time of that cell (the same
    penetration and settings), not of every cell with its other settings; raw left out; a
    manifest whose peak is the process's gives no peak_rss_mb."""
    from icl_sumo.experiment.study import run_statistics
    from icl_sumo.report.plots import cost_points

    rows = []
    for pen, cost in ((0.1, 0.6), (1.0, 7.0)):
        for p, f in ((50, 0.5), (200, 1.0)):
            rows.append({"arm": "a", "penetration": pen, "estimation.n_particles": p, "mechanism": "run",
                         "statistic": "wall_per_sim_s", "mean": cost * f})
            for m, e in (("raw", 2.5), ("icl", 0.8 + (p == 50) * 0.1)):
                rows.append({"arm": "a", "penetration": pen, "estimation.n_particles": p, "mechanism": m,
                             "statistic": "rmse_m", "mean": e})
    d = cost_points(pd.DataFrame(rows), ["arm", "traffic.penetration", "estimation.n_particles"])
    assert len(d) == 4 and set(d["mechanism"]) == {"icl"}
    got = d.set_index(["penetration", "estimation.n_particles"])["_cost"]
    assert got[(1.0, 50)] == pytest.approx(3.5) and got[(0.1, 200)] == pytest.approx(0.6)
    with pytest.raises(KeyError, match="no column 'dsrc.max_neighbours'"):
        cost_points(pd.DataFrame(rows), ["arm", "dsrc.max_neighbours"])
    run = tmp_path / "r"
    run.mkdir()
    (run / "manifest.json").write_text(json.dumps({"measured_wall_s": 12.0, "simulated_s": 6.0,
                                                   "peak_rss_mb": 900.0, "peak_rss_scope": "process"}))
    assert run_statistics(run, None, ["wall_per_sim_s"]) == {"wall_per_sim_s": 2.0}
    assert np.isnan(run_statistics(run, None, ["peak_rss_mb"])["peak_rss_mb"])
