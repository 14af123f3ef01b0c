"""The Python surface of icl_sumo, for notebooks and scripts (also re-exported as ``icl_sumo.*``).

The command line (:mod:`icl_sumo.cli`) is a thin layer over these functions, so a run, a
sweep or a study made here is the same as one made with ``python -m icl_sumo``: the same
checks (a user error is an :class:`~icl_sumo.errors.IclError` with a one-line message,
raised before anything is written), the same folders and files, resumable sweeps and
studies. Importing this module imports nothing heavy (no SUMO, numpy or pandas): they are
loaded by the first call that needs them.

Running::

    load_scenario(path, overrides=None, *, seed=None, duration_s=None, penetration=None) -> Scenario
    run(scenario_or_path, out=None, *, duration_s=None, seed=None, penetration=None, overrides=(),
        progress=True, log=print) -> RunResult
    sweep(scenario_path, out, *, penetration=None, grid=None, seeds=(1,), duration_s=None, overrides=(),
          workers=2, scheduler=None, progress=True, log=print) -> SweepResult
    study(study_path, out=None, *, seeds=None, duration_s=None, grid=None, overrides=(),
          workers=2, scheduler=None, progress=True) -> StudyResult
    write_report(folder, out=None) -> Path

Reading (tidy pandas tables: one row per observation, one column per variable)::

    read_run(folder)    -> summary.csv: one row per vehicle (and "ALL") and mechanism
    read_sweep(folder)  -> sweep_summary.csv: one row per run and mechanism (grid settings, seed, statistics)
    read_study(folder)  -> study_runs.csv: one row per run and mechanism (arm, settings, seed, statistics)

``overrides`` are ``"section.key=value"`` strings (TOML values, as ``--set`` takes them) or
a mapping ``{"section.key": value}`` of Python values.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

from .errors import ConfigError, IclError

if TYPE_CHECKING:  # pragma: no cover - types only, never imported at run time here
    import pandas as pd

    from .scenario import Scenario

__all__ = [
    "RunResult", "StudyResult", "SweepResult", "load_scenario", "read_run", "read_study", "read_sweep", "run",
    "study", "sweep", "write_report",
]

Overrides = Sequence[str] | Mapping[str, Any] | str | None


def _override_list(overrides: Overrides) -> list[str]:
    """``overrides`` as ``section.key=value`` strings (a mapping's values written as TOML)."""
    if overrides is None:
        return []
    if isinstance(overrides, str):
        return [overrides]
    if not isinstance(overrides, Mapping):
        return [str(o) for o in overrides]
    from .config import toml_value  # here, not at import: importing icl_sumo loads only what it must

    out = []
    for key, value in overrides.items():
        if isinstance(value, Mapping):
            raise ConfigError(f"overrides: {key} is a table; give its fields one by one, e.g. "
                              f"{{\"{key}.<field>\": value}}")
        try:
            out.append(f"{key}={toml_value(value)}")
        except TypeError:
            raise ConfigError(f"overrides: {key} = {value!r} is not a TOML value (a number, string, bool "
                              f"or a list of them); give it as text, e.g. \"{key}=...\"") from None
    return out


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{what}={value!r} is not allowed: expected a number")
    return float(value)


def _shortcuts(seed, duration_s, penetration, overrides: Overrides) -> list[str]:
    """The overrides of a run: ``seed``, ``duration_s``, ``penetration`` first, then ``overrides``
    (as the command line's ``--seed``, ``--duration``, ``--penetration`` and ``--set``)."""
    sets = []
    if seed is not None:
        sets.append(f"seed={seed}")
    if duration_s is not None:
        sets.append(f"sumo.duration_s={_number(duration_s, 'duration_s')!r}")
    if penetration is not None:
        sets.append(f"traffic.penetration={_number(penetration, 'penetration')!r}")
    return sets + _override_list(overrides)


def _seeds(seeds: Sequence[int] | str | int, what: str) -> list[int]:
    from .experiment.sweep import parse_ints

    if isinstance(seeds, str):
        return parse_ints(seeds, what)
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        return [seeds]
    return [int(s) for s in seeds]


def _grid(grid: Mapping[str, Any] | None) -> dict[str, list[Any]]:
    """``{key: values}``; a single value (not a list) is a grid of one."""
    return {str(k): (list(v) if isinstance(v, (list, tuple)) else [v]) for k, v in (grid or {}).items()}


def _read_csv(path: Path, **kw) -> "pd.DataFrame":
    """The table at ``path`` through the project's readers (one line naming the file when it
    is damaged: :func:`icl_sumo.settings.files.read_table`)."""
    from .settings.files import read_table

    return read_table(path, **kw)


def _folder(folder: str | Path, marker: str, kind: str, writer: str) -> Path:
    folder = Path(folder)
    if not (folder / marker).is_file():
        raise IclError(f"{folder} is not a {kind} folder (no {marker}); give a folder written by {writer}")
    return folder


def _table(folder: Path, name: str, kind: str, **kw) -> "pd.DataFrame":
    path = folder / name
    if not path.is_file():
        raise IclError(f"{folder}: no {name} (the {kind} ended before writing it); run the {kind} again")
    return _read_csv(path, **kw)


# --- results -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunResult:
    """A run folder: ``folder``; ``summary`` (:func:`read_run`), ``manifest``, ``status`` and
    ``vehicles()`` read from it on access."""

    folder: Path

    @property
    def manifest(self) -> dict:
        """``manifest.json``: status, seeds, versions, timings, the SUMO commands."""
        from .settings.files import read_json

        return read_json(self.folder / "manifest.json", "the run's manifest")

    @property
    def status(self) -> str:
        """``complete``, ``interrupted``, ``failed`` (or ``running`` while it runs)."""
        return str(self.manifest.get("status"))

    @property
    def summary(self) -> "pd.DataFrame":
        """One row per vehicle (and ``ALL``) and mechanism: ``rmse_m``, ``mean_m``, ``p95_m``, ..."""
        return read_run(self.folder)

    def vehicles(self, columns: Sequence[str] | None = None) -> "pd.DataFrame":
        """``vehicles.csv``: one row per recorded step and connected vehicle (``t_s``,
        ``vehicle_id``, truth, ``<mechanism>_err_m``, ...); ``columns`` reads only those."""
        return _read_csv(self.folder / "vehicles.csv", columns=list(columns or ()),
                         usecols=list(columns) if columns is not None else None, dtype={"vehicle_id": str})

    def report(self, out: str | Path | None = None) -> Path:
        """Write the run's ``report.html`` (:func:`write_report`)."""
        return write_report(self.folder, out)


@dataclass(frozen=True)
class SweepResult:
    """A sweep folder: ``folder`` and ``summary`` (:func:`read_sweep`); ``stats`` (mean and
    95 % interval over seeds per cell), ``markdown`` and ``runs()`` read on access."""

    folder: Path
    summary: "pd.DataFrame"

    @property
    def stats(self) -> "pd.DataFrame":
        """``sweep_stats.csv``: per cell, mechanism and statistic the mean over seeds and its interval."""
        return _table(self.folder, "sweep_stats.csv", "sweep")

    @property
    def markdown(self) -> str:
        """``sweep_stats.md``, the table the command line prints."""
        return (self.folder / "sweep_stats.md").read_text(encoding="utf-8")

    def runs(self) -> dict[str, RunResult]:
        """The sweep's run folders by name (``pen0.1_seed1``, ...)."""
        return {p.name: RunResult(p) for p in sorted(self.folder.iterdir()) if (p / "manifest.json").is_file()}

    def report(self, out: str | Path | None = None) -> Path:
        return write_report(self.folder, out)


@dataclass(frozen=True)
class StudyResult:
    """A study folder: ``folder`` and ``markdown`` (``study_table.md``); ``runs``
    (:func:`read_study`), ``table`` (``study_table.csv``) and ``arms()`` read on access."""

    folder: Path
    markdown: str

    @property
    def runs(self) -> "pd.DataFrame":
        """One row per run and mechanism: arm, grid settings, seed, every statistic."""
        return read_study(self.folder)

    @property
    def table(self) -> "pd.DataFrame":
        """``study_table.csv``: per arm, cell, mechanism and metric the mean over seeds and its 95 % interval."""
        return _table(self.folder, "study_table.csv", "study")

    def arms(self) -> dict[str, SweepResult]:
        """Each arm's sweep folder by arm name."""
        from .settings.files import read_json

        out = {}
        for arm in read_json(self.folder / "study.json", "the study's marker")["arms"]:
            folder = self.folder / arm["name"]
            if (folder / "sweep_summary.csv").is_file():
                out[arm["name"]] = SweepResult(folder, read_sweep(folder))
        return out

    def report(self, out: str | Path | None = None) -> Path:
        return write_report(self.folder, out)


# --- running -----------------------------------------------------------------------------------


def load_scenario(path: str | Path, overrides: Overrides = None, *, seed: int | None = None,
                  duration_s: float | None = None, penetration: float | None = None) -> "Scenario":
    """Read and validate a scenario folder (or its ``scenario.toml``) with ``overrides``
    applied after ``seed``, ``duration_s`` (``sumo.duration_s``) and ``penetration``
    (``traffic.penetration``); returns the frozen :class:`~icl_sumo.scenario.Scenario`."""
    from . import scenario

    return scenario.load_scenario(path, _shortcuts(seed, duration_s, penetration, overrides))


def run(scenario_or_path: "str | Path | Scenario", out: str | Path | None = None, *, duration_s: float | None = None,
        seed: int | None = None, penetration: float | None = None, overrides: Overrides = (), progress: bool = True,
        log: Callable[[str], None] | None = print) -> RunResult:
    """Run a scenario (a folder, or a :class:`~icl_sumo.scenario.Scenario` from
    :func:`load_scenario`) into ``out`` (default: a new ``runs/<name>-<time>`` under the
    current folder); ``duration_s``, ``seed``, ``penetration`` and ``overrides`` as
    :func:`load_scenario`. ``log`` gets the summary lines (None: silent). Returns the
    :class:`RunResult`; an interrupted run (Ctrl-C) raises KeyboardInterrupt with its
    folder flagged ``interrupted`` and readable."""
    from .experiment.run import run_scenario
    from .scenario import Scenario, with_overrides

    sets = _shortcuts(seed, duration_s, penetration, overrides)
    if isinstance(scenario_or_path, Scenario):
        scenario = with_overrides(scenario_or_path, sets) if sets else scenario_or_path
    else:
        scenario = load_scenario(scenario_or_path, sets)
    folder = run_scenario(scenario, Path(out) if out is not None else None, progress=progress,
                          log=log if log is not None else (lambda _line: None))
    return RunResult(Path(folder))


def sweep(scenario_path: str | Path, out: str | Path, *, penetration: Sequence[float] | None = None,
          grid: Mapping[str, Any] | None = None, seeds: Sequence[int] | str | int = (1,),
          duration_s: float | None = None, overrides: Overrides = (), workers: int = 2,
          scheduler: str | None = None, progress: bool = True, log: Callable[[str], None] | None = print) -> SweepResult:
    """Run a scenario over a grid (the product of the ``penetration`` rates and of each
    ``grid`` setting's values, ``{"dsrc.max_range_m": [300, 600]}``) times ``seeds`` (a list
    or ``"1-5"``) into ``out``, in ``workers`` local processes (1: in this process) or on a
    dask ``scheduler``; resumable (complete runs with the same settings are kept).
    ``duration_s`` is applied after ``overrides``. Returns the :class:`SweepResult`."""
    from .experiment import sweep as sweeps

    sets = _override_list(overrides) + ([f"sumo.duration_s={_number(duration_s, 'duration_s')!r}"]
                                        if duration_s is not None else [])
    table = sweeps.sweep(scenario_path, list(penetration or []), _seeds(seeds, "--seeds"), Path(out), grid=_grid(grid),
                         overrides=sets, workers=workers, scheduler=scheduler, progress=progress,
                         log=log if log is not None else (lambda _line: None))
    return SweepResult(Path(out), table)


def study(study_path: str | Path, out: str | Path | None = None, *, seeds: Sequence[int] | str | int | None = None,
          duration_s: float | None = None, grid: Mapping[str, Any] | None = None, overrides: Overrides = (),
          workers: int = 2, scheduler: str | None = None, progress: bool = True) -> StudyResult:
    """Run a named study (``studies/ring4`` or a path to its TOML file) into ``out``
    (default ``runs/study_<name>``); ``seeds``, ``duration_s``, ``grid`` (new values for one
    of its grid settings) and ``overrides`` run a part of it or change every run. Resumable.
    Returns the :class:`StudyResult`."""
    from .experiment.study import load_study, run_study

    spec = load_study(study_path, seeds=_seeds(seeds, "--seeds") if seeds is not None else None,
                      duration_s=duration_s, grid=_grid(grid), overrides=_override_list(overrides))
    folder = Path(out) if out is not None else Path("runs") / f"study_{spec.name}"
    markdown = run_study(spec, folder, workers=workers, scheduler=scheduler, progress=progress)
    return StudyResult(folder, markdown)


def write_report(folder: str | Path, out: str | Path | None = None) -> Path:
    """One self-contained ``report.html`` of a run, sweep or study folder (default
    ``<folder>/report.html``); returns its path."""
    from .report.html import write_report as write

    return write(Path(folder), Path(out) if out is not None else None)


# --- reading -----------------------------------------------------------------------------------


def read_run(folder: str | Path) -> "pd.DataFrame":
    """A run's ``summary.csv``: one row per vehicle (``vehicle_id``, ``ALL`` for the whole
    run) and mechanism, with ``rmse_m``, ``mean_m``, ``p95_m``, ``n``, ``reduction_pct``, ..."""
    folder = _folder(folder, "manifest.json", "run", "icl_sumo.run or `python -m icl_sumo run`")
    return _table(folder, "summary.csv", "run", dtype={"vehicle_id": str})


def read_sweep(folder: str | Path) -> "pd.DataFrame":
    """A sweep's ``sweep_summary.csv``: the overall row of every complete run and mechanism,
    with the grid settings (one column each), ``seed`` and the statistics."""
    folder = _folder(folder, "sweep.json", "sweep", "icl_sumo.sweep or `python -m icl_sumo sweep`")
    return _table(folder, "sweep_summary.csv", "sweep")


def read_study(folder: str | Path) -> "pd.DataFrame":
    """A study's ``study_runs.csv``: one row per run and mechanism (``arm``, the grid
    settings, ``seed``, every statistic; the per-run figures as mechanism ``run``)."""
    folder = _folder(folder, "study.json", "study", "icl_sumo.study or `python -m icl_sumo study`")
    return _table(folder, "study_runs.csv", "study")
