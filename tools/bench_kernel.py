"""Benchmark of the road measurement's per-point cost on real inputs (prints figures; run by hand).

Two steps:

1. ``--make-capture FILE``: run a scenario in this process (``--scenario``, ``--penetration``,
   ``--duration``, ``--seed``) and save the arguments of the road measurement of one bank
   update (the last one of the run, of the mechanism with the most points: at 1.0 that
   is decentralized or icl) with its lane map, as a pickle. The capture is real: the
   particle clouds, covariances, groups and directions of a running bank.
2. ``--capture FILE``: time :func:`icl_sumo.estimation.mapmatch.road_measurement` on it,
   compiled, float64 and float32 (``estimation.compute.road_float32``; a checkout without
   it: float64 only), on 1 and on 2 threads (``--threads``), median of ``--repeat`` calls,
   as ns per point; the lane query alone (``LaneMap.grouped_candidates`` + the compiled scoring, no
   terms) for the split; and each kernel's largest difference from the numpy reference
   (``compiled=False``) on a subset of ``--check`` rows (the reference is slow).

Usage::

    python tools/bench_kernel.py --make-capture runs/cap_1.0.pkl [--scenario scenarios/rush_hour]
        [--penetration 1.0] [--duration 4] [--seed 1]
    python tools/bench_kernel.py --capture runs/cap_1.0.pkl [--threads 1,2] [--repeat 5] [--check 400]
"""

from __future__ import annotations

import argparse
import pickle
import time
from pathlib import Path

import numba
import numpy as np


def make_capture(path: Path, scenario: str, penetration: float, duration_s: float, seed: int) -> None:
    import icl_sumo.estimation.rbpf.road as road
    from icl_sumo.api import run

    got: dict = {}
    inner = road.road_measurement

    def spy(lane_map, x, y, cov, **kw):
        if x.size >= got.get("n", 0):  # the largest call of the run (the last of that size)
            got.update(n=x.size, lane_map=lane_map, x=np.array(x), y=np.array(y), cov=np.array(cov), kw=dict(kw))
        return inner(lane_map, x, y, cov, **kw)

    road.road_measurement = spy
    try:
        run(scenario, Path(path).with_suffix(".run"), duration_s=duration_s, seed=seed, penetration=penetration,
            progress=False, log=None)
    finally:
        road.road_measurement = inner
    with open(path, "wb") as fh:
        pickle.dump(got, fh, protocol=pickle.HIGHEST_PROTOCOL)
    print(f"captured {got['n']:,} points ({got['x'].shape[0]:,} rows x {got['x'].shape[1]} particles) to {path}")


def _median_time(fn, repeat: int) -> float:
    fn()  # compiled and warm
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _subset(cap: dict, rows: int) -> dict:
    """The first ``rows`` vehicles' rows of the capture (whole groups, so the lane plan is the same kind)."""
    kw = dict(cap["kw"])
    grp = np.asarray(kw["group"]).reshape(-1)
    keep_v = np.unique(grp)[: max(rows // 30, 1)]
    sel = np.flatnonzero(np.isin(grp, keep_v))[:rows]
    out = dict(cap, x=cap["x"][sel], y=cap["y"][sel], cov=cap["cov"][sel])
    for k in ("group", "vel_mps", "heading_deg"):
        if kw.get(k) is not None:
            kw[k] = np.asarray(kw[k])[sel]
    kw["row_order"] = np.argsort(grp[sel], kind="stable")
    out["kw"] = kw
    return out


def bench(path: Path, threads: list[int], repeat: int, check: int) -> None:
    from icl_sumo.estimation.mapmatch import road_measurement

    with open(path, "rb") as fh:
        cap = pickle.load(fh)
    lm, x, y, cov, kw = cap["lane_map"], cap["x"], cap["y"], cap["cov"], cap["kw"]
    n = x.size
    lateral = kw.get("lateral_model", "uniform")
    print(f"capture {path}: {n:,} points ({x.shape[0]:,} rows x {x.shape[1]}), lateral model {lateral}, "
          f"numba {numba.__version__}, {numba.config.NUMBA_NUM_THREADS} threads available")

    import inspect

    has32 = "float32" in inspect.signature(road_measurement).parameters  # (older checkouts: float64 only)
    variants = {"float64": dict(kw, float32=False) if has32 else kw}
    if has32:
        variants["float32"] = dict(kw, float32=True)

    def query():
        heading = None if kw.get("heading_deg") is None else np.asarray(kw["heading_deg"]).reshape(-1)
        return lm.grouped_candidates(x, y, np.asarray(kw["group"]).reshape(-1), max_dist_m=kw.get("max_dist_m"),
                                     heading_deg=heading, heading_tol_deg=kw.get("heading_tol_deg", 90.0),
                                     order=kw["row_order"], inner=x.shape[1])

    for t in threads:
        numba.set_num_threads(t)
        tq = _median_time(query, repeat)
        for name, vkw in variants.items():
            tm = _median_time(lambda: road_measurement(lm, x, y, cov, **vkw), repeat)
            print(f"  {t} thread{'s' if t > 1 else ''}, {name}: road measurement {tm * 1e3:.0f} ms = "
                  f"{tm / n * 1e9:.1f} ns per point")
        print(f"  {t} thread{'s' if t > 1 else ''}: the lane plan alone (candidates per group) {tq * 1e3:.0f} ms = "
              f"{tq / n * 1e9:.1f} ns per point")
    numba.set_num_threads(max(threads))
    sub = _subset(cap, check)
    ref = road_measurement(sub["lane_map"], sub["x"], sub["y"], sub["cov"], **{**sub["kw"], "compiled": False})
    for name in variants:
        vkw = dict(sub["kw"], float32=name == "float32") if has32 else sub["kw"]
        new = road_measurement(sub["lane_map"], sub["x"], sub["y"], sub["cov"], **vkw)
        same_lane = float(np.mean(ref.lane == new.lane))
        dl = np.nanmax(np.abs(ref.log_lik - new.log_lik))
        ds = np.nanmax(np.abs(ref.shift_m - new.shift_m))
        print(f"  {name} against the numpy reference ({sub['x'].size:,} points): same lane {same_lane:.6f}, "
              f"largest |d log-likelihood| {dl:.2e}, largest |d shift| {ds:.2e} m")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--make-capture", type=Path)
    ap.add_argument("--capture", type=Path)
    ap.add_argument("--scenario", default="scenarios/rush_hour")
    ap.add_argument("--penetration", type=float, default=1.0)
    ap.add_argument("--duration", type=float, default=4.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--check", type=int, default=400)
    args = ap.parse_args()
    if args.make_capture:
        make_capture(args.make_capture, args.scenario, args.penetration, args.duration, args.seed)
    if args.capture:
        bench(args.capture, [int(t) for t in args.threads.split(",")], args.repeat, args.check)
    if not (args.make_capture or args.capture):
        raise SystemExit("bench_kernel: nothing to do; fix: pass --make-capture FILE and/or --capture FILE")


if __name__ == "__main__":
    main()
