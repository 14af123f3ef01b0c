"""Benchmark of the cooperative map-matching RBPFs (prints figures; run by hand).

1. Exact (EKF per particle and vehicle) vs fast (steady-state projection) on the same
   synthetic input: time per step and the ratio, and how close their estimates are.
2. The fast filter under a rush-hour-like decentralized load: F filters x M members x P
   particles per step in one bank (default 150 x 31 x 200), with the time spent in the
   lane-map query shown separately.

Usage::

    python tools/bench_rbpf.py [--particles 200] [--vehicles 10] [--steps 40]
                               [--filters 150] [--members 30] [--repeat 5]

Synthetic input: the netgenerate grid and GNSS generator of tests/test_estimation_synth.py
(satellites on straight lines at ~20,200 km, pseudo-ranges = range + clock + common bias
+ noise, fixes from each vehicle's own EKF).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from icl_sumo.estimation.config import EstimationConfig  # noqa: E402
from icl_sumo.estimation.groups import decentralized_groups  # noqa: E402
from icl_sumo.estimation.rbpf import FastRbpfBank, FixInput, fix_input_from_receiver  # noqa: E402
from icl_sumo.estimation.rbpf_exact import ExactRbpf  # noqa: E402
from icl_sumo.network.lanes import LaneMap  # noqa: E402
from test_estimation_synth import build_grid_net, make_scenario, receiver_fixes, road_lanes  # noqa: E402


def bench_exact_vs_fast(lane_map, n_particles: int, n_vehicles: int, n_steps: int) -> None:
    ew, ns = road_lanes(lane_map, "ew"), road_lanes(lane_map, "ns")
    lanes = np.r_[ew[: (n_vehicles + 1) // 2], ns[: n_vehicles // 2]]
    sc = make_scenario(lane_map, lanes, n_epochs=n_steps, seed=4, shift_xy_m=(3.0, -2.0))
    fixes = receiver_fixes(sc)
    fis = [fix_input_from_receiver(f, sc.prn, pr_m=sc.pr_m[k], sat_ecef_m=sc.sat_ecef_m[k], frame=sc.frame, sigma_m=sc.sigma_m)
           for k, f in enumerate(fixes)]
    cfg = EstimationConfig(n_particles=n_particles)
    v = len(sc.ids)
    pf, pv = np.zeros(v, int), np.arange(v)

    bank = FastRbpfBank(cfg, lane_map, np.random.default_rng(1))
    fast_xy, t_fast = [], []
    for k, fi in enumerate(fis):
        t0 = time.perf_counter()
        bank.set_satellites(fi.prn)
        if bank.n_filters == 0:
            bank.set_filters(["all"])
        st = bank.step(0.1 if k else 0.0, pf, pv, fi)
        fast_xy.append(bank.corrected_positions(st.bias_m, pf, pv, fi))
        t_fast.append(time.perf_counter() - t0)

    ex = ExactRbpf(cfg, lane_map, sc.frame, np.random.default_rng(1))
    exact_xy, t_exact = [], []
    for k in range(n_steps):
        t0 = time.perf_counter()
        exact_xy.append(ex.step(sc.t_s[k], sc.ids, sc.prn, sc.pr_m[k], sc.sat_ecef_m[k], sc.sigma_m).xy_m)
        t_exact.append(time.perf_counter() - t0)
    fast_xy, exact_xy = np.array(fast_xy), np.array(exact_xy)
    tf, te = np.median(t_fast[1:]), np.median(t_exact[1:])
    diff = np.linalg.norm(fast_xy - exact_xy, axis=-1)
    err = lambda xy: np.linalg.norm(xy - sc.truth_xy_m, axis=-1)[n_steps // 2:].mean()  # noqa: E731
    raw = np.mean([np.linalg.norm(f.xy_m - sc.truth_xy_m[k], axis=1).mean() for k, f in enumerate(fixes)][n_steps // 2:])
    print(f"[1] one filter, P={n_particles}, V={v}, S={len(sc.prn)}, {n_steps} steps at 10 Hz")
    print(f"    time per step: exact {te * 1e3:.2f} ms, fast {tf * 1e3:.2f} ms, ratio {te / tf:.1f}x")
    print(f"    |fast - exact| position: median {np.median(diff[10:]):.3f} m, max {diff[10:].max():.3f} m (after 1 s)")
    print(f"    error vs truth (second half): raw {raw:.2f} m, fast {err(fast_xy):.2f} m, exact {err(exact_xy):.2f} m")


def bench_rush_hour(lane_map, n_particles: int, n_filters: int, n_members: int, repeat: int) -> None:
    """F filters, each over its host + (n_members) nearest others, one bank step."""
    rng = np.random.default_rng(0)
    # vehicles on lanes of the grid with realistic fixes: take real EKF fixes of a
    # scenario for the geometry (G, covariance, residual terms) and tile them
    ew, ns = road_lanes(lane_map, "ew"), road_lanes(lane_map, "ns")
    lanes = rng.choice(np.r_[ew, ns], size=n_filters)
    sc = make_scenario(lane_map, lanes, n_epochs=20, seed=5, shift_xy_m=(3.0, -2.0))
    fixes = receiver_fixes(sc)
    fi = fix_input_from_receiver(fixes[-1], sc.prn, pr_m=sc.pr_m[-1], sat_ecef_m=sc.sat_ecef_m[-1], frame=sc.frame, sigma_m=sc.sigma_m)
    # neighbourhoods: the nearest n_members others (range large enough to fill them)
    host, member = decentralized_groups(fi.xy_m, 1e6, n_members)
    cfg = EstimationConfig(n_particles=n_particles)
    bank = FastRbpfBank(cfg, lane_map, np.random.default_rng(2))
    bank.set_satellites(fi.prn)
    bank.set_filters(list(range(n_filters)))
    bank.step(0.0, host, member, fi)  # warm-up (first update conditions the fresh filters)
    times, t_lane = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        bank.step(0.1, host, member, fi)
        times.append(time.perf_counter() - t0)
        xy = np.asarray(fi.xy_m)[member][:, None, :] - np.einsum("kds,kps->kpd", fi.bias_to_xy[member], bank.bias_m[host])
        t1 = time.perf_counter()
        lane_map.nearest(xy[..., 0], xy[..., 1], max_dist_m=cfg.match_max_dist_m)
        t_lane.append(time.perf_counter() - t1)
    k = len(host)
    t, tl = np.median(times), np.median(t_lane)
    print(f"[2] rush hour, decentralized: {n_filters} filters x {k / n_filters:.0f} members x P={n_particles} "
          f"= {k * n_particles:,} corrected positions per step, S={len(sc.prn)}")
    print(f"    fast bank step: {t * 1e3:.0f} ms (of which lane-map query {tl * 1e3:.0f} ms); "
          f"{t * 10:.1f} s of CPU per simulated second at 10 Hz")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=int, default=200)
    ap.add_argument("--vehicles", type=int, default=10)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--filters", type=int, default=150)
    ap.add_argument("--members", type=int, default=30)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        lane_map = LaneMap.from_net(build_grid_net(Path(tmp)))
    bench_exact_vs_fast(lane_map, args.particles, args.vehicles, args.steps)
    bench_rush_hour(lane_map, args.particles, args.filters, args.members, args.repeat)


if __name__ == "__main__":
    main()
