"""Benchmark LaneMap.nearest against sumolib on the Ann Arbor network.

Usage: python tools/bench_lanemap.py [--n 100000] [--n-sumolib 2000] [--seed 1]

Prints the LaneMap build time, the time of LaneMap.nearest for N random points (uniform in
the network bbox, and "near roads": random lane points + 5 m Gaussian noise, the particle
filter's case) and for a 20,000-point batch (a typical filter step), and the same queries
through sumolib (Net.getNeighboringLanes with a doubling radius + Lane.getClosestLanePosAndDist)
on a subset, scaled per point. sumolib uses an rtree index if the ``rtree`` package is
importable, else a brute-force scan over all lanes (much slower; the script says which and
uses fewer points). Also prints the max differences between the two on the subset.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from icl_sumo.network.lanes import LaneMap
from icl_sumo.settings import data_file


def annarbor_net(tmp: Path) -> tuple[Path, str]:
    try:
        from icl_sumo.network.build import ensure_network

        return ensure_network("annarbor"), "ensure_network('annarbor')"
    except Exception as exc:  # not there yet / not built: convert ourselves
        import sumo

        out = tmp / "annarbor.net.xml"
        subprocess.run(
            [os.path.join(sumo.SUMO_HOME, "bin", "netconvert"), "--osm-files",
             str(data_file("osm/annarbor_city.osm.xml")), "-o", str(out), "--no-warnings"],
            check=True, capture_output=True, env=dict(os.environ, SUMO_HOME=sumo.SUMO_HOME))
        return out, f"plain netconvert of annarbor_city.osm.xml ({type(exc).__name__}: {exc})"


def sumolib_nearest(net, x: float, y: float, vclass: str = "passenger"):
    """The per-point sumolib way: neighbouring lanes within r (doubling), then the closest."""
    r = 10.0
    while True:
        cands = [(lane, d) for lane, d in net.getNeighboringLanes(x, y, r, includeJunctions=False)
                 if lane.allows(vclass)]
        if cands:
            lane, d = min(cands, key=lambda c: c[1])
            pos, _ = lane.getClosestLanePosAndDist((x, y))
            return lane.getID(), d, pos
        r *= 2.0


def best_of(fn, repeat: int = 3) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--n-sumolib", type=int, default=None,
                    help="points timed through sumolib (default 2000 with rtree, 100 without)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    import sumolib

    try:
        import rtree  # noqa: F401

        have_rtree = True
    except ImportError:
        have_rtree = False
    n_ref = args.n_sumolib or (2000 if have_rtree else 100)
    rng = np.random.default_rng(args.seed)

    with tempfile.TemporaryDirectory() as tmp:
        path, how = annarbor_net(Path(tmp))
        print(f"network: {path} via {how}")
        t0 = time.perf_counter()
        net = sumolib.net.readNet(str(path), withInternal=True)
        t_read = time.perf_counter() - t0
    t0 = time.perf_counter()
    lm = LaneMap.from_net(net)
    t_build = time.perf_counter() - t0
    print(f"sumolib readNet {t_read:.2f} s; LaneMap.from_net(Net) {t_build:.2f} s: {lm}")

    x0, y0, x1, y1 = net.getBoundary()
    n = args.n
    bbox = np.column_stack((rng.uniform(x0, x1, n), rng.uniform(y0, y1, n)))
    s = rng.integers(0, len(lm.seg_lane), n)
    u = rng.uniform(size=n)
    near = lm.seg_a_m[s] + u[:, None] * (lm.seg_b_m[s] - lm.seg_a_m[s]) + rng.normal(0, 5.0, (n, 2))
    cases = {"bbox uniform": bbox, "near roads (lane pt + 5 m noise)": near}

    # warm up sumolib's lane index (rtree build) outside the timing
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sumolib_nearest(net, *near[0])

    print(f"\nLaneMap.nearest (best of 3, workers=1); sumolib on {n_ref} points "
          f"({'rtree index' if have_rtree else 'NO rtree: brute-force scan of all lanes'}), "
          f"scaled per point")
    for name, pts in cases.items():
        t_lm = best_of(lambda: lm.nearest(pts[:, 0], pts[:, 1]))
        b = pts[:20_000]
        t_lm20 = best_of(lambda: lm.nearest(b[:, 0], b[:, 1]))
        t_lm_md = best_of(lambda: lm.nearest(pts[:, 0], pts[:, 1], max_dist_m=20.0))
        sub = pts[:n_ref]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t0 = time.perf_counter()
            ref = [sumolib_nearest(net, px, py) for px, py in sub]
            t_ref = (time.perf_counter() - t0) / n_ref
        q = lm.nearest(sub[:, 0], sub[:, 1])
        d_ref = np.array([r[1] for r in ref])
        same = lm.lane_ids[q.lane] == np.array([r[0] for r in ref])
        pos_ref = np.array([r[2] for r in ref])
        per_pt_lm = t_lm / n
        print(f"  {name}:")
        print(f"    LaneMap  {n} pts: {t_lm * 1e3:8.1f} ms  ({per_pt_lm * 1e6:.2f} us/pt);"
              f"  20000 pts: {t_lm20 * 1e3:.1f} ms;  {n} pts with max_dist_m=20: {t_lm_md * 1e3:.1f} ms")
        print(f"    sumolib  {t_ref * 1e3:.3f} ms/pt -> {t_ref * n:.1f} s per {n} pts;"
              f"  ratio sumolib/LaneMap = {t_ref / per_pt_lm:,.0f}x")
        print(f"    agreement on {n_ref} pts: max |d diff| = {np.max(np.abs(q.distance_m - d_ref)):.2e} m, "
              f"same lane {same.mean() * 100:.2f}% (rest are ties), max |along diff| same lane = "
              f"{np.max(np.abs(q.along_m - pos_ref)[same]):.2e} m")


if __name__ == "__main__":
    main()
