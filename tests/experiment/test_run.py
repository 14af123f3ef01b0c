"""End-to-end runs on real SUMO (the Plymouth crossroad): outputs, reproducibility,
error messages and interruption."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pandas as pd
import pytest

from icl_sumo.cli import main
from icl_sumo.settings import PROJECT_ROOT

CROSSROAD = str(PROJECT_ROOT / "scenarios" / "crossroad4")
SHORT = ["--duration", "5", "--set", 'estimation.mechanisms=["raw"]']


def _run(tmp_path, name, *extra):
    out = tmp_path / name
    rc = main(["run", CROSSROAD, "--out", str(out), "--no-progress", *SHORT, *extra])
    assert rc == 0
    return out


def test_run_writes_complete_outputs(tmp_path, isolated_cache):
    out = _run(tmp_path, "a")
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "complete"
    assert "--seed" in manifest["sumo_command"] and manifest["sumo_command"].startswith("sumo ")
    assert all(len(h) == 64 for h in manifest["inputs"].values())
    table = pd.read_csv(out / "vehicles.csv")
    assert set(table["vehicle_id"]) == {"st000", "st001", "st002", "st003"}
    assert len(table) == 4 * 50  # 5 s at 10 Hz, four connected vehicles
    # raw GNSS error is of the size of a single-frequency receiver's (metres, not mm or km)
    assert 0.3 < table["raw_err_m"].mean() < 10.0
    summary = pd.read_csv(out / "summary.csv")
    assert set(summary["vehicle_id"]) == {"ALL", "st000", "st001", "st002", "st003"}
    assert (out / "config.toml").read_text().count("[gnss]") == 1
    for png in ("error_cdf.png", "error_time.png", "error_scatter.png", "consistency.png"):
        assert (out / png).stat().st_size > 10_000


def test_same_seed_identical_files_different_seed_differs(tmp_path, isolated_cache):
    a, b = _run(tmp_path, "a"), _run(tmp_path, "b")
    c = _run(tmp_path, "c", "--seed", "2")
    for name in ("vehicles.csv", "summary.csv", "config.toml"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    assert (a / "vehicles.csv").read_bytes() != (c / "vehicles.csv").read_bytes()


def test_lateral_process_runs_are_seeded_and_move_the_truth_across_the_lanes(tmp_path, isolated_cache):
    # the ideal world with the lateral process alone against the ideal world (no offsets)
    a = _run(tmp_path, "la", "--set", "world=ideal", "--set", "lateral.model=process")
    b = _run(tmp_path, "lb", "--set", "world=ideal", "--set", "lateral.model=process")
    assert (a / "vehicles.csv").read_bytes() == (b / "vehicles.csv").read_bytes()
    none = pd.read_csv(_run(tmp_path, "ln", "--set", "world=ideal") / "vehicles.csv")
    wandered = pd.read_csv(a / "vehicles.csv")
    moved = ((wandered["x_m"] - none["x_m"]) ** 2 + (wandered["y_m"] - none["y_m"]) ** 2) ** 0.5
    assert 0.0 < moved.min() and moved.max() < 1.5  # the offsets of sigma 0.3 m, in every row
    # the GNSS sees the wandered truth: the raw fixes' errors are against it, not SUMO's centre line
    # (the same keyed errors about another position: the fix moved with the car)
    for c in ("x", "y"):
        err_w, err_n = wandered[f"raw_{c}_m"] - wandered[f"{c}_m"], none[f"raw_{c}_m"] - none[f"{c}_m"]
        assert (err_w - err_n).abs().max() < 0.05 and (wandered[f"raw_{c}_m"] - none[f"raw_{c}_m"]).abs().max() > 0.05
    assert "[lateral]" in (a / "config.toml").read_text()


def test_zero_noise_run_reproduces_truth(tmp_path, isolated_cache):
    out = _run(tmp_path, "z", "--set", "gnss.zero_noise=true", "--set", "gnss.receiver.kind=wls")
    table = pd.read_csv(out / "vehicles.csv")
    assert table["raw_err_m"].max() < 1e-3


@pytest.mark.parametrize(
    "args, message",
    [
        (["--penetration", "1.5"], "traffic.penetration = 1.5 is out of range"),
        (["--duration", "-5"], "sumo.duration_s = -5.0 is out of range"),
        (["--set", "network.name=atlantis"], "atlantis"),
        (["--set", "gnss.start_utc=2030-01-01T00:00:00Z"], "has no valid orbits for 2030-01-01T00:00:00Z"),
        (["--set", "gnss.ephemeris_file=gnss/missing.22n"], "ICL_SUMO_DATA"),
        (["--set", "gnss.epoch_rate_hz=3"], "gnss.epoch_rate_hz = 3"),
    ],
)
def test_bad_input_one_line_no_traceback_no_output(tmp_path, isolated_cache, args, message):
    out = tmp_path / "bad"
    proc = subprocess.run(
        [sys.executable, "-m", "icl_sumo", "run", CROSSROAD, "--out", str(out), "--no-progress", *args],
        capture_output=True, text=True, env={**os.environ, "ICL_SUMO_CACHE": str(isolated_cache)},
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], proc.stderr
    assert not out.exists()


def test_missing_data_folder_names_the_setting(tmp_path, isolated_cache):
    proc = subprocess.run(
        [sys.executable, "-m", "icl_sumo", "network", "build", "plymouth"],
        capture_output=True, text=True,
        env={**os.environ, "ICL_SUMO_CACHE": str(tmp_path / "c"), "ICL_SUMO_DATA": str(tmp_path / "nodata")},
    )
    assert proc.returncode == 2 and "ICL_SUMO_DATA" in proc.stderr and "Traceback" not in proc.stderr


def test_interrupted_run_is_flagged_and_readable(tmp_path, isolated_cache):
    out = tmp_path / "int"
    proc = subprocess.Popen(
        [sys.executable, "-m", "icl_sumo", "run", CROSSROAD, "--out", str(out), "--no-progress", "--duration", "300",
         "--set", 'estimation.mechanisms=["raw"]'],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "ICL_SUMO_CACHE": str(isolated_cache)},
    )
    vehicles = out / "vehicles.csv"
    deadline = time.time() + 120
    while time.time() < deadline and (not vehicles.exists() or vehicles.stat().st_size < 20_000):
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "interrupted"
    table = pd.read_csv(vehicles)  # whole lines only
    assert len(table) > 0 and table["raw_err_m"].notna().all()
    assert (out / "summary.csv").exists()


def test_a_runs_peak_memory_is_its_own_not_what_the_process_held_before(tmp_path, isolated_cache):
    """Two runs in one process (a sweep with --workers 1): the second run's peak_rss_mb
    does not carry the 800 MB that the process touched and freed between them."""
    import numpy as np

    first = json.loads((_run(tmp_path, "a") / "manifest.json").read_text())
    big = np.ones(100_000_000)  # 800 MB, touched
    assert big.sum() == 1e8
    del big
    second = json.loads((_run(tmp_path, "b") / "manifest.json").read_text())
    assert second["peak_rss_scope"] == "run"
    assert 50 < second["peak_rss_mb"] < first["peak_rss_mb"] + 400


def test_manifest_commands_replay_the_traffic_with_the_sumo_binary(tmp_path, isolated_cache):
    import gzip
    import shlex

    from icl_sumo.network.build import sumo_binary

    out = _run(tmp_path, "replay")
    manifest = json.loads((out / "manifest.json").read_text())
    cmd = shlex.split(manifest["sumo_warmup_command"])
    k = cmd.index("--save-state.files")
    cached, cmd[k + 1] = cmd[k + 1], str(tmp_path / "replayed.xml.gz")
    subprocess.run([str(sumo_binary("sumo")), *cmd[1:]], check=True, capture_output=True)

    def snapshot(path):
        text = gzip.open(path).read().decode()
        return text[text.index("<snapshot"):]  # after the header (tool name, time stamp)

    assert snapshot(tmp_path / "replayed.xml.gz") == snapshot(cached)
    # the measured run's command starts from that state
    run_cmd = shlex.split(manifest["sumo_command"])
    assert run_cmd[run_cmd.index("--load-state") + 1] == cached
    proc = subprocess.run([str(sumo_binary("sumo")), *run_cmd[1:], "--end", "3"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    # ... and the run folder's SUMO configuration is the same run, for sumo-gui
    assert manifest["sumo_gui"] == "sumo-gui -c replay.sumocfg"
    cfg = (out / "replay.sumocfg").read_text()
    assert cached in cfg and 'name="replay.sumocfg"' not in cfg
    proc = subprocess.run([str(sumo_binary("sumo")), "-c", str(out / "replay.sumocfg"), "--end",
                           str(float(run_cmd[run_cmd.index("--begin") + 1]) + 1.0)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


FULLER_HURON = str(PROJECT_ROOT / "scenarios" / "fuller_huron")


def test_fuller_huron_runs_end_to_end_and_the_filters_map_changes_only_the_filters(tmp_path, isolated_cache):
    # the scenario's traffic, shortened: 30 s of warm-up, 5 min of demand, 2 s measured
    short = ["--duration", "2", "--set", "sumo.warmup_s=30", "--set", "demand.peak_end_s=300", "--set",
             "demand.end_s=300", "--set", 'estimation.mechanisms=["raw", "centralized"]', "--set",
             "output.figures=false", "--set", "output.record_every_s=0.1"]
    runs = {}
    for kind in ("exact", "chords"):
        out = runs[kind] = tmp_path / kind
        assert main(["run", FULLER_HURON, "--out", str(out), "--no-progress", *short,
                     "--set", f"network.filter_map={kind}"]) == 0
        assert json.loads((out / "manifest.json").read_text())["status"] == "complete"
        assert f'filter_map = "{kind}"' in (out / "config.toml").read_text()
    exact, chords = (pd.read_csv(runs[k] / "vehicles.csv") for k in ("exact", "chords"))
    assert len(exact) >= 5 * 20 and exact["lane_id"].str.len().gt(0).all()  # a few cars, 2 s at 10 Hz
    truth = ["t_s", "vehicle_id", "x_m", "y_m", "lane_id", "raw_x_m", "raw_y_m"]
    assert exact[truth].equals(chords[truth])  # the same traffic and fixes: only the filters' map differs
    assert not exact["centralized_x_m"].equals(chords["centralized_x_m"])


def test_a_bursty_congested_run_reports_busy_ratios_and_burst_lengths(tmp_path, isolated_cache):
    out = tmp_path / "ge"
    rc = main(["run", CROSSROAD, "--out", str(out), "--no-progress", "--duration", "5",
               "--set", 'estimation.mechanisms=["raw", "decentralized", "icl"]', "--set", "estimation.n_particles=20",
               "--set", "dsrc.bursts=gilbert_elliott", "--set", "dsrc.congestion=true",
               "--set", "icl.max_particle_bytes=400"])
    assert rc == 0
    dsrc = json.loads((out / "manifest.json").read_text())["dsrc"]
    assert dsrc["burst_model"] == "gilbert_elliott" and dsrc["congestion"] is True
    assert set(dsrc["busy_ratio"]) == {"decentralized", "icl"}
    assert dsrc["busy_ratio"]["icl"]["mean"] > dsrc["busy_ratio"]["decentralized"]["mean"]
    assert {"channel", "decentralized", "icl"} <= set(dsrc["bursts"])
    # 20 particles of the run's satellites do not fit 400 B: a resample of 400 // (4 S) is sent
    s = dsrc["packet_satellites"]
    assert dsrc["packet_bytes"]["icl"] - dsrc["packet_bytes"]["decentralized"] == 2 + 4 * s + 4 * (400 // (4 * s)) * s
    table = pd.read_csv(out / "dsrc.csv")
    assert {"delivered_icl", "measured_pdr_icl", "configured_pdr_decentralized"} <= set(table.columns)
    assert (table["delivered_icl"] <= table["delivered"]).all()
