"""Named studies: a small TOML file under ``studies/`` that names a scenario, the grids it
runs, the seeds, the statistics (its metric) and the table it produces.

A study is one or more *arms*; each arm is a sweep (:func:`icl_sumo.experiment.sweep.sweep`)
of the study's scenario with the arm's own overrides and grid (an arm without a grid is
one cell over the seeds). ``python -m icl_sumo study studies/<name>`` runs every arm into
``<out>/<arm>/`` (resumable, in parallel on dask as sweeps are) and writes:

- ``study_runs.csv``: one row per run and mechanism, the arm and its settings, the seed,
  and every statistic (the overall summary row, the host vehicle's row as ``host_*``, and
  the per-run figures (the channel's, and what the run cost) as mechanism ``run``);
- ``study_table.csv``: per cell, mechanism and statistic the mean over seeds and its 95 %
  t-interval over seeds (tidy, one row each, :func:`icl_sumo.experiment.analysis.seed_intervals`);
- ``study_table.md``: the same as a Markdown table (mechanisms by their labels), and the
  paired differences (column ``paired``: a mechanism minus the reference in the same run,
  one arm minus the other in the same cell and seed; their intervals are those of the
  differences over seeds, which cancel what a seed shares, such as the size of its common
  errors);
- ``study.png``: each statistic against the study's x setting, with the intervals as bars;
  ``study_paired.png`` the paired differences, around zero; with ``wall_per_sim_s`` and
  ``rmse_m`` among the metrics ``study_cost.png``, each cell's RMSE against its cost
  (:func:`icl_sumo.report.plots.plot_cost_tradeoff`);
- ``study.json``: what was run (the study file's text, its arms, seeds, overrides).

The file::

    [study]
    name = "ring4"
    description = "..."
    scenario = "../scenarios/crossroad4"   # relative to the study file
    seeds = [1, 2, 3, 4, 5]                 # or "1-10"
    duration_s = 120.0                      # optional: sumo.duration_s of every run
    set = ["dsrc.topology=ring"]            # overrides for every run
    metrics = ["spread_m", "common_rmse_m", "rmse_m"]
    host = "st000"                          # optional: the host vehicle's statistics
    x = "icl.alpha"                         # optional: the figure's x axis

    [table]                                 # optional
    mechanisms = ["icl:constant", "icl:varmin"]
    labels = { "icl:varmin" = "decentralized, optimised" }
    reference = "centralized"               # optional: paired "<m> - centralized" per run
    compare_arms = ["loss", "no_loss"]      # optional: paired "<a> - <b>" per cell and seed

    [[arms]]
    name = "constant"
    set = ['estimation.mechanisms=["raw", "icl:constant"]']
    grid = { "icl.alpha" = [0.1, 0.5, 0.9] }
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd

from ..errors import ConfigError, IclError
from ..settings import check_not_dangling
from ..settings.files import read_json, read_table, read_toml
from ..report.summary import neighbours_within
from .record import atomic_write_csv, atomic_write_json, atomic_write_text, write_error
from .analysis import (CHANNEL_STATISTICS, COST_STATISTICS, HOST_STATISTICS, RUN_STATISTICS,  # noqa: F401 (re-exported)
                       STATISTICS, SUMMARY_STATISTICS, _RUN, _column, _paired_metrics, paired_differences, paired_labels,
                       seed_intervals, study_markdown)
from .sweep import RunsFailed, SweepPoint, _is_complete, _point_overrides, LOCK_FILE, folder_lock, run_summary, check_scheduler, grid_points, \
    parse_ints, sweep

#: Marks a study folder.
STUDY_MARKER = "study.json"

@dataclass(frozen=True)
class Arm:
    """One sweep of a study: its name (its folder), overrides and grid ``{key: values}``."""

    name: str
    overrides: tuple[str, ...] = ()
    grid: Mapping[str, tuple[Any, ...]] = field(default_factory=dict)


@dataclass(frozen=True)
class Study:
    """A named study, read from its TOML file by :func:`load_study`."""

    name: str
    description: str
    path: Path
    text: str
    scenario: Path
    seeds: tuple[int, ...]
    overrides: tuple[str, ...]
    arms: tuple[Arm, ...]
    metrics: tuple[str, ...]
    host: str | None = None
    x: str | None = None
    mechanisms: tuple[str, ...] | None = None
    labels: Mapping[str, str] = field(default_factory=dict)
    reference: str | None = None
    compare_arms: tuple[str, str] | None = None

    @property
    def keys(self) -> list[str]:
        """The grid settings of all arms, in order of first appearance."""
        keys: list[str] = []
        for arm in self.arms:
            keys += [k for k in arm.grid if k not in keys]
        return keys


def resolve_study_path(path: str | Path) -> Path:
    """``studies/ring4``, ``studies/ring4.toml`` or a folder holding ``study.toml``."""
    p = Path(path)
    cands = [p] + ([] if p.suffix == ".toml" else [p.with_name(p.name + ".toml"), p / "study.toml"])
    for cand in cands:
        if cand.is_file():
            return cand
    raise ConfigError(f"study {path}: no such study file (tried {', '.join(str(c) for c in cands)}); "
                      f"give a file under studies/, e.g. studies/ring4")


def _check_name(name: Any, what: str) -> str:
    """A name that is also a folder name: letters, digits, '_' or '-'."""
    if not isinstance(name, str) or not name or not all(c.isascii() and (c.isalnum() or c in "_-") for c in name):
        raise ConfigError(f"{what} needs a name of letters, digits, '_' or '-' (it names a folder), not {name!r}")
    return name


def _strings(value: Any, what: str) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{what} must be a list of strings, e.g. [\"dsrc.loss=false\"]")
    return tuple(value)


def _seeds(value: Any, what: str) -> tuple[int, ...]:
    if isinstance(value, str):
        seeds = parse_ints(value, what)
    elif isinstance(value, list) and value and all(isinstance(v, int) and not isinstance(v, bool) for v in value):
        seeds = list(value)
    else:
        raise ConfigError(f"{what} must be a list of whole numbers or a text like \"1-10\"")
    if not seeds or len(set(seeds)) != len(seeds):
        raise ConfigError(f"{what} lists no seed or a seed twice; give each once")
    return tuple(int(s) for s in seeds)


def _arms(raw: Any, where: str) -> tuple[Arm, ...]:
    if not isinstance(raw, list) or not raw or not all(isinstance(a, dict) for a in raw):
        raise ConfigError(f"{where}: a study needs at least one [[arms]] table (name, set, grid)")
    arms = []
    for k, a in enumerate(raw):
        unknown = set(a) - {"name", "set", "grid"}
        if unknown:
            raise ConfigError(f"{where}: [[arms]] #{k + 1} has unknown key(s) {sorted(unknown)}; "
                              f"an arm has name, set and grid")
        name = _check_name(a.get("name"), f"{where}: [[arms]] #{k + 1}")
        grid = a.get("grid", {})
        if not isinstance(grid, dict) or any(not isinstance(v, list) or not v for v in grid.values()):
            raise ConfigError(f"{where}: arm {name}: grid must map settings to lists of values, "
                              f"e.g. grid = {{ \"icl.alpha\" = [0.1, 0.5] }}")
        if "seed" in grid:
            raise ConfigError(f"{where}: arm {name}: the seeds are the study's seeds, not a grid setting")
        arms.append(Arm(name, _strings(a.get("set", []), f"{where}: arm {name}: set"),
                        {str(key): tuple(v) for key, v in grid.items()}))
    names = [a.name for a in arms]
    if len(set(names)) != len(names):
        raise ConfigError(f"{where}: two arms are named alike ({names}); give each its own name")
    return tuple(arms)


def load_study(path: str | Path, *, seeds: Sequence[int] | None = None, duration_s: float | None = None,
               grid: Mapping[str, Sequence[Any]] | None = None, overrides: Sequence[str] = ()) -> Study:
    """Read and check a study file; ``seeds``, ``duration_s``, ``grid`` (new values for
    one of the study's grid settings) and ``overrides`` replace or extend the file's.
    Every run's scenario is checked here, before anything runs."""
    from ..scenario import load_scenario

    file = resolve_study_path(path)
    try:
        text = file.read_bytes().decode("utf-8-sig")  # a BOM (some editors write one) is no TOML error
        data = tomllib.loads(text)
    except UnicodeDecodeError:
        raise ConfigError(f"{file}: not a UTF-8 text file; a study is a TOML file (see studies/ring4.toml)") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{file}: not valid TOML ({exc}); fix the file") from None
    except OSError as exc:
        raise ConfigError(f"{file}: cannot read it ({exc.strerror or exc})") from None
    unknown = set(data) - {"study", "table", "arms"}
    if unknown:
        raise ConfigError(f"{file}: unknown table(s) {sorted(unknown)}; a study has [study], [table] and [[arms]]")
    s = data.get("study")
    if not isinstance(s, dict):
        raise ConfigError(f"{file}: no [study] table; a study names at least name, scenario, seeds and metrics")
    known = {"name", "description", "scenario", "seeds", "duration_s", "set", "metrics", "host", "x"}
    if set(s) - known:
        raise ConfigError(f"{file}: [study] has unknown key(s) {sorted(set(s) - known)}; known: {sorted(known)}")
    for key in ("name", "scenario", "seeds", "metrics"):
        if key not in s:
            raise ConfigError(f"{file}: [study] needs {key}")
    _check_name(s["name"], f"{file}: [study]")
    metrics = _strings(s["metrics"], f"{file}: [study] metrics")
    bad = [m for m in metrics if m not in STATISTICS]
    if bad or not metrics:
        raise ConfigError(f"{file}: metric {bad[0] if bad else '(none)'} is not one a study computes; "
                          f"choose from {', '.join(STATISTICS)}")
    host = s.get("host")
    if any(m.startswith("host_") for m in metrics) and not host:
        raise ConfigError(f"{file}: the host_* metrics need [study] host = \"<vehicle id>\"")
    arms = list(_arms(data.get("arms"), str(file)))
    for key, values in (grid or {}).items():
        hit = [k for k, a in enumerate(arms) if key in a.grid]
        if not hit:
            raise ConfigError(f"--grid {key}: the study has no grid setting {key} (its settings: "
                              f"{', '.join(sorted({k for a in arms for k in a.grid})) or 'none'})")
        for k in hit:
            arms[k] = Arm(arms[k].name, arms[k].overrides, {**arms[k].grid, key: tuple(values)})
    sets = list(_strings(s.get("set", []), f"{file}: [study] set"))
    duration = duration_s if duration_s is not None else s.get("duration_s")
    if duration is not None:
        if isinstance(duration, bool) or not isinstance(duration, (int, float)) or not 0 < duration < float("inf"):
            where = "--duration" if duration_s is not None else f"{file}: [study] duration_s ="
            raise ConfigError(f"{where} {duration!r} is not allowed: expected seconds > 0 (a number)")
        sets.append(f"sumo.duration_s={float(duration)!r}")
    table = data.get("table", {})
    if not isinstance(table, dict) or set(table) - {"mechanisms", "labels", "reference", "compare_arms"}:
        raise ConfigError(f"{file}: [table] takes mechanisms (a list), labels (a table), reference (a mechanism) "
                          f"and compare_arms (two arm names)")
    reference = table.get("reference")
    if reference is not None and not isinstance(reference, str):
        raise ConfigError(f"{file}: [table] reference must be a mechanism's name, e.g. \"centralized\"")
    compare = table.get("compare_arms")
    if compare is not None:
        compare = _strings(compare, f"{file}: [table] compare_arms")
        names = [a.name for a in arms]
        if len(compare) != 2 or compare[0] == compare[1] or not set(compare) <= set(names):
            raise ConfigError(f"{file}: [table] compare_arms must name two different arms of the study ({names})")
        if dict(arms[names.index(compare[0])].grid) != dict(arms[names.index(compare[1])].grid):
            raise ConfigError(f"{file}: [table] compare_arms {list(compare)}: the two arms need the same grid "
                              f"(the differences pair their runs cell by cell and seed by seed)")
    labels = table.get("labels", {})
    if not isinstance(labels, dict) or not all(isinstance(v, str) for v in labels.values()):
        raise ConfigError(f"{file}: [table] labels must map mechanisms to names, e.g. {{ \"icl:varmin\" = \"optimised\" }}")
    study = Study(
        name=str(s["name"]), description=str(s.get("description", "")), path=file, text=text,
        scenario=(file.parent / str(s["scenario"])).resolve(),
        seeds=tuple(seeds) if seeds is not None else _seeds(s["seeds"], f"{file}: [study] seeds"),
        overrides=tuple(sets) + tuple(overrides), arms=tuple(arms), metrics=metrics,
        host=str(host) if host else None, x=str(s["x"]) if s.get("x") else None,
        mechanisms=_strings(table["mechanisms"], f"{file}: [table] mechanisms") if "mechanisms" in table else None,
        labels=dict(labels), reference=reference, compare_arms=tuple(compare) if compare else None,
    )
    if study.x is not None and study.x not in study.keys:
        raise ConfigError(f"{file}: [study] x = {study.x!r} is none of the arms' grid settings ({study.keys})")
    mechanisms: set[str] = set()
    for arm in study.arms:  # every run's settings, before anything runs (a bad one fails here)
        for pt in grid_points(list(arm.grid.items()), study.seeds):
            try:
                sc = load_scenario(study.scenario, _run_overrides(study, arm, pt))
            except ConfigError as exc:
                raise ConfigError(f"{file}: arm {arm.name}: {exc}") from None
            mechanisms |= set(sc.estimation.mechanisms)
    _check_metrics(study, mechanisms)
    return study


def _check_metrics(study: Study, mechanisms: set[str]) -> None:
    """ConfigError for a table that could only come out empty: a table mechanism no arm
    runs, or metrics that only filter mechanisms have when no arm runs one."""
    missing = [m for m in (*(study.mechanisms or ()), *([study.reference] if study.reference else []))
               if m not in mechanisms]
    if missing:
        raise ConfigError(f"{study.path}: [table] names the mechanism {missing[0]}, which no arm runs "
                          f"(the arms run {', '.join(sorted(mechanisms))}); add it to an arm's estimation.mechanisms")
    filters = mechanisms - {"raw"}
    needs_filter = [m for m in study.metrics if m in ("spread_m", "common_rmse_m", "loss_share")]
    if needs_filter and not filters:
        raise ConfigError(f"{study.path}: metric {needs_filter[0]} needs a filter mechanism (centralized, "
                          f"decentralized or icl) in an arm; the arms run only raw")


def _run_overrides(study: Study, arm: Arm, pt: SweepPoint) -> list[str]:
    return _point_overrides((*study.overrides, *arm.overrides), pt)


def check_study_dir(out: Path, study: Study) -> None:
    """IclError unless ``out`` is new, empty, or a folder this study wrote."""
    marker = out / STUDY_MARKER
    check_not_dangling(out)
    if out.exists() and not out.is_dir():
        raise IclError(f"--out {out} is a file, not a folder; give a new folder or this study's folder")
    if marker.exists():
        try:
            found = json.loads(marker.read_text(encoding="utf-8")).get("name")
        except (OSError, ValueError, AttributeError):
            raise IclError(f"--out {out}: its {STUDY_MARKER} is unreadable (damaged); give another --out, or remove "
                           f"{marker} to adopt the folder") from None
        if found != study.name:
            raise IclError(f"--out {out} holds study {found!r}, not {study.name!r}; choose another --out")
    elif out.exists() and (not out.is_dir() or any(p.name != LOCK_FILE for p in out.iterdir())):
        raise IclError(f"--out {out} exists and is not a study folder (no {STUDY_MARKER}); give a new folder")


def run_study(study: Study, out: Path, *, workers: int = 2, scheduler: str | None = None,
              progress: bool = True) -> str:
    """Run every arm of ``study`` into ``out`` and write its tables and figure; returns
    the Markdown table. Re-running resumes (complete runs with the same settings are kept)."""
    out = Path(out)
    check_study_dir(out, study)
    if scheduler:
        check_scheduler(scheduler)

    def arm_sweep(arm: Arm, check_only: bool):
        return sweep(study.scenario, [], study.seeds, out / arm.name, grid=dict(arm.grid),
                     overrides=(*study.overrides, *arm.overrides), workers=workers,
                     scheduler=None if check_only else scheduler, progress=progress, log=lambda _m: None,
                     allow_no_grid=True, desc=f"{study.name}:{arm.name}", check_only=check_only)

    for arm in study.arms:  # every arm's folder and complete runs checked before anything is written or run
        arm_sweep(arm, check_only=True)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise write_error(out, exc) from exc
    with folder_lock(out, "study"):  # a second study into this folder refuses (each arm's sweep locks its own)
        return _run_study_locked(study, out, arm_sweep)


def _run_study_locked(study: Study, out: Path, arm_sweep) -> str:
    """The part of :func:`run_study` that writes, with the study folder locked."""
    try:
        atomic_write_json(out / STUDY_MARKER, {
            "name": study.name, "description": study.description, "study_file": str(study.path),
            "scenario": str(study.scenario), "seeds": list(study.seeds), "overrides": list(study.overrides),
            "arms": [{"name": a.name, "overrides": list(a.overrides), "grid": {k: list(v) for k, v in a.grid.items()}}
                     for a in study.arms],
            "metrics": list(study.metrics), "host": study.host, "study_text": study.text,
        })
    except OSError as exc:
        raise write_error(out, exc) from exc
    failed: list[str] = []
    for arm in study.arms:
        try:
            arm_sweep(arm, check_only=False)
        except RunsFailed as exc:  # the other arms still run; the tables say what is there
            failed.append(f"arm {arm.name}: {exc}")
    runs = collect_study(study, out)
    keys = ["arm", *study.keys]
    ci = seed_intervals(runs, keys, statistics=study.metrics)
    ci = ci[ci["n_seeds"] > 0]  # a statistic of other rows (the run's, or a mechanism's)
    if study.mechanisms is not None:
        ci = ci[ci["mechanism"].isin([*study.mechanisms, _RUN])]
    ci = ci.assign(paired=False)
    paired = paired_differences(study, runs)
    if study.mechanisms is not None and not paired.empty:  # the table's mechanisms, in both of its parts
        base = paired["mechanism"].str.split(" - ", n=1).str[0]
        paired = paired[base.isin(study.mechanisms)]
    if not paired.empty:
        ci = pd.concat([ci, seed_intervals(paired, keys, statistics=_paired_metrics(study)).assign(paired=True)],
                       ignore_index=True)
    table_md = study_markdown(study, ci)
    try:
        atomic_write_csv(out / "study_runs.csv", runs)
        atomic_write_csv(out / "study_table.csv", ci)
        atomic_write_text(out / "study_table.md", table_md)
        if not ci.empty:
            from ..report.plots import plot_study

            paired_rows = ci["paired"].astype(bool)
            if paired_rows.any():
                plot_study(ci[paired_rows], study.x, _paired_metrics(study), out / "study_paired.png",
                           labels=paired_labels(study, ci[paired_rows]["mechanism"]),
                           title=f"{study.name}: paired differences, mean over seeds, bars = 95 % t-interval of the "
                                 f"differences", zero_line=True)
            plot_study(ci[~paired_rows], study.x, list(study.metrics), out / "study.png", labels=study.labels,
                       title=f"{study.name}: mean over seeds, bars = 95 % t-interval over seeds")
            if "wall_per_sim_s" in study.metrics and "rmse_m" in study.metrics:
                from ..report.plots import plot_cost_tradeoff

                plot_cost_tradeoff(ci[~paired_rows], keys, out / "study_cost.png", labels=study.labels,
                                   title=f"{study.name}: RMSE against the run's cost, mean over seeds, bars = 95 % "
                                         f"t-interval over seeds")
    except OSError as exc:
        raise write_error(out, exc) from exc
    if failed:
        raise IclError(f"{len(failed)} arm(s) of the study had failed runs, first: {failed[0]}")
    empty = [m for m in study.metrics if runs.empty or m not in runs or not pd.to_numeric(runs[m], errors="coerce").notna().any()]
    if empty:
        why = f" (no run has a vehicle {study.host!r})" if study.host and empty[0].startswith("host_") else ""
        raise IclError(f"metric {empty[0]} has no value in any run of the study{why}; the tables in {out} lack it: "
                       f"fix the study file (metrics, host) and run it again")
    return table_md


def _host_row(summary: pd.DataFrame, host: str) -> pd.DataFrame:
    h = summary[summary["vehicle_id"] == host]
    keep = [c for c in ("rmse_m", "mean_m", "p95_m", "reduction_pct") if c in h]
    return h[["mechanism", *keep]].rename(columns={c: f"host_{c}" for c in keep})


def run_statistics(run_dir: Path, host: str | None, metrics: Sequence[str] = RUN_STATISTICS) -> dict:
    """Per run, those of :data:`RUN_STATISTICS` in ``metrics``: the share of packets lost
    (attempted within MR but not delivered), the mean number of connected vehicles, with
    a host the mean number of other connected vehicles within ER and within MR of the host
    (true positions, per epoch); what the run cost: wall seconds per simulated second of
    the measured period (``measured_wall_s / simulated_s`` of the manifest: without the
    start-up and the figures; it counts whatever else shared the machine, so a study that
    weighs it runs one worker at a time) and the run's peak memory [MB] (NaN where the
    manifest's is not the run's own, ``peak_rss_scope``)."""
    manifest = read_json(run_dir / "manifest.json", "the run's manifest")
    row: dict = {}
    if "wall_per_sim_s" in metrics:
        wall, sim = manifest.get("measured_wall_s"), manifest.get("simulated_s")
        row["wall_per_sim_s"] = round(wall / sim, 4) if wall is not None and sim else np.nan
    if "peak_rss_mb" in metrics:  # only a run's own peak (older manifests: the process's since it started)
        own = manifest.get("peak_rss_scope") == "run"
        row["peak_rss_mb"] = manifest.get("peak_rss_mb", np.nan) if own else np.nan
    if not set(metrics) & set(CHANNEL_STATISTICS):
        return row
    d = manifest.get("dsrc", {})
    att, dlv = d.get("packets_attempted"), d.get("packets_delivered")
    row["loss_share"] = round(1.0 - dlv / att, 4) if att else np.nan
    cfg = read_toml(run_dir / "config.toml", "the run's settings").get("dsrc", {})
    cfg = cfg if isinstance(cfg, dict) else {}
    cols = ("t_s", "vehicle_id", "x_m", "y_m")
    table = read_table(run_dir / "vehicles.csv", "the run's table", columns=cols, numeric=("t_s", "x_m", "y_m"),
                       usecols=cols, dtype={"vehicle_id": str})
    row["connected_mean"] = round(float(table.groupby("t_s").size().mean()), 2) if len(table) else np.nan
    if host is not None:
        ranges = (cfg.get("effective_range_m", np.nan), cfg.get("max_range_m", np.nan))
        near = neighbours_within(table, host, ranges) if np.isfinite(ranges).all() else [np.nan, np.nan]
        row["host_within_er"], row["host_within_mr"] = (round(v, 2) for v in near)
    return row


def collect_study(study: Study, out: Path) -> pd.DataFrame:
    """``study_runs.csv``: per complete run and mechanism, the arm, its settings, the seed
    and every statistic; the per-run figures (channel, cost) as mechanism ``run``."""
    rows = []
    keys = study.keys
    for arm in study.arms:
        for pt in grid_points(list(arm.grid.items()), study.seeds):
            run_dir = out / arm.name / pt.name
            if not _is_complete(run_dir):
                continue
            s = run_summary(run_dir)
            t = s[s["vehicle_id"] == "ALL"].drop(columns=["vehicle_id"])
            if study.host is not None:
                t = t.merge(_host_row(s, study.host), on="mechanism", how="left")
            if set(study.metrics) & set(RUN_STATISTICS):
                per_run = run_statistics(run_dir, study.host, study.metrics)
                t = pd.concat([t, pd.DataFrame([{"mechanism": _RUN, **per_run}])], ignore_index=True)
            cell = dict(pt.settings)
            t.insert(0, "seed", pt.seed)
            for k in reversed(keys):
                v = cell.get(k, np.nan)
                t.insert(0, _column(k), json.dumps(v) if isinstance(v, (list, dict)) else v)
            t.insert(0, "arm", arm.name)
            rows.append(t)
    if not rows:
        return pd.DataFrame(columns=["arm", *(_column(k) for k in keys), "seed", "mechanism", *study.metrics])
    return pd.concat(rows, ignore_index=True)
