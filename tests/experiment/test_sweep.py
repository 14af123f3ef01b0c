"""Sweeps over penetration x seeds on dask worker processes, resumable."""

from __future__ import annotations

import json
import os

import numpy as np
import pandas as pd
import pytest

from icl_sumo.errors import ConfigError
from icl_sumo.experiment.sweep import sweep
from icl_sumo.settings import PROJECT_ROOT

CROSSROAD = PROJECT_ROOT / "scenarios" / "crossroad4"
SETS = ["sumo.duration_s=2.0", 'estimation.mechanisms=["raw"]']


@pytest.mark.slow
def test_sweep_on_dask_workers_and_resume(tmp_path, isolated_cache):
    out = tmp_path / "sw"
    table = sweep(CROSSROAD, [0.5, 1.0], [1, 2], out, overrides=SETS, workers=2, progress=False, log=lambda m: None)
    assert sorted(set(zip(table["penetration"], table["seed"]))) == [(0.5, 1), (0.5, 2), (1.0, 1), (1.0, 2)]
    assert (out / "sweep_rmse.png").stat().st_size > 0
    # penetration 0.5 connects a subset of the vehicles connected at 1.0 (same seed)
    v05 = set(pd.read_csv(out / "pen0.5_seed1" / "vehicles.csv")["vehicle_id"])
    v10 = set(pd.read_csv(out / "pen1_seed1" / "vehicles.csv")["vehicle_id"])
    assert v05 <= v10 and len(v10) == 4
    # ... and each of them has the same pseudo-ranges, so the same raw fix, at both rates
    # (common random numbers: paired comparisons across penetration rates)
    cols = ["t_s", "vehicle_id", "raw_x_m", "raw_y_m", "raw_err_m"]
    r05 = pd.read_csv(out / "pen0.5_seed1" / "vehicles.csv")[cols]
    r10 = pd.read_csv(out / "pen1_seed1" / "vehicles.csv")[cols]
    r10 = r10[r10["vehicle_id"].isin(v05)]
    key = ["vehicle_id", "t_s"]
    pd.testing.assert_frame_equal(r05.sort_values(key).reset_index(drop=True), r10.sort_values(key).reset_index(drop=True))
    # the paired table: per seed, the rate-0.5 vehicles at both rates; their raw errors agree
    paired = pd.read_csv(out / "sweep_paired.csv")
    raw = paired[(paired["mechanism"] == "raw") & (paired["seed"] == 1)].set_index("penetration")
    assert set(raw.index) == {0.5, 1.0} and (raw["panel_penetration"] == 0.5).all()
    assert raw.loc[0.5, "rmse_m"] == raw.loc[1.0, "rmse_m"] and raw.loc[0.5, "n"] == raw.loc[1.0, "n"] == len(r05)
    overall = table[(table["mechanism"] == "raw") & (table["seed"] == 1)].set_index("penetration")
    assert raw.loc[0.5, "rmse_m"] == pytest.approx(overall.loc[0.5, "rmse_m"], abs=1e-4)

    # an unfinished run is moved aside and redone; complete runs are kept as they are
    manifest = out / "pen1_seed2" / "manifest.json"
    data = json.loads(manifest.read_text())
    data["status"] = "interrupted"
    manifest.write_text(json.dumps(data))
    kept = (out / "pen0.5_seed1" / "vehicles.csv").stat().st_mtime_ns
    messages = []
    again = sweep(CROSSROAD, [0.5, 1.0], [1, 2], out, overrides=SETS, workers=1, progress=False, log=messages.append)
    assert messages == ["3 of 4 runs already complete; running 1"]
    assert (out / "pen1_seed2.unfinished-1").is_dir()
    assert (out / "pen0.5_seed1" / "vehicles.csv").stat().st_mtime_ns == kept
    assert len(again) == len(table)


def test_sweep_rejects_bad_grid_before_writing(tmp_path):
    with pytest.raises(ConfigError, match="out of range"):
        sweep(CROSSROAD, [1.5], [1], tmp_path / "x", overrides=SETS, progress=False)
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_a_grid_over_any_setting_with_intervals_over_seeds(tmp_path, isolated_cache):
    """``grid`` takes any setting: the product of its values x seeds runs, each cell in a
    folder named by its values; sweep_stats.csv has, per cell x mechanism x statistic, the
    mean over seeds and the 95 % t-interval over the seeds' values; the figure and the
    Markdown table are written."""
    from scipy import stats

    out = tmp_path / "grid"
    grid = {"dsrc.max_range_m": [300.0, 600.0], "estimation.n_particles": [50]}
    sets = ["sumo.duration_s=2.0", 'estimation.mechanisms=["raw","centralized"]']
    table = sweep(CROSSROAD, [], [1, 2, 3], out, grid=grid, overrides=sets, workers=1, progress=False,
                  log=lambda m: None)
    assert (out / "max_range_m300_n_particles50_seed2" / "summary.csv").exists()
    assert sorted(set(table["dsrc.max_range_m"])) == [300.0, 600.0] and set(table["seed"]) == {1, 2, 3}
    ci = pd.read_csv(out / "sweep_stats.csv")
    assert {"dsrc.max_range_m", "estimation.n_particles", "mechanism", "statistic", "mean", "ci_low", "ci_high",
            "n_seeds"} <= set(ci.columns)
    assert len(ci) == 2 * 2 * 4  # cells x mechanisms x statistics
    row = ci[(ci["dsrc.max_range_m"] == 600.0) & (ci["mechanism"] == "centralized") & (ci["statistic"] == "rmse_m")].iloc[0]
    v = table[(table["dsrc.max_range_m"] == 600.0) & (table["mechanism"] == "centralized")]["rmse_m"].to_numpy(float)
    half = stats.t.ppf(0.975, 2) * v.std(ddof=1) / np.sqrt(3)
    assert row["n_seeds"] == 3 and row["mean"] == pytest.approx(v.mean(), abs=1e-4)
    assert row["ci_low"] == pytest.approx(v.mean() - half, abs=1e-4) and row["ci_high"] == pytest.approx(v.mean() + half, abs=1e-4)
    assert (out / "sweep_ci.png").stat().st_size > 0 and not (out / "sweep_paired.csv").exists()
    assert "| dsrc.max_range_m | estimation.n_particles | mechanism |" in (out / "sweep_stats.md").read_text()
    # resuming finds every run complete
    messages = []
    sweep(CROSSROAD, [], [1, 2, 3], out, grid=grid, overrides=sets, workers=1, progress=False, log=messages.append)
    assert messages == ["6 of 6 runs already complete; running 0"]


@pytest.mark.parametrize("items, match", [
    (["dsrc.max_range_m"], "not of the form"),
    (["=1,2"], "not of the form"),
    (["dsrc.max_range_m=300", "dsrc.max_range_m=600"], "twice"),
    (["dsrc.max_range_m=300,300"], "a value twice"),
    (["dsrc.max_range_m="], "no values"),
    (["dsrc.max_range_m=1e3,1000"], "a value twice"),
    (["seed=1,2"], "--seeds"),
])
def test_bad_grid_options_are_named(items, match):
    from icl_sumo.experiment.sweep import parse_grid

    with pytest.raises(ConfigError, match=match):
        parse_grid(items)


def test_grid_values_keep_lists_whole():
    from icl_sumo.experiment.sweep import parse_grid

    g = parse_grid(['estimation.mechanisms=["raw","icl"],["raw"]', "icl.rule=varmin,random", "dsrc.loss=true,false"])
    assert g == {"estimation.mechanisms": [["raw", "icl"], ["raw"]], "icl.rule": ["varmin", "random"],
                 "dsrc.loss": [True, False]}


def test_a_setting_added_after_a_run_does_not_make_it_differ(tmp_path):
    """A complete run from before a setting existed (its config.toml lacks the key) still
    matches when that setting is requested at its default, and not otherwise."""
    import tomli_w

    from icl_sumo.experiment.sweep import resolved_settings, settings_diff
    from icl_sumo.scenario import load_scenario

    wanted = resolved_settings(load_scenario(CROSSROAD))
    old = tomllib_loads_flat_minus(wanted, "host.")
    (tmp_path / "config.toml").write_text(tomli_w.dumps(old))
    assert settings_diff(tmp_path, wanted) == []
    changed = dict(wanted, **{"host.start_s": 5.0})
    assert settings_diff(tmp_path, changed) == ["host.start_s: '(unset)' there, 5.0 requested"]


def test_a_run_from_before_keys_moved_compares_under_the_new_keys(tmp_path):
    """A run whose config.toml has the flat [estimation] of before the split
    (``estimation.recovery_fraction``) is the same settings as one with
    ``estimation.recovery.fraction``: an old sweep folder still resumes."""
    import tomli_w

    from icl_sumo.experiment.sweep import resolved_settings, settings_diff
    from icl_sumo.scenario import MOVED_KEYS, load_scenario

    wanted = resolved_settings(load_scenario(CROSSROAD))
    back = {new: old for old, new in MOVED_KEYS.items() if old.startswith("estimation.") and new in wanted}
    assert "estimation.recovery.fraction" in back
    old = {back.get(k, k): v for k, v in wanted.items()}
    (tmp_path / "config.toml").write_text(tomli_w.dumps(tomllib_loads_flat_minus(old, "-")))
    assert "recovery_fraction" in (tmp_path / "config.toml").read_text()
    assert settings_diff(tmp_path, wanted) == []
    changed = dict(wanted, **{"estimation.recovery.fraction": 0.2})
    assert settings_diff(tmp_path, changed) == ["estimation.recovery.fraction: 1.0 there, 0.2 requested"]


def tomllib_loads_flat_minus(flat: dict, prefix: str) -> dict:
    """The nested settings of ``flat`` without the keys under ``prefix`` (an older config.toml)."""
    nested: dict = {}
    for key, value in flat.items():
        if key.startswith(prefix):
            continue
        *path, last = key.split(".")
        d = nested
        for part in path:
            d = d.setdefault(part, {})
        d[last] = value
    return nested


def test_a_sweep_folder_is_locked_while_it_runs(tmp_path):
    from icl_sumo.errors import IclError
    from icl_sumo.experiment.sweep import folder_lock

    with folder_lock(tmp_path, "sweep"):
        with pytest.raises(IclError, match=rf"{tmp_path} is in use: another sweep \(process {os.getpid()}\) is running"):
            with folder_lock(tmp_path, "sweep"):
                pass
    with folder_lock(tmp_path, "sweep"):  # released when the block ends
        pass


def test_a_run_left_running_by_a_stopped_worker_is_closed_as_interrupted(tmp_path):
    from icl_sumo.experiment.run import close_abandoned_run

    run = tmp_path / "pen1_seed1"
    run.mkdir()
    (run / "manifest.json").write_text(json.dumps({"status": "running", "seed": 1}))
    rows = "t_s,vehicle_id,raw_err_m\n0.1,a,1.0\n0.1,b,2.0\n0.2,a,3.0\n0.2,b,4"  # the last line cut short
    (run / "vehicles.csv").write_text(rows)
    (run / ".vehicles.csv.x.tmp").write_text("half")
    (run / ".space_reserve").write_bytes(b"\0" * 10)
    assert close_abandoned_run(run, "SIGTERM", "the sweep was stopped")
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["status"] == "interrupted" and manifest["signal"] == "SIGTERM"
    assert (run / "vehicles.csv").read_text().endswith("3.0\n")
    assert sorted(p.name for p in run.iterdir()) == ["manifest.json", "summary.csv", "vehicles.csv"]
    overall = pd.read_csv(run / "summary.csv").query("vehicle_id == 'ALL'")
    assert overall["rmse_m"].iloc[0] == pytest.approx(np.sqrt((1 + 4 + 9) / 3), abs=1e-3)
    # a run that closed itself, or a folder that is no run, is left alone
    assert not close_abandoned_run(run, "SIGTERM", "again")
    assert not close_abandoned_run(tmp_path / "nothing", "SIGTERM", "x")


@pytest.mark.parametrize("damage", ["delete", "empty", "no overall rows"])
def test_a_complete_run_whose_summary_is_lost_is_run_again(tmp_path, isolated_cache, damage):
    out = tmp_path / "sw"
    sweep(CROSSROAD, [1.0], [1], out, overrides=SETS, workers=1, progress=False, log=lambda m: None)
    summary = out / "pen1_seed1" / "summary.csv"
    if damage == "delete":
        summary.unlink()
    elif damage == "empty":
        summary.write_text("")
    else:
        summary.write_text(summary.read_text().splitlines()[0] + "\n")
    messages = []
    table = sweep(CROSSROAD, [1.0], [1], out, overrides=SETS, workers=1, progress=False, log=messages.append)
    assert messages[0].startswith("note: pen1_seed1: ") and messages[0].endswith("it is set aside and run again")
    assert (out / "pen1_seed1.unfinished-1").is_dir() and summary.is_file() and len(table) == 1


@pytest.mark.slow
def test_a_user_error_in_a_worker_is_one_line_without_its_traceback(tmp_path, isolated_cache, capfd):
    from icl_sumo.experiment.sweep import RunsFailed

    with pytest.raises(RunsFailed, match=r"2 run\(s\) of the sweep failed, first: pen1_seed\d: gnss\.start_utc = "
                                         r"2015-10-08T01:00:00Z: only 0 healthy satellite"):
        sweep(CROSSROAD, [1.0], [1, 2], tmp_path / "sw", workers=2, progress=False, log=lambda m: None,
              overrides=[*SETS, "gnss.start_utc=2015-10-08T01:00:00Z"])
    err = capfd.readouterr().err
    assert "Compute Failed" not in err and "Traceback" not in err, err


@pytest.mark.slow
@pytest.mark.parametrize("how", ["SIGTERM to the sweep", "Ctrl-C to the process group"])
def test_stopping_a_two_worker_sweep_marks_every_run_interrupted(tmp_path, isolated_cache, how):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "sw"
    env = {**os.environ, "PYTHONPATH": str(PROJECT_ROOT), "MPLBACKEND": "Agg"}
    proc = subprocess.Popen([sys.executable, "-m", "icl_sumo", "sweep", str(CROSSROAD), "--penetration", "1.0",
                             "--seeds", "1,2", "--duration", "600", "--out", str(out), "--workers", "2",
                             "--no-progress", "--set", SETS[1]], env=env, cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.time() + 240
    while time.time() < deadline and len(list(out.glob("*/vehicles.csv"))) < 2:
        time.sleep(0.2)
    time.sleep(2)
    if how.startswith("SIGTERM"):
        proc.send_signal(signal.SIGTERM)
    else:
        os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=180)
    assert proc.returncode == (143 if how.startswith("SIGTERM") else 130), err
    assert "Traceback" not in err and "leaked semaphore" not in err, err
    statuses = {p.parent.name: json.loads(p.read_text())["status"] for p in out.glob("*/manifest.json")}
    assert statuses == {"pen1_seed1": "interrupted", "pen1_seed2": "interrupted"}, statuses
    for name in statuses:
        assert (out / name / "vehicles.csv").read_bytes().endswith(b"\n")


def test_a_cluster_worker_takes_its_share_of_its_host_s_cores():
    """Through a scheduler the runs' compiled kernels take cores // task slots on the
    worker's host (two workers of one slot each on this host: half the cores each), not
    numba's default of every core; outside a worker nothing is decided."""
    from dask.distributed import Client, LocalCluster

    from icl_sumo.experiment.sweep import worker_core_share

    assert worker_core_share() is None
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=":0",
                      silence_logs=40) as cluster, Client(cluster) as client:
        got = client.gather([client.submit(worker_core_share, pure=False) for _ in range(2)])
    assert got == [max(1, (os.cpu_count() or 1) // 2)] * 2
