"""Sweeps: one scenario over a grid of penetration rates x seeds, run in parallel.

Each grid point is an ordinary run (its own folder ``pen<rate>_seed<seed>/`` with the usual
outputs); libsumo allows one simulation per process, so runs go to separate processes:
a dask.distributed cluster (``--scheduler tcp://host:8786`` for one beyond this machine,
otherwise a local cluster of ``--workers`` single-threaded worker processes), or run one
after another in this process with ``--workers 1``.

A sweep can be resumed: runs whose manifest says ``complete`` and whose resolved settings
(their ``config.toml``) equal the requested ones are kept; an unfinished run folder is
moved aside (``<name>.unfinished-<k>``, nothing is deleted) and run again. A complete run
made with other settings is an error, before anything is run or moved, naming the keys
that differ (start afresh with another ``--out``, or remove the folder). Everything is
checked before a worker starts: the grid (rates, seeds, duplicates), ``--workers``, the
scenario at every grid point, and the sweep folder (``sweep.json`` marks one; a run
folder or an unrelated non-empty folder is refused).
At the end ``sweep_summary.csv`` holds the overall row of every run and mechanism,
``sweep_paired.csv`` the same for one fixed set of vehicles per seed (those connected at
the lowest rate, :func:`collect_paired`), and ``sweep_rmse.png`` the RMSE against the
penetration rate (mean and spread over seeds; dashed: the paired panel).
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import itertools
import json
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np
import pandas as pd
import tomli_w

from ..config import toml_value
from ..errors import ConfigError, DataError, IclError
from ..scenario import MOVED_KEYS, Scenario, load_scenario, scenario_to_dict
from ..settings import check_not_dangling
from ..settings.files import read_header, read_json, read_table
from .interrupts import HeldSignals, signal_name
from .analysis import SEED_STATISTICS, _column, seed_intervals, stats_markdown  # noqa: F401 (also re-exported)
from .record import atomic_write_csv, atomic_write_json, atomic_write_text, write_error
from ..report.summary import ERR_SUFFIX, error_columns, stats


class RunsFailed(IclError):
    """Some runs of a sweep failed (the others are complete and summarised)."""


@dataclass(frozen=True)
class SweepPoint:
    """One run of a sweep: the grid cell's settings (``(key, value)`` pairs in grid order)
    and the seed."""

    settings: tuple[tuple[str, Any], ...]
    seed: int

    @property
    def penetration(self) -> float | None:
        return dict(self.settings).get(PENETRATION_KEY)

    @property
    def name(self) -> str:
        """The run folder's name: ``pen<rate>_seed<seed>`` for a penetration grid (the
        folders of earlier sweeps), else ``<key><value>_..._seed<seed>`` with each key's
        last part, the penetration rate first when it is swept (``penetration0.1_max_range_m300_seed2``)."""
        if [k for k, _ in self.settings] == [PENETRATION_KEY]:
            return f"pen{self.settings[0][1]:g}_seed{self.seed}"
        parts = [f"{k.rsplit('.', 1)[-1]}{_value_text(v)}" for k, v in self.settings]
        return "_".join(parts + [f"seed{self.seed}"])


PENETRATION_KEY = "traffic.penetration"


def _value_text(v: Any) -> str:
    """A setting value as a folder-name part (numbers in %g, other values with every
    character but letters, digits, '.', '+', '-' dropped)."""
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, (int, float)):
        return f"{v:g}"
    return re.sub(r"[^A-Za-z0-9.+-]", "", str(v)) or "x"


def split_values(text: str) -> list[str]:
    """``"a,b,[c,d]"`` -> ``["a", "b", "[c,d]"]``: commas inside brackets or quotes do not
    split (a list-valued setting is one value)."""
    out, depth, quote, cur = [], 0, "", []
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    out.append("".join(cur).strip())
    return [v for v in out if v]


def parse_grid(items: Sequence[str]) -> dict[str, list[Any]]:
    """``--grid section.key=V1,V2`` texts -> ``{key: [values]}`` (values read as TOML, a
    bare word as a string, as ``--set`` does); ConfigError naming a bad item."""
    grid: dict[str, list[Any]] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key or any(not part for part in key.split(".")):
            raise ConfigError(f"--grid {item!r} is not of the form section.key=V1,V2,...; e.g. "
                              f"--grid dsrc.max_range_m=300,600")
        if key in grid:
            raise ConfigError(f"--grid names {key} twice; give all its values in one --grid {key}=V1,V2")
        if key == "seed":
            raise ConfigError("--grid seed=... is not a setting to sweep; give the seeds with --seeds 1,2,3")
        values = [_parse_value(v) for v in split_values(raw)]
        if not values:
            raise ConfigError(f"--grid {key} has no values; write --grid {key}=V1,V2,...")
        if len({json.dumps(v, sort_keys=True) for v in values}) != len(values) or \
                len({v for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)}) != \
                sum(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            raise ConfigError(f"--grid {key} lists a value twice ({raw}); give each once")
        grid[key] = values
    return grid


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except (tomllib.TOMLDecodeError, ValueError):
        return text  # a bare word: a string, as --set takes it


def parse_floats(text: str, what: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"{what} {text!r} is not a comma-separated list of numbers, e.g. 0.1,0.3,0.5") from None


_INT = re.compile(r"[0-9]+")
#: the most numbers one range of ``parse_ints`` may list (a typo such as 1-999999999 is an error)
MAX_RANGE = 100_000


def parse_ints(text: str, what: str) -> list[int]:
    """``"1,2,5-8"`` -> ``[1, 2, 5, 6, 7, 8]`` (ranges inclusive, ASCII digits only);
    ConfigError naming a bad item, an empty list or a number given twice."""
    out: list[int] = []
    for item in (v.strip() for v in text.split(",")):
        if not item:
            continue
        lo, dash, hi = item.partition("-")
        if dash and _INT.fullmatch(lo) and _INT.fullmatch(hi):
            a, b = int(lo), int(hi)
            if b < a:
                raise ConfigError(f"{what} {text!r}: the range {item} runs backwards; write it low-high, e.g. 1-10")
            if b - a >= MAX_RANGE:
                raise ConfigError(f"{what} {text!r}: the range {item} has {b - a + 1} numbers; at most {MAX_RANGE} "
                                  f"in one range; give fewer")
            out.extend(range(a, b + 1))
        elif _INT.fullmatch(item.removeprefix("-")):  # a negative seed: the scenario says what is allowed
            out.append(int(item))
        else:
            raise ConfigError(f"{what} {text!r} is not a comma-separated list of whole numbers or ranges, "
                              f"e.g. 1,2,3 or 1-10")
    if not out:
        raise ConfigError(f"{what} {text!r} lists no number; give e.g. 1,2,3 or 1-10")
    seen: set[int] = set()
    twice = next((v for v in out if v in seen or seen.add(v)), None)
    if twice is not None:
        raise ConfigError(f"{what} {text!r} lists {twice} twice; give each once")
    return out


def _point_overrides(overrides: Sequence[str], point: SweepPoint) -> list[str]:
    return [*overrides, *(f"{k}={toml_value(v)}" for k, v in point.settings), f"seed={point.seed}"]


def _run_point(scenario_path: str, overrides: tuple[str, ...], point: SweepPoint, out_dir: str,
               threads: int | None = None) -> str:
    """Run one grid point (in a worker process). Returns the run folder. ``threads``: the
    compiled kernels' threads in this process (the local workers share the machine's
    cores: two workers with two threads each on two cores would only take turns); None
    leaves numba's default (every core)."""
    from .run import run_scenario

    if threads:
        import numba

        numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))

    sc = load_scenario(scenario_path, _point_overrides(overrides, point))
    return str(run_scenario(sc, Path(out_dir), progress=False, log=lambda _msg: None))


def run_summary(run_dir: Path) -> pd.DataFrame:
    """A complete run's ``summary.csv`` (vehicle ids as text); DataError (one line naming
    the file) when its manifest does not say ``complete`` or the summary is missing,
    damaged or lacks its overall rows."""
    manifest = read_json(run_dir / "manifest.json", "the run's manifest")
    if manifest.get("status") != "complete":
        raise DataError(f"{run_dir} is not complete (status {manifest.get('status')!r})")
    table = read_table(run_dir / "summary.csv", "the run's summary", columns=("vehicle_id", "mechanism"),
                       numeric=("rmse_m", "mean_m", "p95_m"), dtype={"vehicle_id": str}, allow_empty=False)
    if not (table["vehicle_id"] == "ALL").any():
        raise DataError(f"the run's summary {run_dir / 'summary.csv'} has no overall (vehicle_id ALL) rows")
    return table


def complete_problem(run_dir: Path) -> str | None:
    """None if ``run_dir`` is a complete run with a readable summary; else why not (a run
    whose manifest says ``complete`` but whose summary is lost or damaged is run again)."""
    try:
        run_summary(run_dir)
    except DataError as exc:
        return str(exc)
    return None


def worker_core_share() -> int | None:
    """In a dask worker: the cores of its host over the task slots of all the workers on
    that host (``os.cpu_count() // sum(nthreads)``, at least 1), so that the compiled
    kernels of the runs that share a host do not oversubscribe it (two workers with
    numba's default of every core each, on two cores, ran a sweep 0.89x as fast as one
    worker: tools/bench_workers.py). None outside a worker, or when the scheduler does not
    say (numba's default stays)."""
    try:
        from distributed import get_client, get_worker

        me = get_worker()
        info = get_client().scheduler_info()["workers"]
    except Exception:  # not in a worker, or no scheduler to ask
        return None
    host = info.get(me.address, {}).get("host")
    slots = sum(int(w.get("nthreads", 1)) for w in info.values() if w.get("host") == host) if host else 0
    if slots <= 0:
        return None
    return max(1, (os.cpu_count() or 1) // slots)


def _run_point_quietly(scenario_path: str, overrides: tuple[str, ...], point: SweepPoint, out_dir: str,
                       threads: int | None = None) -> tuple[str, str]:
    """:func:`_run_point` in a dask worker: ``("ok", folder)``, or ``("error", line)`` for
    a user error, returned rather than raised so that the worker does not log its
    traceback ("Compute Failed"); the sweep reports the one line."""
    import threading

    from tqdm import tqdm

    # tqdm's default lock is a multiprocessing one (a named semaphore); a worker stopped with
    # its sweep would leave it behind ("leaked semaphore objects"): one thread lock suffices here
    tqdm.set_lock(threading.RLock())
    if threads is None:  # a cluster's worker: its share of its own host's cores
        threads = worker_core_share()
    try:
        return "ok", _run_point(scenario_path, overrides, point, out_dir, threads)
    except IclError as exc:
        return "error", str(exc)


#: Held (``fcntl.flock``) in a sweep or study folder while it runs; a second process refuses.
LOCK_FILE = ".lock"


@contextlib.contextmanager
def folder_lock(folder: Path, what: str) -> Iterator[None]:
    """Hold ``folder``'s lock (:data:`LOCK_FILE`, which holds the holder's process id) for
    the block; IclError (one line) if another process holds it. The kernel releases it
    when the process ends, however it ends, so a killed sweep leaves no stale lock."""
    path = Path(folder) / LOCK_FILE
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise write_error(path, exc) from exc
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "?"
        os.close(fd)
        raise IclError(f"{folder} is in use: another {what} (process {holder}) is running into it; wait for it to "
                       f"end, or choose another --out") from None
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
        yield
    finally:
        os.close(fd)  # releases the lock


def _is_complete(run_dir: Path) -> bool:
    return complete_problem(run_dir) is None


def _said_complete(run_dir: Path) -> bool:
    """Whether the run's manifest says ``complete`` (whatever its summary)."""
    try:
        return read_json(run_dir / "manifest.json").get("status") == "complete"
    except DataError:
        return False


def _move_aside(run_dir: Path) -> None:
    k = 1
    while (aside := run_dir.with_name(f"{run_dir.name}.unfinished-{k}")).exists():
        k += 1
    run_dir.rename(aside)


#: Marks a sweep folder (the grid and the settings it was started with).
SWEEP_MARKER = "sweep.json"
_SWEEP_ENTRY = re.compile(r"([^/]+_seed\d+(\.unfinished-\d+)?|sweep_summary\.csv|sweep_paired\.csv|sweep_rmse\.png"
                          r"|sweep_stats\.csv|sweep_stats\.md|sweep_ci\.png|sweep\.json|\.lock|\..*\.tmp)")


def _flat(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in data.items():
        if isinstance(v, Mapping):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def resolved_settings(scenario: Scenario) -> dict[str, Any]:
    """The scenario's settings as written to a run's ``config.toml`` and read back
    (flat ``section.key -> value``), so that requested and stored settings compare alike."""
    return _flat(tomllib.loads(tomli_w.dumps(scenario_to_dict(scenario))))


def settings_diff(run_dir: Path, wanted: Mapping[str, Any]) -> list[str]:
    """What differs between the settings a run was made with (its ``config.toml``) and
    ``wanted`` (:func:`resolved_settings`), one ``key: there -> requested`` text per key.

    A key the run's ``config.toml`` lacks because the setting was added to the tool after
    the run counts as equal when its requested value is the setting's default (the run was
    made with what that default does). A key that moved (:data:`~icl_sumo.scenario.MOVED_KEYS`,
    e.g. ``estimation.recovery_fraction`` -> ``estimation.recovery.fraction``) is compared
    under its new name, so that the runs made before the move still count as done."""
    try:
        found = _flat(tomllib.loads((run_dir / "config.toml").read_text(encoding="utf-8")))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return ["config.toml missing or unreadable"]
    found = _moved_to_new_keys(found)
    defaults = _defaults()
    keys = sorted(set(found) | set(wanted))
    return [f"{k}: {found.get(k, '(unset)')!r} there, {wanted.get(k, '(unset)')!r} requested"
            for k in keys if found.get(k) != wanted.get(k)
            and not (k not in found and k in defaults and wanted.get(k) == defaults[k])]


def _moved_to_new_keys(flat: Mapping[str, Any]) -> dict[str, Any]:
    """``flat`` (``section.key -> value``) with each moved key under its new name (a new key
    that is there as well keeps its own value)."""
    out = {k: v for k, v in flat.items() if k not in MOVED_KEYS}
    for k, v in flat.items():
        if k in MOVED_KEYS:
            out.setdefault(MOVED_KEYS[k], v)
    return out


@functools.cache
def _defaults() -> dict[str, Any]:
    """Every setting's default, flat (``section.key -> value``), as a config.toml holds it."""
    return resolved_settings(Scenario())


def check_sweep_dir(out_dir: Path) -> None:
    """IclError unless ``out_dir`` can be a sweep folder: new (in a writable folder), empty,
    or one a sweep made; not a file, not a run folder, not some other non-empty folder."""
    out_dir = Path(out_dir)
    check_not_dangling(out_dir)
    if out_dir.exists():
        if not out_dir.is_dir():
            raise IclError(f"--out {out_dir} is a file, not a folder; give a new folder or a sweep folder")
        if (out_dir / "manifest.json").exists() or (out_dir / "config.toml").exists():
            raise IclError(f"--out {out_dir} is the folder of a single run (it holds manifest.json / config.toml); "
                           f"give a new folder or a sweep folder")
        names = [p.name for p in out_dir.iterdir()]
        if names and not (out_dir / SWEEP_MARKER).exists() and not all(_SWEEP_ENTRY.fullmatch(n) for n in names):
            other = next(n for n in names if not _SWEEP_ENTRY.fullmatch(n))
            raise IclError(f"--out {out_dir} is not a sweep folder (it holds {other!r} and no {SWEEP_MARKER}); "
                           f"give a new folder or a sweep folder")
        if not os.access(out_dir, os.W_OK | os.X_OK):
            raise IclError(f"--out {out_dir} is not writable (read-only); choose another --out")
        return
    anc = Path(os.path.abspath(out_dir))
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise IclError(f"--out {out_dir}: {anc} is a file, so no folder can be made there; choose another --out")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise IclError(f"--out {out_dir}: cannot create it, {anc} is not writable (read-only); choose another --out")


def sweep(
    scenario_path: str | Path,
    penetrations: Sequence[float],
    seeds: Sequence[int],
    out_dir: Path,
    *,
    grid: Mapping[str, Sequence[Any]] | None = None,
    overrides: Sequence[str] = (),
    workers: int = 2,
    scheduler: str | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print,
    allow_no_grid: bool = False,
    desc: str = "sweep",
    check_only: bool = False,
) -> pd.DataFrame | None:
    """Run the grid (the product of ``penetrations`` and every ``grid`` setting's values,
    times ``seeds``); returns (and writes) the sweep summary. ``allow_no_grid``: no
    settings at all is one cell, the scenario as it is, over the seeds (a study's arm).
    ``check_only``: every check (the grid, each point's scenario, the folder, complete runs
    made with other settings, the scheduler) and nothing written or run; returns None."""
    penetrations = list(penetrations or [])
    grid = {k: list(v) for k, v in (grid or {}).items()}
    if PENETRATION_KEY in grid and penetrations:
        raise ConfigError(f"the penetration rates are given twice (--penetration and --grid {PENETRATION_KEY}); "
                          f"give them once")
    bad = [p for p in penetrations if not 0.0 <= p <= 1.0]
    if bad:
        raise ConfigError(f"--penetration {bad[0]} is out of range: expected rates in [0, 1]")
    axes = ([(PENETRATION_KEY, [float(p) for p in penetrations])] if penetrations else []) + list(grid.items())
    if (not axes and not allow_no_grid) or not seeds:
        raise ConfigError("a sweep needs at least one penetration rate or --grid setting, and one seed")
    if int(workers) < 1:
        raise ConfigError(f"--workers {workers} is not allowed: expected 1 or more (1 runs the grid in this process)")
    overrides = tuple(overrides)
    points = grid_points(axes, seeds)
    # validate every grid point before anything is written or started (a bad seed fails here)
    wanted = {pt.name: resolved_settings(load_scenario(scenario_path, _point_overrides(overrides, pt)))
              for pt in points}
    out_dir = Path(out_dir)
    check_sweep_dir(out_dir)
    todo, differ, damaged = [], [], []
    for pt in points:
        run_dir = out_dir / pt.name
        problem = complete_problem(run_dir)
        if problem is None:
            diff = settings_diff(run_dir, wanted[pt.name])
            if diff:
                differ.append((pt, diff))
            continue
        if _said_complete(run_dir):  # complete, but its summary is lost or damaged: run again
            damaged.append(f"{pt.name}: {problem}")
        todo.append(pt)
    if differ:
        pt, diff = differ[0]
        more = f" and {len(diff) - 3} more" if len(diff) > 3 else ""
        raise ConfigError(
            f"{out_dir} holds {len(differ)} complete run(s) made with other settings than requested "
            f"({pt.name}: {'; '.join(diff[:3])}{more}); to start afresh choose another --out or remove {out_dir}"
        )
    if scheduler and todo:
        check_scheduler(scheduler)
    if check_only:
        return None
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise write_error(out_dir, exc) from exc
    with folder_lock(out_dir, "sweep"):
        return _sweep_locked(scenario_path, penetrations, seeds, out_dir, axes, points, todo, damaged, overrides,
                             workers, scheduler, progress, log, desc)


def _sweep_locked(scenario_path, penetrations, seeds, out_dir: Path, axes, points, todo, damaged, overrides,
                  workers, scheduler, progress, log, desc) -> pd.DataFrame:
    """The part of :func:`sweep` that writes, with the sweep folder locked: the marker,
    unfinished runs set aside, the runs, the tables. An interruption (Ctrl-C, SIGTERM)
    stops the workers, then closes every run they left ``running`` as ``interrupted``."""
    todo = [pt for pt in todo if not _is_complete(out_dir / pt.name)]  # completed meanwhile by a sweep now ended
    try:
        atomic_write_json(out_dir / SWEEP_MARKER, {"scenario": str(scenario_path), "overrides": list(overrides),
                                                   "penetrations": [float(p) for p in penetrations],
                                                   "grid": {k: v for k, v in axes}, "seeds": [int(s) for s in seeds]})
        for pt in todo:
            if (out_dir / pt.name).exists():
                _move_aside(out_dir / pt.name)
    except OSError as exc:
        raise write_error(out_dir, exc) from exc
    for line in damaged:
        log(f"note: {line}; it is set aside and run again")
    if len(todo) < len(points):
        log(f"{len(points) - len(todo)} of {len(points)} runs already complete; running {len(todo)}")

    from tqdm import tqdm

    bar = tqdm(total=len(todo), unit="run", desc=desc, disable=not progress)
    failures: list[str] = []
    try:
        if todo and (scheduler or workers > 1):
            _run_dask(scenario_path, overrides, todo, out_dir, workers, scheduler, bar, failures)
        else:
            for pt in todo:
                try:
                    _run_point(str(scenario_path), overrides, pt, str(out_dir / pt.name))
                except IclError as exc:
                    failures.append(f"{pt.name}: {exc}")
                bar.update(1)
    except KeyboardInterrupt as exc:  # the workers are stopped (_run_dask's finally): close what they left
        from .run import close_abandoned_run

        with HeldSignals():
            closed = [pt.name for pt in todo if close_abandoned_run(out_dir / pt.name, signal_name(exc),
                                                                     "the sweep was stopped")]
        if closed:
            log(f"interrupted: {len(closed)} run(s) stopped and marked interrupted ({', '.join(closed[:5])}"
                f"{', ...' if len(closed) > 5 else ''}); re-run the sweep to finish them")
        raise
    finally:
        bar.close()
    table = collect(out_dir, points)
    keys = [k for k, _ in axes]
    paired = collect_paired(out_dir, points) if keys == [PENETRATION_KEY] else None
    ci = seed_intervals(table, keys)
    try:
        atomic_write_csv(out_dir / "sweep_summary.csv", table)
        atomic_write_csv(out_dir / "sweep_stats.csv", ci)
        atomic_write_text(out_dir / "sweep_stats.md", stats_markdown(ci, keys))
        if paired is not None:
            atomic_write_csv(out_dir / "sweep_paired.csv", paired)
        if not table.empty:
            from ..report.plots import plot_grid, plot_sweep

            if paired is not None:
                plot_sweep(table, out_dir / "sweep_rmse.png", paired)
            if keys:  # a single cell (a study's arm) has no axis to draw against
                plot_grid(ci, keys, out_dir / "sweep_ci.png")
    except OSError as exc:
        raise write_error(out_dir, exc) from exc
    if failures:
        raise RunsFailed(f"{len(failures)} run(s) of the sweep failed, first: {failures[0]} (re-run the sweep to retry them)")
    return table


def grid_points(axes: Sequence[tuple[str, Sequence[Any]]], seeds: Sequence[int]) -> list[SweepPoint]:
    """The runs of a grid: the product of the ``(key, values)`` axes (no axes: one cell,
    the scenario as it is) times ``seeds``; ConfigError when two runs would share a folder."""
    cells = [tuple(zip([k for k, _ in axes], combo)) for combo in itertools.product(*(v for _, v in axes))]
    points = [SweepPoint(cell, int(s)) for cell in cells for s in seeds]
    names = [pt.name for pt in points]
    dup = next((n for n in names if names.count(n) > 1), None)
    if dup is not None:
        raise ConfigError(f"the grid lists {dup} twice (a repeated value or seed, or two values that name the same "
                          f"folder); give each once")
    return points


def connect(scheduler: str):
    """A dask client of the scheduler at ``scheduler``; IclError (one line) when the address
    is malformed or nothing answers there."""
    from dask.distributed import Client

    try:
        return Client(scheduler, timeout="10s")
    except (OSError, ValueError, TypeError) as exc:  # a bad address, or no scheduler answering
        why = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise IclError(f"--scheduler {scheduler}: cannot reach a dask scheduler there ({why[:160]}); give its "
                       f"address as tcp://HOST:PORT (dask-scheduler prints it) or leave --scheduler out to run here") \
            from None


def check_scheduler(scheduler: str) -> None:
    """IclError unless a dask scheduler answers at ``scheduler`` (checked before anything is written)."""
    connect(scheduler).close()


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """SIGINT ignored inside (main thread only), the handler from before restored after;
    a Ctrl-C that came meanwhile is lost, which only delays the interruption until the
    cluster has started."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _run_dask(scenario_path, overrides, todo, out_dir, workers, scheduler, bar, failures) -> None:
    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    threads = None  # a cluster's workers: each takes its share of its own host (worker_core_share)
    if scheduler:
        client = connect(scheduler)
    else:
        threads = max(1, (os.cpu_count() or 1) // max(int(workers), 1))
        # the worker processes start with Ctrl-C ignored (they inherit it): a Ctrl-C to the
        # terminal's process group reaches this process alone, which stops them in order
        # (closing the cluster) instead of each dying with a traceback of its own
        with _sigint_ignored():
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=":0", silence_logs=40)  # ":0": any free port (8787 may be taken)
        client = Client(cluster)
    try:
        futures = {
            client.submit(_run_point_quietly, str(scenario_path), overrides, pt, str(out_dir / pt.name), threads,
                          key=f"icl-{out_dir.name}-{pt.name}", pure=False): pt
            for pt in todo
        }
        for fut in as_completed(futures):
            pt = futures[fut]
            try:
                kind, text = fut.result()
                if kind == "error":
                    failures.append(f"{pt.name}: {text}")
            except IclError as exc:
                failures.append(f"{pt.name}: {exc}")
            except Exception as exc:  # a worker died or the run crashed: keep the others going
                failures.append(f"{pt.name}: {type(exc).__name__}: {exc}")
            bar.update(1)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def collect(out_dir: Path, points: Sequence[SweepPoint]) -> pd.DataFrame:
    """Overall summary rows of the complete runs of ``points``."""
    rows = []
    for pt in points:
        run_dir = Path(out_dir) / pt.name
        try:
            s = run_summary(run_dir)
        except DataError:  # not complete, or its summary unreadable: not a result
            continue
        s = s[s["vehicle_id"] == "ALL"].drop(columns=["vehicle_id"])
        s.insert(0, "seed", pt.seed)
        for k, v in reversed(pt.settings):
            s.insert(0, _column(k), v if not isinstance(v, (list, dict)) else json.dumps(v))
        manifest = read_json(run_dir / "manifest.json", "the run's manifest")
        s["peak_vehicles"] = manifest.get("peak_vehicles", np.nan)
        rows.append(s)
    if not rows:
        cols = [_column(k) for k, _ in (points[0].settings if points else ())]
        return pd.DataFrame(columns=[*cols, "seed", "mechanism", "rmse_m", "mean_m", "p95_m", "n"])
    return pd.concat(rows, ignore_index=True)


def collect_paired(out_dir: Path, points: Sequence[SweepPoint]) -> pd.DataFrame:
    """The same vehicles at every rate: per seed, the rows (vehicle, t_s) of the lowest
    complete penetration rate (the panel), looked up in every rate's run of that seed.

    Connected sets are nested and a vehicle's GNSS errors do not depend on the others
    (common random numbers), so the panel's raw errors are identical at every rate and
    the change of a mechanism's error along the rates is the effect of more connected
    neighbours on the same vehicles, free of the sampling noise of a growing vehicle set.
    Columns: penetration, seed, panel_penetration, mechanism, rmse_m, mean_m, p95_m, n.
    """
    cols = ["penetration", "seed", "panel_penetration", "mechanism", "rmse_m", "mean_m", "p95_m", "n"]
    rows = []
    for seed in sorted({pt.seed for pt in points}):
        done = sorted((pt for pt in points if pt.seed == seed and _is_complete(Path(out_dir) / pt.name)),
                      key=lambda pt: pt.penetration)
        if not done:
            continue
        panel = None
        for pt in done:
            csv = Path(out_dir) / pt.name / "vehicles.csv"
            err_cols = error_columns(read_header(csv, "the run's table"))
            t = read_table(csv, "the run's table", columns=("t_s", "vehicle_id", *err_cols),
                           numeric=("t_s", *err_cols), usecols=["t_s", "vehicle_id", *err_cols],
                           dtype={"vehicle_id": str})
            if panel is None:
                panel = t[["t_s", "vehicle_id"]]
            t = panel.merge(t, on=["t_s", "vehicle_id"], how="left")
            for col in err_cols:
                rows.append({"penetration": pt.penetration, "seed": seed, "panel_penetration": done[0].penetration,
                             "mechanism": col[: -len(ERR_SUFFIX)], **stats(t[col])})
    return pd.DataFrame(rows, columns=cols).round({"rmse_m": 4, "mean_m": 4, "p95_m": 4})
