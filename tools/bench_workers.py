"""Benchmark of a sweep's throughput against its workers (issue 26, item 5).

The same sweep (one scenario, its seeds, a short measured period) runs once per worker
count, each into a fresh folder: ``--workers 1`` runs the points one after another in this
process (numba's kernels then take every core), ``--workers N`` on a dask ``LocalCluster``
of ``N`` single-threaded worker processes (the cores shared out among them, as
``icl_sumo sweep`` / ``study`` do). ``--scheduler-too`` also runs it through a scheduler
address, the way a user points a study at a cluster beyond this machine
(``python -m icl_sumo study NAME --scheduler tcp://HOST:8786``): here a ``LocalCluster``
started by this script stands in for the remote one, its address handed to the sweep as
any other scheduler's would be. Prints, per case, the runs, the wall time, runs per minute
and the speed-up against one worker; one unmeasured run first compiles the kernels and
fills the network cache.

    python tools/bench_workers.py [--scenario scenarios/crossroad4] [--seeds 1-4]
        [--duration 20] [--workers 1,2] [--scheduler-too] [--set section.key=value ...]

Run it on an otherwise idle machine: it measures wall time.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import consistency  # noqa: E402  (seed_list: one copy)

from icl_sumo.experiment.sweep import sweep  # noqa: E402


def timed_sweep(scenario: Path, seeds: list[int], out: Path, overrides: list[str], *, workers: int = 1,
                scheduler: str | None = None) -> float:
    """Wall seconds of one sweep of ``seeds`` into the new folder ``out``."""
    t0 = time.perf_counter()
    sweep(scenario, [], seeds, out, overrides=overrides, workers=workers, scheduler=scheduler, progress=False,
          log=lambda _m: None, allow_no_grid=True)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", type=Path, default=ROOT / "scenarios" / "crossroad4")
    ap.add_argument("--seeds", default="1-4")
    ap.add_argument("--duration", type=float, default=20.0, help="measured seconds of each run")
    ap.add_argument("--workers", default="1,2", help="worker counts, comma-separated")
    ap.add_argument("--scheduler-too", action="store_true", help="also through a scheduler address (a local cluster)")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=VALUE")
    a = ap.parse_args(argv)
    seeds = consistency.seed_list(a.seeds)
    counts = [int(w) for w in a.workers.split(",")]
    overrides = [f"sumo.duration_s={a.duration!r}", "output.figures=false", *a.sets]
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_workers_") as tmp:
        tmp = Path(tmp)
        timed_sweep(a.scenario, seeds[:1], tmp / "warm", ["sumo.duration_s=2.0", "output.figures=false", *a.sets])
        for w in counts:
            rows.append((f"--workers {w}", w, timed_sweep(a.scenario, seeds, tmp / f"w{w}", overrides, workers=w)))
        if a.scheduler_too:
            from dask.distributed import LocalCluster

            n = max(counts)
            with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                              silence_logs=40) as cluster:
                rows.append((f"--scheduler {cluster.scheduler_address}", n,
                             timed_sweep(a.scenario, seeds, tmp / "sched", overrides, scheduler=cluster.scheduler_address)))
    base = next((s for _c, w, s in rows if w == 1), rows[0][2])
    print(f"{a.scenario.name}: {len(seeds)} runs of {a.duration:g} s each")
    print("| how | workers | wall s | runs per minute | speed-up against 1 worker |")
    print("|---|---|---|---|---|")
    for how, w, s in rows:
        print(f"| `{how}` | {w} | {s:.1f} | {60 * len(seeds) / s:.2f} | {base / s:.2f}x |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
