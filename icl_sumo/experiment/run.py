"""One run of a scenario: the stepping loop and its outputs.

The loop is the only place that knows the order of the components (docs/design.md, data flow):
SUMO truth -> penetration -> GNSS -> receiver fixes -> DSRC channel -> estimators -> recorder.

Outputs in the run folder:

- ``config.toml``: the fully resolved scenario;
- ``manifest.json``: seed, package versions, input hashes, the SUMO command line, the
  status (``running`` / ``complete`` / ``interrupted`` / ``failed``) and timings;
- ``vehicles.csv``: one row per recorded step and connected vehicle, streamed;
  ``agreement.csv``: per recorded step and filter mechanism, the spread and the error of
  the vehicles' common-error estimates;
- ``dsrc.csv``: packets attempted and delivered by distance;
- ``summary.csv`` and figures at the end (also, flagged, after an interruption).

Everything that can be checked is checked before the run folder exists (docs/faults.md):
``--out``, the scenario, the data files, the satellites above the mask over the whole run,
SUMO's options, and the cached network, routes, warm-up state and lane map (each verified
against its SHA-256 and rebuilt when broken). A user error there is one line and leaves
nothing behind. Once the folder exists, the manifest always ends ``complete``,
``interrupted`` (Ctrl-C or SIGTERM, also a second one while the summary is written) or
``failed`` (with the one-line error, e.g. a full disk).
"""

from __future__ import annotations

import dataclasses
import errno
import importlib.metadata
import os
import platform
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd
import tomli_w

from ..comms.channel import DsrcChannel, Links
from ..comms.packet import packet_sizes
from ..errors import ConfigError, DataError, IclError
from ..estimation import registry
from ..estimation.inputs import EstimatorInput
from ..estimation.runner import MechanismRunner
from ..gnss.ephemeris import Ephemeris
from ..gnss.motion import ConstantVelocity
from ..gnss.receiver import ReceiverBank
from ..gnss.simulator import GnssSimulator, raw_fixes
from ..gnss.time import utc_to_gps_s
from .interrupts import HeldSignals, Terminated, signal_name
from .memory import RunPeak, keep_freed_memory, peak_rss_mb
from .threads import one_blas_thread
from ..network.build import ensure_network, sumo_binary
from ..network.geo import GeoFrame, elevation_azimuth
from ..network.filter_map import filter_lane_map, prepare_filter_map
from ..network.lanes import LaneMap, lane_arrays_cached
from ..network.map_error import filters_lane_map
from ..network.streets import ANN_ARBOR_DOWNTOWN_LONLAT, StreetMap
from ..report.summary import format_overall, summarize_file
from ..scenario import Scenario, scenario_to_dict
from ..settings import check_not_dangling, data_file, file_sha256
from ..settings.files import read_json
from ..traffic.prepare import check_sumo_options, prepare_traffic, scenario_route_file  # noqa: F401 (re-exported)
from ..traffic.sumo import SumoSession
from ..traffic.warmup import ensure_warm_state, warmup_replay_command
from ..truth.lateral import LateralWander
from ..truth.replay import HostPlan, HostReplay, plan_host
from ..truth.source import TruthSource
from .progress import Progress, StageClock
from .record import RunRecorder, SpaceReserve, atomic_write_csv, atomic_write_json, atomic_write_text, write_error

#: the manifest's ``wall_timeline_s`` gets a point every this many simulated seconds
TIMELINE_S = 10.0


@dataclass(frozen=True)
class RunSeeds:
    """Independent seeds of the components, all derived from the run's root seed."""

    sumo: int
    penetration_key: int
    demand: int
    gnss: np.random.SeedSequence
    estimation: np.random.SeedSequence
    dsrc_key: int
    map_error: np.random.SeedSequence  # the filters' map error field (network/map_error.py)
    lateral_key: int = 0  # the lateral offsets' keyed draws ([lateral] model = "process")

    @classmethod
    def from_root(cls, seed: int) -> "RunSeeds":
        # spawn(8): child i depends only on (seed, i), so the first six are those of every
        # earlier release (same draws); the seventh is the map error field's, the eighth the
        # lateral offsets'
        sumo_ss, pen_ss, demand_ss, gnss_ss, est_ss, dsrc_ss, map_ss, lat_ss = np.random.SeedSequence(seed).spawn(8)
        return cls(
            sumo=int(sumo_ss.generate_state(1)[0] % (2**31 - 1)),
            penetration_key=int(pen_ss.generate_state(2, dtype=np.uint64)[0]),
            demand=int(demand_ss.generate_state(1)[0] % (2**31 - 1)),
            gnss=gnss_ss,
            estimation=est_ss,
            dsrc_key=int(dsrc_ss.generate_state(2, dtype=np.uint64)[0]),
            map_error=map_ss,
            lateral_key=int(lat_ss.generate_state(2, dtype=np.uint64)[0]),
        )


@dataclass(frozen=True)
class RunInputs:
    """Everything a run reads, resolved and validated before any output is written."""

    net_path: Path
    route_paths: tuple[Path, ...]
    frame: GeoFrame
    sumo_cmd: tuple[str, ...]  # the measured run (from the warm-up state, if any)
    warmup_cmd: tuple[str, ...] | None  # the warm-up that makes the state
    state_path: Path | None
    input_hashes: dict
    seeds: RunSeeds
    ephemeris: Ephemeris  # loaded and checked to cover the run's GNSS time
    provenance: dict  # SHA-256 of every input file (SUMO inputs and the ephemeris)
    ephemeris_notes: tuple[str, ...] = ()  # broadcast records left out (orbit disagrees with its neighbours)
    host: HostPlan | None = None  # the replayed host ([host]), read, checked and matched


#: Satellites a receiver needs for a fix (x, y, z or height, clock).
MIN_SATS_FOR_FIX = 4
#: Interval of the check that enough satellites are up over the whole run (s).
SATELLITE_CHECK_STEP_S = 10.0


def prepare(scenario: Scenario, *, log: Callable[[str], None] | None = None) -> RunInputs:
    """Build or fetch from cache the network and routes; validate the scenario's inputs.

    Cheap checks come before slow builds: the network (seconds), then the ephemeris and
    the satellites above the mask over the whole run, then the routes. ``log`` receives
    the one-line notes of the cache (a broken entry rebuilt).
    """
    seeds = RunSeeds.from_root(scenario.seed)
    gnss_steps_per_epoch(scenario)
    check_measures(scenario)
    route_file = scenario_route_file(scenario.sumo, scenario.folder)
    net_path = ensure_network(scenario.network.name, log=log)
    frame = GeoFrame.from_net_file(net_path, scenario.network.ground_height_m)
    host = _plan_host(scenario, net_path, frame)
    eph_path = data_file(scenario.gnss.ephemeris_file, "gnss.ephemeris_file")
    ephemeris = Ephemeris.from_rinex(eph_path)
    check_satellites(scenario, ephemeris, frame)
    traffic = prepare_traffic(net_path, scenario.sumo, scenario.demand, scenario.stationary, route_file=route_file,
                              demand_seed=seeds.demand, sumo_seed=seeds.sumo, log=log, lateral=scenario.lateral)
    hashes = traffic.input_hashes
    if scenario.gnss.canyon != "none":
        lane_arrays_cached(net_path, log=log)  # the streets' lanes (the truth's), made now, not inside the run
    map_inputs: tuple[Path, ...] = ()
    if any(m != "raw" for m in scenario.estimation.mechanisms):
        # made (or repaired) now, not inside the run; the city network's file is an input of the run
        map_inputs = prepare_filter_map(net_path, scenario.network, log=log)
    provenance = {**hashes, str(eph_path): file_sha256(eph_path), **{str(p): file_sha256(p) for p in map_inputs}}
    if host is not None:
        provenance[str(host.path)] = file_sha256(host.path)
    return RunInputs(net_path, traffic.route_paths, frame, traffic.sumo_cmd, traffic.warmup_cmd, traffic.state_path,
                     hashes, seeds, ephemeris, provenance, tuple(ephemeris.flag_notes()), host)


def check_measures(scenario: Scenario) -> None:
    """ConfigError (one line, before anything is built or written) for a run that could
    not measure anything: a measured period shorter than one SUMO step, or no vehicle that
    can be connected (penetration 0 without a host, which is always connected). A run that
    still records no row (no connected vehicle ever on the network) ends ``empty``."""
    steps = int(round(scenario.sumo.duration_s / scenario.sumo.step_length_s))
    if steps < 1:
        raise ConfigError(f"sumo.duration_s = {scenario.sumo.duration_s:g} measures nothing: it is shorter than one SUMO "
                          f"step (sumo.step_length_s = {scenario.sumo.step_length_s:g}); give a longer --duration")
    if scenario.traffic.penetration == 0.0 and not scenario.host.enabled:
        raise ConfigError("traffic.penetration = 0 connects no vehicle, so the run would measure nothing; give a rate "
                          "above 0 (--penetration), or a [host], which is always connected")


def _plan_host(scenario: Scenario, net_path: Path, frame: GeoFrame) -> HostPlan | None:
    """The scenario's host (``[host]``) read, checked on the network and matched to its
    edges (truth/replay.py), or None without one."""
    if not scenario.host.enabled:
        return None
    import sumolib

    net = sumolib.net.readNet(str(net_path), withInternal=False, withPrograms=False)
    return plan_host(scenario.host, net, frame, scenario.network.name)


def check_satellites(scenario: Scenario, ephemeris: Ephemeris, frame: GeoFrame) -> None:
    """DataError unless at least :data:`MIN_SATS_FOR_FIX` healthy satellites stand above
    ``gnss.elevation_mask_deg`` at the network's centre (where the simulator looks) at every
    ``SATELLITE_CHECK_STEP_S`` of the run and at its end: a run without fixes would record
    nothing but NaN."""
    g = scenario.gnss
    t0 = utc_to_gps_s(g.start_utc)
    duration_s = scenario.sumo.duration_s
    ephemeris.select(t0)  # a DataError now, before any output, if the file does not cover it
    ephemeris.select(t0 + duration_s)
    ref_ecef_m = frame.lonlat_to_ecef(*frame.xy_to_lonlat(*frame.centre_xy()))
    for dt_s in np.r_[np.arange(0.0, duration_s, SATELLITE_CHECK_STEP_S), duration_s]:
        states = ephemeris.sat_states(t0 + dt_s, rx_ecef_m=ref_ecef_m)
        el_deg, _ = elevation_azimuth(ref_ecef_m[None], states.ecef_m)
        n_up = int(np.count_nonzero(el_deg[0] >= g.elevation_mask_deg))
        if n_up < MIN_SATS_FOR_FIX:
            raise DataError(
                f"gnss.start_utc = {g.start_utc}: only {n_up} healthy satellite(s) of {ephemeris.path.name} above the "
                f"{g.elevation_mask_deg:g} deg elevation mask at t = {dt_s:g} s of the run (at the network's centre), and a "
                f"fix needs {MIN_SATS_FOR_FIX}; choose another gnss.start_utc, a lower gnss.elevation_mask_deg or a "
                f"shorter sumo.duration_s"
            )


def warm_up(scenario: Scenario, inputs: RunInputs, *, progress: bool,
            log: Callable[[str], None] | None = None) -> RunInputs:
    """Make (or verify) the cached warm-up state before the run folder exists, so a
    failing or interrupted warm-up leaves nothing behind. Returns the inputs for the
    stepping loop: the same, with ``warmup_cmd`` None (its state is ready)."""
    if inputs.warmup_cmd is None:
        return inputs
    bar = Progress(scenario.sumo.warmup_s, progress, "warm-up")
    try:
        ensure_warm_state(inputs.warmup_cmd, scenario.sumo.warmup_s, sorted(inputs.input_hashes.values()),
                          progress=lambda dt_s, n: bar.update(dt_s, vehicles=n), log=log)
    finally:
        bar.close()
    return dataclasses.replace(inputs, warmup_cmd=None)


def gnss_steps_per_epoch(scenario: Scenario) -> int:
    """SUMO steps per GNSS epoch; the epoch interval must be a whole number of steps."""
    ratio = (1.0 / scenario.gnss.epoch_rate_hz) / scenario.sumo.step_length_s
    k = int(round(ratio))
    if k < 1 or abs(ratio - k) > 1e-6:
        raise ConfigError(
            f"gnss.epoch_rate_hz = {scenario.gnss.epoch_rate_hz} needs an epoch interval that is a whole number of "
            f"SUMO steps (sumo.step_length_s = {scenario.sumo.step_length_s}); e.g. set sumo.step_length_s = "
            f"{1.0 / scenario.gnss.epoch_rate_hz:g}"
        )
    return k


#: the run folder's SUMO configuration of the measured period (for sumo-gui)
SUMO_CONFIGURATION = "replay.sumocfg"


def _sumo_configuration(inputs, scenario: Scenario, out: Path, log) -> bool:
    """Write ``replay.sumocfg``: the run's SUMO options (``sumo_command``: the network,
    routes, seed and the cached warm-up state it starts from) ending with the measured
    period, written by SUMO itself (``--save-configuration``), so that ``sumo-gui -c
    replay.sumocfg`` in the run folder shows the traffic the numbers come from. Paths are
    absolute (the cache's files). A SUMO that cannot write it costs the run nothing: one
    line says so and the run goes on. Returns whether it was written."""
    end = scenario.sumo.warmup_s + scenario.sumo.duration_s
    args = [str(sumo_binary("sumo")), *inputs.sumo_cmd[1:], "--end", repr(float(end)),
            "--save-configuration", str(out / SUMO_CONFIGURATION)]
    try:
        subprocess.run(args, capture_output=True, timeout=120, check=True)
        return True
    except (OSError, subprocess.SubprocessError) as exc:
        (log or (lambda m: print(m, file=sys.stderr)))(
            f"note: no {SUMO_CONFIGURATION} in the run folder (SUMO could not write it: {type(exc).__name__}); "
            f"the manifest's sumo_command replays the traffic instead")
        return False


def _versions() -> dict:
    out = {"python": platform.python_version()}
    for pkg in ("icl_sumo", "eclipse-sumo", "libsumo", "sumolib", "numpy", "scipy", "numba", "pandas", "pyproj",
                "georinex"):
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def _existing_ancestor(path: Path) -> Path:
    p = Path(os.path.abspath(path))
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_out_dir(out_dir: Path | None, scenario: Scenario) -> Path:
    """The run folder a run will write (``runs/<name>-<time>`` when ``out_dir`` is None),
    checked but not created: it must be new or an empty folder, and the folder it goes in
    must be a writable folder. Called before any preparation, so a bad ``--out`` is found
    in a second, not after minutes of network, route and warm-up preparation."""
    if out_dir is None:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        base = Path("runs") / f"{scenario.scenario.name}-{stamp}"
        out_dir, k = base, 1
        while out_dir.exists():
            out_dir, k = Path(f"{base}-{k}"), k + 1
    out_dir = Path(out_dir)
    check_not_dangling(out_dir)
    if out_dir.exists():
        if not out_dir.is_dir():
            raise IclError(f"--out {out_dir} is a file, not a folder; choose a new folder path")
        if any(out_dir.iterdir()):
            raise IclError(f"output folder {out_dir} exists and is not empty (choose another --out or remove it)")
        if not os.access(out_dir, os.W_OK | os.X_OK):
            raise IclError(f"output folder {out_dir} is not writable (read-only); choose another --out")
        return out_dir
    anc = _existing_ancestor(out_dir)
    if not anc.is_dir():
        raise IclError(f"--out {out_dir}: {anc} is a file, so no folder can be made there; choose another --out")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise IclError(f"--out {out_dir}: cannot create it, {anc} is not writable (read-only); choose another --out")
    return out_dir


def _create_run_folder(out_dir: Path) -> list[Path]:
    """Create ``out_dir`` (and missing parents); returns the folders created, outermost first."""
    missing = []
    p = Path(os.path.abspath(out_dir))
    while not p.exists():
        missing.append(p)
        p = p.parent
    missing.reverse()
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):  # made by someone else since the check
        raise IclError(f"output folder {out_dir} exists and is not an empty folder (choose another --out or remove it)")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        _remove_run_folder(out_dir, missing)
        raise write_error(out_dir, exc) from exc
    return missing


def _remove_run_folder(out: Path, created: list[Path]) -> None:
    """Undo a run folder in which nothing was recorded: our files, then the folders we made."""
    for name in ("config.toml", "manifest.json", SUMO_CONFIGURATION, "agreement.csv", "dsrc.csv", "host.csv",
                 SpaceReserve.NAME):
        try:
            (out / name).unlink()
        except FileNotFoundError:
            pass
    for folder in reversed(created):
        try:
            folder.rmdir()
        except OSError:
            break


def make_out_dir(out_dir: Path | None, scenario: Scenario) -> Path:
    """A fresh run folder; an existing non-empty one is an error (nothing is overwritten)."""
    out = check_out_dir(out_dir, scenario)
    _create_run_folder(out)
    return out


#: OSErrors of a run that are about the disk or the folder, not the program.
_DISK_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EIO)


def run_scenario(
    scenario: Scenario,
    out_dir: Path | None = None,
    *,
    progress: bool = True,
    log: Callable[[str], None] = print,
    cache_log: Callable[[str], None] | None = None,
) -> Path:
    """Run ``scenario``; returns the run folder. Raises IclError before writing anything
    if an input is bad; KeyboardInterrupt (also :class:`~icl_sumo.experiment.interrupts.Terminated`)
    leaves a flagged, readable result; a failure after the folder exists (a full disk)
    leaves the manifest ``failed`` with its one-line error and raises it as IclError.
    ``log`` gets the summary lines, ``cache_log`` the cache notes (default: stderr)."""
    with RunPeak() as peak:  # the manifest's peak memory: this run's, not earlier runs' in this process
        return _run_scenario(scenario, out_dir, progress, log, cache_log, peak)


def _run_scenario(scenario: Scenario, out_dir: Path | None, progress: bool, log, cache_log, peak: RunPeak) -> Path:
    target = check_out_dir(out_dir, scenario)
    keep_freed_memory()  # the filters' large arrays: keep freed memory for the next update (memory.py)
    one_blas_thread()  # the small batched products: no BLAS threads against numba's (threads.py)
    inputs = prepare(scenario, log=cache_log)
    loop_inputs = warm_up(scenario, inputs, progress=progress, log=cache_log)
    created = _create_run_folder(target)
    out = target
    manifest = {
        "status": "running",
        "seed": scenario.seed,
        "scenario": scenario.scenario.name,
        "scenario_folder": scenario.folder,
        "versions": _versions(),
        "inputs": inputs.provenance,
        "sumo_command": shlex.join(inputs.sumo_cmd),
        "sumo_warmup_command": _replay_warmup(inputs, scenario.sumo.warmup_s),
        "sumo_note": ("replay the same traffic with the 'sumo' binary of eclipse-sumo: sumo_warmup_command "
                      "writes the warm-up state that sumo_command loads (the run uses the cached copy)"),
        "component_seeds": {"sumo": inputs.seeds.sumo, "penetration_key": inputs.seeds.penetration_key,
                            "demand": inputs.seeds.demand},
    }
    if inputs.ephemeris_notes:
        manifest["ephemeris_notes"] = list(inputs.ephemeris_notes)
    reserve = None
    try:
        reserve = SpaceReserve(out)  # room for the final manifest, should the run fill the disk
        atomic_write_text(out / "config.toml", tomli_w.dumps(scenario_to_dict(scenario)))
        if _sumo_configuration(inputs, scenario, out, cache_log):
            manifest["sumo_gui"] = f"sumo-gui -c {SUMO_CONFIGURATION}"
        atomic_write_json(out / "manifest.json", manifest)
    except BaseException as exc:
        _remove_run_folder(out, created)
        if isinstance(exc, OSError):
            raise write_error(out, exc) from exc
        raise
    wall0 = time.perf_counter()
    outcome: BaseException | None = None
    stats = LoopStats(peak=peak)  # kept current by the loop: an interrupted run reports how far it got
    try:
        _loop(scenario, loop_inputs, out, progress, stats)
    except BaseException as exc:  # noqa: BLE001 - every ending is recorded in the manifest below
        outcome = exc
    return _close_run(out, created, scenario, inputs, manifest, reserve, outcome, stats.as_manifest(), wall0, log)


def _close_run(out, created, scenario, inputs, manifest, reserve, outcome, stats, wall0, log) -> Path:
    """Summary, figures and the final manifest, whatever ended the loop; then return the
    folder or raise what ended it. SIGINT / SIGTERM are held meanwhile (a second Ctrl-C
    cannot leave the manifest at ``running``), except while the figures are drawn: an
    interrupt there skips the rest of them and the run is ``interrupted``."""
    error: BaseException | None = None
    with HeldSignals() as held:
        vehicles = out / "vehicles.csv"
        if isinstance(outcome, IclError) and not _recorded(vehicles):
            # nothing was recorded (SUMO did not start, ...): a user error leaves nothing behind
            reserve.release()
            vehicles.unlink(missing_ok=True)
            _remove_run_folder(out, created)
            raise outcome
        manifest["wall_s"] = round(time.perf_counter() - wall0, 3)
        manifest.update(stats)
        if outcome is None and stats.get("rows", 0) == 0:
            status = "empty"  # ran to its end but no connected vehicle was ever recorded
            error = IclError(f"the run recorded nothing: no connected vehicle in its {stats.get('simulated_s', 0):g} s "
                             f"(traffic.penetration = {scenario.traffic.penetration:g}, at most "
                             f"{stats.get('peak_vehicles', 0)} vehicle(s) on the network); {out} keeps its manifest "
                             f"(status empty); raise traffic.penetration, sumo.duration_s or the demand")
        elif outcome is None:
            status = "complete"
        elif isinstance(outcome, KeyboardInterrupt):
            status = "interrupted"
            manifest["signal"] = signal_name(outcome)
            log("interrupted: the results written so far are kept and flagged as incomplete")
        else:
            status, error = "failed", outcome
        if status not in ("failed", "empty") and vehicles.exists() and vehicles.stat().st_size > 0:
            try:
                summary = _finish(out, scenario, log, inputs.frame, manifest)
                if scenario.output.figures and not summary.empty:
                    if held.pending:
                        manifest["figures"] = "skipped (interrupted)"
                    else:
                        try:
                            with held.released():
                                from ..report.plots import run_figures

                                run_figures(out, inputs.frame, net_path=inputs.net_path)
                        except KeyboardInterrupt as exc:
                            manifest["figures"] = "interrupted while drawing; some figures are missing"
                            held.pending.append(signal.SIGTERM if isinstance(exc, Terminated) else signal.SIGINT)
            except Exception as exc:  # noqa: BLE001 - a full disk (or a bug) still ends in a final manifest
                status, error = "failed", exc
        if held.pending and status not in ("failed", "empty"):
            if status == "complete":
                manifest["signal"] = held.name()
            status = "interrupted"
        manifest["status"] = status
        if error is not None:
            manifest["error"] = _one_line(error, out)
        reserve.release()
        try:
            atomic_write_json(out / "manifest.json", manifest)
        except OSError as exc:
            raise write_error(out / "manifest.json", exc) from exc
    if status == "complete":
        return out
    if status == "interrupted":
        if isinstance(outcome, KeyboardInterrupt):
            raise outcome
        held.redeliver()  # the handler from before raises (KeyboardInterrupt / Terminated)
        raise KeyboardInterrupt
    if isinstance(error, OSError) and error.errno in _DISK_ERRNOS:
        raise write_error(out, error) from error
    if status == "empty" and held.pending:  # a Ctrl-C during the closing: still an interruption
        held.redeliver()
    raise error


def close_abandoned_run(run_dir: Path, signal: str, why: str) -> bool:
    """Close a run folder whose process was stopped before it could close it itself (a
    sweep's worker stopped with the sweep): if its manifest still says ``running``, cut
    ``vehicles.csv`` back to its last whole line, write the summary of what it recorded,
    remove the run's temporary files and mark the manifest ``interrupted`` with
    ``signal`` and ``why``. Returns whether it closed the run (False: not a run left
    ``running``). Called only once the run's process has ended."""
    run_dir = Path(run_dir)
    try:
        manifest = read_json(run_dir / "manifest.json", "the run's manifest")
    except DataError:
        return False
    if manifest.get("status") != "running":
        return False
    vehicles = run_dir / "vehicles.csv"
    if vehicles.is_file():
        with open(vehicles, "rb+") as f:  # a block cut short by the stop: back to the last whole line
            f.truncate(_last_line_end(f))
    for tmp in [*run_dir.glob(".*.tmp"), run_dir / SpaceReserve.NAME]:
        tmp.unlink(missing_ok=True)
    manifest.update(status="interrupted", signal=signal, interrupted_by=why)
    if _recorded(vehicles):
        try:
            atomic_write_csv(run_dir / "summary.csv", summarize_file(vehicles, run_dir / "agreement.csv"))
        except (OSError, ValueError, pd.errors.ParserError) as exc:
            manifest.setdefault("warnings", []).append(f"no summary.csv: {type(exc).__name__}: {exc}")
    atomic_write_json(run_dir / "manifest.json", manifest)
    return True


def _last_line_end(f, chunk: int = 1 << 16) -> int:
    """The offset just past the last newline of the open binary file ``f`` (0 if none),
    read backwards a chunk at a time: a table of a long run is not read whole."""
    end = f.seek(0, os.SEEK_END)
    while end > 0:
        start = max(0, end - chunk)
        f.seek(start)
        i = f.read(end - start).rfind(b"\n")
        if i >= 0:
            return start + i + 1
        end = start
    return 0


def _recorded(vehicles_csv: Path) -> bool:
    """Whether ``vehicles.csv`` holds any row (beyond its header)."""
    try:
        with open(vehicles_csv, "rb") as f:
            return len(f.readline()) > 0 and len(f.readline()) > 0
    except FileNotFoundError:
        return False


def _one_line(exc: BaseException, out: Path) -> str:
    if isinstance(exc, IclError):
        return str(exc)
    if isinstance(exc, OSError) and exc.errno in _DISK_ERRNOS:
        return str(write_error(Path(exc.filename) if exc.filename else out, exc))
    return f"{type(exc).__name__}: {exc}"


def _replay_warmup(inputs: RunInputs, warmup_s: float) -> str | None:
    """The warm-up command (``sumo`` binary) that makes the state the run starts from."""
    if inputs.warmup_cmd is None:
        return None
    return shlex.join(warmup_replay_command(inputs.warmup_cmd, warmup_s, inputs.state_path))


@dataclass
class RunComponents:
    """The parts of one run, built from the scenario before the loop starts.

    truth: the truth source (opened by the loop); gnss: pseudo-ranges of the connected
    vehicles; receivers: each vehicle's own fix; channel: who hears whom; estimators:
    the configured mechanisms (None when only ``raw`` runs); streets: the street canyons
    of the lanes (``gnss.canyon = "street"``; None: open sky); lateral: the cars' offsets
    across their lanes (``[lateral]``), applied to every snapshot before anything reads it.
    """

    truth: TruthSource
    gnss: GnssSimulator
    receivers: ReceiverBank
    channel: DsrcChannel
    estimators: MechanismRunner | None
    streets: StreetMap | None = None
    lateral: LateralWander | None = None


def build_components(scenario: Scenario, inputs: RunInputs) -> RunComponents:
    """Every component of the measured period, wired from the scenario and its inputs."""
    gnss = GnssSimulator(scenario.gnss, inputs.frame, inputs.seeds.gnss, ref_xy_m=inputs.frame.centre_xy(),
                         ephemeris=inputs.ephemeris)
    motion = ConstantVelocity.from_config(scenario.gnss.receiver)  # the vehicles' and their filters' model
    estimators = None
    canyons = scenario.gnss.canyon != "none"
    lanes = LaneMap.from_net_cached(inputs.net_path) if canyons else None  # the truth's lanes: the streets'
    streets = StreetMap.from_net(inputs.net_path, lanes, downtown_radius_m=scenario.gnss.canyon_downtown_radius_m,
                                 downtown_xy_m=inputs.frame.lonlat_to_xy(*ANN_ARBOR_DOWNTOWN_LONLAT)) if canyons else None
    if any(m != "raw" for m in scenario.estimation.mechanisms):
        # the filters' map: the run's network as network.filter_map draws it, displaced by the map error field
        filter_lanes = filters_lane_map(filter_lane_map(inputs.net_path, scenario.network), scenario.network,
                                        inputs.seeds.map_error)
        estimators = MechanismRunner(scenario.estimation, filter_lanes,
                                     np.random.default_rng(inputs.seeds.estimation), frame=inputs.frame,
                                     receiver=scenario.gnss.receiver, motion=motion,
                                     centralized=scenario.centralized, icl=scenario.icl)
    truth = SumoSession(inputs.sumo_cmd, penetration=scenario.traffic.penetration,
                        penetration_key=inputs.seeds.penetration_key)
    if inputs.host is not None:  # the recorded host drives inside the traffic, always connected
        truth = HostReplay(truth, inputs.host, step_length_s=scenario.sumo.step_length_s)
    channel = DsrcChannel(scenario.dsrc, inputs.seeds.dsrc_key, update_hz=_update_hz(scenario))
    # the replayed host is a real recording: it keeps its lane as its driver did
    lateral = LateralWander(scenario.lateral, inputs.seeds.lateral_key, step_length_s=scenario.sumo.step_length_s,
                            exempt=(scenario.host.vehicle_id,) if inputs.host is not None else ())
    return RunComponents(truth, gnss, gnss.receiver_bank(motion), channel, estimators, streets=streets, lateral=lateral)


@dataclass
class LoopStats:
    """What the loop has done so far; kept current, so an interrupted run reports it too."""

    rows: int = 0
    peak_vehicles: int = 0
    simulated_s: float = 0.0
    teleports: int = 0
    measured_wall_s: float = 0.0
    peak: RunPeak | None = None  # the run's peak memory (None: the process's since it started)
    n_sats: int = 0  # most satellites seen in one epoch
    dsrc: dict = dataclasses.field(default_factory=dict)
    filters: dict = dataclasses.field(default_factory=dict)  # per mechanism: recovery bursts
    host: dict = dataclasses.field(default_factory=dict)  # the replayed host (HostReplay.report)
    unwritten: dict = dataclasses.field(default_factory=dict)  # closing parts that failed: name -> why
    #: ``[simulated s, wall s]`` of the measured period every TIMELINE_S simulated seconds
    timeline: list = dataclasses.field(default_factory=list)
    clock: StageClock = dataclasses.field(
        default_factory=lambda: StageClock(("sumo_s", "gnss_s", "comms_s", "estimation_s", "record_s")))

    def as_manifest(self) -> dict:
        wall = self.measured_wall_s
        return {
            "rows": self.rows,
            "peak_vehicles": self.peak_vehicles,
            "simulated_s": round(self.simulated_s, 3),
            "teleports": self.teleports,
            "measured_wall_s": round(wall, 3),
            "sim_s_per_wall_s": round(self.simulated_s / wall, 3) if wall > 0 else None,
            "time_share": self.clock.shares(wall),
            # the peak resident memory of this run (the warm-up, when it ran here, included); where
            # the kernel's mark cannot be reset, the process's since it started
            "peak_rss_mb": peak_rss_mb(),
            "peak_rss_scope": self.peak.scope if self.peak is not None else "process",
            "wall_timeline_s": self.timeline,
            **({"dsrc": self.dsrc} if self.dsrc else {}),
            **({"filters": self.filters} if self.filters else {}),
            **({"host": self.host} if self.host else {}),
            **({"unwritten": self.unwritten} if self.unwritten else {}),
        }


def _loop(scenario: Scenario, inputs: RunInputs, out: Path, progress: bool, stats: LoopStats) -> None:
    """The measured period, in the order of the data flow (docs/design.md); keeps ``stats`` current.

    Its closing (the recorder's and SUMO's, ``host.csv``, ``dsrc.csv``, the manifest's
    blocks) runs with Ctrl-C and SIGTERM held: one that arrives there is acted on after it,
    so every interruption still writes them (or names in ``unwritten`` what it could not)."""
    parts = build_components(scenario, inputs)  # the warm-up state is ready (run_scenario's warm_up)
    held = HeldSignals()  # entered by the closing in _steps, left here
    try:
        _steps(scenario, parts, inputs.frame, out, progress, stats, held)
    except BaseException:
        held.__exit__()
        raise  # already an ending (the run is interrupted or failed): a held signal adds nothing
    finally:
        if parts.estimators is not None:
            parts.estimators.close()  # the mechanisms' threads (a step in flight ends first)
    held.__exit__()
    if held.pending:
        held.redeliver()  # acted on now: KeyboardInterrupt / Terminated, the run is interrupted


def _steps(scenario: Scenario, parts: "RunComponents", frame: GeoFrame, out: Path, progress: bool,
           stats: LoopStats, held: HeldSignals) -> None:
    """The loop over the measured period's steps (:func:`_loop`), then its closing with
    ``held`` entered."""
    cfg = scenario.sumo
    dt = cfg.step_length_s
    n_meas = int(round(cfg.duration_s / dt))
    per_epoch = gnss_steps_per_epoch(scenario)
    every = max(1, int(round(scenario.output.record_every_s / dt))) if scenario.output.record_every_s > 0 else 1
    every = max(per_epoch, every - every % per_epoch)  # record only at GNSS epochs
    tick = max(1, int(round(TIMELINE_S / dt)))
    clock = stats.clock
    with parts.truth as truth, RunRecorder(out, scenario.estimation.mechanisms, frame,
                                               canyon=parts.streets is not None) as rec:
        bar = Progress(cfg.duration_s, progress, "run")
        t_wall = time.perf_counter()
        try:
            for k in range(n_meas):
                clock.start()
                snap = truth.step()
                if snap.jumped is not None and snap.jumped.any():
                    # a SUMO teleport moves a vehicle by up to kilometres at once: it leaves this
                    # epoch, so its receiver and filters start afresh where it reappears
                    snap = snap.select(~snap.jumped)
                if parts.lateral is not None:
                    snap = parts.lateral.apply(snap)  # the cars' offsets across their lanes ([lateral])
                clock.lap("sumo_s")
                stats.simulated_s = (k + 1) * dt
                stats.peak_vehicles = max(stats.peak_vehicles, snap.n_vehicles)
                stats.teleports = truth.teleports
                if k % per_epoch == 0:
                    # simulated time 0 of the GNSS clock (gnss.start_utc) is the end of the warm-up
                    canyon = parts.streets.canyon(snap.lane_id, snap.x_m, snap.y_m) if parts.streets else None
                    epoch = parts.gnss.epoch(snap.t_s - cfg.warmup_s, snap.vehicle_id, snap.x_m, snap.y_m, canyon)
                    if snap.n_connected == 0:
                        bar.update(dt, vehicles=snap.n_vehicles, connected=0)
                        continue
                    fix = raw_fixes(parts.receivers, epoch.observed, snap.vehicle_id)
                    stats.n_sats = max(stats.n_sats, int(epoch.observed.prn.size))
                    clock.lap("gnss_s")
                    estimates, links = {}, None
                    if parts.estimators is not None:
                        # at the filters' updates every vehicle broadcasts; the channel draws which
                        # packets arrive on the true distances. The estimators see only what the
                        # vehicles know: their observations, their own fixes, the packets received.
                        links_by = None
                        if parts.estimators.will_update():
                            sent = np.isfinite(fix.xy_m).all(axis=1)
                            parts.channel.forget(snap.vehicle_id)
                            # each mechanism's packets load the channel by their bytes (with congestion
                            # they also thin its deliveries; without, only their busy ratio is counted)
                            loads = packet_loads(scenario, int(epoch.observed.prn.size))
                            delivery = parts.channel.deliver(epoch.observed.t_s, snap.vehicle_id, snap.xy_m, sent,
                                                             loads=loads)
                            links = delivery.links(fix.xy_m, scenario.dsrc.max_neighbours)
                            if scenario.dsrc.congestion and loads:
                                links_by = {m: delivery.links(fix.xy_m, scenario.dsrc.max_neighbours, load=m)
                                            for m in loads}
                        clock.lap("comms_s")
                        heard = links if links is not None else Links.empty(snap.n_connected)
                        inputs_k = EstimatorInput(epoch.observed.t_s, list(snap.vehicle_id), epoch.observed, fix, heard)
                        estimates = parts.estimators.step(inputs_k, links_by).by_mechanism
                    clock.lap("estimation_s")
                    if k % every == 0:
                        stats.rows += rec.write(snap, fix, estimates, epoch.truth, links,
                                                common_sigma_m=epoch.observed.common_sigma_m)
                    elif links is not None:
                        rec.heard(snap, links)
                    clock.lap("record_s")
                bar.update(dt, vehicles=snap.n_vehicles, connected=snap.n_connected)
                if (k + 1) % tick == 0:
                    stats.timeline.append([round(stats.simulated_s, 3), round(time.perf_counter() - t_wall, 3)])
        finally:
            # from here to the end of the run's files, a Ctrl-C or SIGTERM waits (it would cut
            # dsrc.csv or the manifest's blocks short); it is acted on once they are written
            held.__enter__()
            stats.measured_wall_s = time.perf_counter() - t_wall
            bar.close()
            _closing_part(stats, "host.csv", lambda: _host_outputs(parts.truth, out, stats))
            if parts.estimators is not None:
                _closing_part(stats, "filters", lambda: setattr(stats, "filters", parts.estimators.diagnostics()))
                if scenario.estimation.adaptive.enabled:
                    _closing_part(stats, "particles.csv", lambda: _particle_table(parts.estimators, out))
                _closing_part(stats, "dsrc.csv", lambda: setattr(
                    stats, "dsrc", _channel_report(scenario, parts.channel, out, max(stats.n_sats, 4))))


def _host_outputs(truth, out: Path, stats: "LoopStats") -> None:
    """``host.csv`` and the manifest's host block, where SUMO put the host against its recording."""
    if isinstance(truth, HostReplay):
        atomic_write_csv(out / "host.csv", truth.table())
        stats.host = truth.report()


def _particle_table(estimators, out: Path) -> None:
    """``particles.csv`` (``estimation.adaptive``): per filter mechanism and update, the
    bank's filters, their particles in all and per filter."""
    rows = [(t, name, f, n, round(n / f, 2) if f else float("nan"))
            for name, log in estimators.particle_series().items() for t, f, n in log]
    atomic_write_csv(out / "particles.csv", pd.DataFrame(
        rows, columns=["t_s", "mechanism", "filters", "particles", "particles_per_filter"]))


def _closing_part(stats: "LoopStats", name: str, write: Callable[[], None]) -> None:
    """One part of the loop's closing (``host.csv``, ``dsrc.csv``, the filters' figures):
    a part that fails is named in the manifest's ``unwritten`` and the others are still
    made; a full disk is raised (the run fails, naming it)."""
    try:
        write()
    except Exception as exc:  # noqa: BLE001 - said in the manifest, the other parts still written
        stats.unwritten[name] = _one_line(exc, Path("."))
        if isinstance(exc, OSError) and exc.errno in _DISK_ERRNOS:
            raise


def _update_hz(scenario: Scenario) -> float:
    """Filter updates per second: the packets each connected vehicle sends per second."""
    return scenario.gnss.epoch_rate_hz / scenario.estimation.update_every


def packet_loads(scenario: Scenario, n_sats: int) -> dict[str, int]:
    """Bytes of one packet per mechanism that sends packets (raw sends none), for
    ``n_sats`` satellites (:func:`icl_sumo.comms.packet.packet_sizes`)."""
    sections = (scenario.estimation, scenario.centralized, scenario.icl)
    packets = {mech: (registry.particles_of(mech, *sections), fields, registry.particle_cap_of(mech, scenario.icl))
               for mech in scenario.estimation.mechanisms
               if (fields := registry.packet_fields(mech, *sections)) is not None}  # raw: no packets of its own
    return packet_sizes(n_sats, packets)


def _channel_report(scenario: Scenario, channel: DsrcChannel, out: Path, n_sats: int) -> dict:
    """``dsrc.csv`` (delivery by distance) and the manifest's channel figures; packet sizes
    for ``n_sats`` satellites (the most seen in one epoch); the runs of lost packets per
    link (``bursts``: on the channel, and with congestion under each mechanism's load) and
    with congestion the busy ratios (``busy_ratio``) and each mechanism's deliveries."""
    table = channel.stats.table()
    atomic_write_csv(out / "dsrc.csv", table)
    st = channel.stats
    update_hz = _update_hz(scenario)
    per_update = st.delivered.sum() / st.sender_updates if st.sender_updates else 0.0
    sizes = packet_loads(scenario, n_sats)
    extra = {}
    if st.delivered_by:
        extra["packets_delivered_by_mechanism"] = {m: int(x.sum()) for m, x in st.delivered_by.items()}
        extra["packets_received_per_vehicle_per_s_by_mechanism"] = {
            m: round(x.sum() / st.sender_updates * update_hz, 3) if st.sender_updates else 0.0
            for m, x in st.delivered_by.items()}
    if st.cbr_counts:  # also without congestion: the share of the channel each mechanism's packets would take
        extra["busy_ratio"] = st.busy()
    return {
        "loss": scenario.dsrc.loss,
        "updates": st.updates,
        "packets_sent_per_vehicle_per_s": round(update_hz, 3),
        "packets_received_per_vehicle_per_s": round(per_update * update_hz, 3),
        "packets_attempted": int(st.attempted.sum()),
        "packets_delivered": int(st.delivered.sum()),
        "packet_satellites": n_sats,
        "packet_bytes": sizes,
        "load_sent_kB_per_s_per_vehicle": {m: round(b * update_hz / 1000, 2) for m, b in sizes.items()},
        "load_received_kB_per_s_per_vehicle": {
            m: round(b * (st.delivered_by[m].sum() / st.sender_updates if m in st.delivered_by and st.sender_updates
                          else per_update) * update_hz / 1000, 2) for m, b in sizes.items()},
        "bursts": st.bursts(1.0 / update_hz),
        "burst_model": scenario.dsrc.bursts,
        "congestion": scenario.dsrc.congestion,
        **extra,
    }


def fix_gaps(vehicles_csv: Path) -> dict | None:
    """Rows of ``vehicles.csv`` without a GNSS fix: fewer than :data:`MIN_SATS_FOR_FIX`
    usable satellites (``n_sats``; the EKF then only predicts) or no position at all
    (``raw_err_m`` empty). None if every row has a fix, else ``{"rows_without_fix",
    "rows", "first_t_s", "last_t_s", "min_n_sats"}`` (t_s: SUMO time, as in the table)."""
    header = pd.read_csv(vehicles_csv, nrows=0).columns
    if "raw_err_m" not in header or "n_sats" not in header:
        return None
    t = pd.read_csv(vehicles_csv, usecols=["t_s", "n_sats", "raw_err_m"])
    bad = (t["raw_err_m"].isna() | (t["n_sats"] < MIN_SATS_FOR_FIX)).to_numpy()
    if not bad.any():
        return None
    return {
        "rows_without_fix": int(bad.sum()),
        "rows": int(len(t)),
        "first_t_s": float(t["t_s"][bad].min()),
        "last_t_s": float(t["t_s"][bad].max()),
        "min_n_sats": int(t["n_sats"].min()),
    }


def _finish(out: Path, scenario: Scenario, log: Callable[[str], None], frame: GeoFrame,
            manifest: dict | None = None) -> pd.DataFrame:
    """Summary of whatever vehicles.csv holds (``summary.csv``, printed), and a warning in
    the printout and ``manifest`` (``no_fix``, ``warnings``) when some rows have no fix.
    Returns the summary table (figures are drawn by the caller)."""
    vehicles = out / "vehicles.csv"
    summary = summarize_file(vehicles, out / "agreement.csv")
    atomic_write_csv(out / "summary.csv", summary)
    if not summary.empty:
        log(format_overall(summary))
    gaps = fix_gaps(vehicles)
    if gaps is not None:
        line = (f"warning: {gaps['rows_without_fix']} of {gaps['rows']} rows have no GNSS fix (fewer than "
                f"{MIN_SATS_FOR_FIX} usable satellites, n_sats down to {gaps['min_n_sats']}) between t = "
                f"{gaps['first_t_s']:g} s and {gaps['last_t_s']:g} s; there the raw position is the receiver "
                f"filter's prediction or empty (see n_sats in vehicles.csv)")
        log(line)
        if manifest is not None:
            manifest["no_fix"] = gaps
            manifest.setdefault("warnings", []).append(line)
    return summary
