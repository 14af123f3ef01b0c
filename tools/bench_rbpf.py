"""Benchmark of the cooperative map-matching RBPFs (prints figures; run by hand).

1. Exact (EKF per particle and vehicle) vs fast (steady-state projection) on the same
   synthetic input: time per step and the ratio, and how close their estimates are.
2. The fast filter under decentralized loads, one bank step: the rush-hour-like load
   (F filters x M members x P particles, default 150 x 31 x 200) and a realistic 10%
   penetration load (F filters of 1..4 members). Each with the compiled road measurement
   (the default) and with its numpy reference (``estimation.compute.compiled_kernels = false``)
   on copies of the same bank, their ratio, and how far their weights differ (rounding
   only); and the lane-map queries alone (plain ``nearest`` against ``nearest_grouped``).

Usage::

    python tools/bench_rbpf.py [--particles 200] [--vehicles 10] [--steps 40]
                               [--filters 150] [--members 30] [--repeat 5] [--skip-exact]

Synthetic input: ``icl_sumo/experiment/synthetic.py`` (a netgenerate grid, satellites on
straight lines at ~20,200 km, pseudo-ranges = range + clock + common bias + noise, fixes
from each vehicle's own EKF).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from icl_sumo.estimation.config import EstimationConfig
from icl_sumo.comms.channel import DsrcChannel
from icl_sumo.comms.config import DsrcConfig
from icl_sumo.estimation.groups import host_pairs
from icl_sumo.estimation.rbpf import FastRbpfBank, fix_input_from_receiver
from icl_sumo.estimation.rbpf_exact import ExactRbpf
from icl_sumo.experiment.synthetic import build_grid_net, make_scenario, receiver_fixes, road_lanes
from icl_sumo.network.lanes import LaneMap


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


def _time_bank(bank, host, member, fi, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        bank.step(0.1, host, member, fi)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def bench_decentralized(lane_map, label: str, n_particles: int, n_filters: int, max_members: int, repeat: int,
                        ragged: bool) -> None:
    """F filters, each over its host + its nearest others (all ``max_members``, or 0..max_members)."""
    import copy

    rng = np.random.default_rng(0)
    # vehicles on lanes of the grid with real EKF fixes (G, covariance, residual terms)
    ew, ns = road_lanes(lane_map, "ew"), road_lanes(lane_map, "ns")
    lanes = rng.choice(np.r_[ew, ns], size=n_filters)
    sc = make_scenario(lane_map, lanes, n_epochs=20, seed=5, shift_xy_m=(3.0, -2.0))
    fixes = receiver_fixes(sc)
    fi = fix_input_from_receiver(fixes[-1], sc.prn, pr_m=sc.pr_m[-1], sat_ecef_m=sc.sat_ecef_m[-1], frame=sc.frame, sigma_m=sc.sigma_m)
    # neighbourhoods: the nearest others (range large enough to fill them)
    xy = np.asarray(fi.xy_m)
    delivery = DsrcChannel(DsrcConfig(loss=False, max_range_m=1e5, max_neighbours=max_members)).deliver(
        0.0, [f"v{i}" for i in range(len(xy))], xy)
    links = delivery.links(xy, max_members)
    host, member, _own = host_pairs(np.arange(len(fi.xy_m)), links)
    if ragged:  # host + 0..max_members of its nearest others
        keep_n = rng.integers(0, max_members + 1, n_filters)
        rank = np.arange(len(host)) - np.searchsorted(host, host)
        sel = rank <= keep_n[host]
        host, member = host[sel], member[sel]
    cfg = EstimationConfig(n_particles=n_particles)
    bank = FastRbpfBank(cfg, lane_map, np.random.default_rng(2))
    bank.set_satellites(fi.prn)
    bank.set_filters(list(range(n_filters)))
    for _ in range(5):  # warm-up (the first update conditions the fresh filters)
        bank.step(0.1, host, member, fi)
    old = copy.deepcopy(bank)
    old.config = dataclasses.replace(cfg, compute=dataclasses.replace(cfg.compute, compiled_kernels=False))  # the numpy reference
    t_new = _time_bank(bank, host, member, fi, repeat)
    t_old = _time_bank(old, host, member, fi, repeat)
    same = float(np.max(np.abs(np.exp(bank.log_w) - np.exp(old.log_w))))
    xy = np.asarray(fi.xy_m)[member][:, None, :] - np.einsum("kds,kps->kpd", fi.bias_to_xy[member], bank.bias_m[host])
    grp = member[:, None]
    tq_old, tq_new = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        lane_map.nearest(xy[..., 0], xy[..., 1], max_dist_m=cfg.road.match_max_dist_m)
        t1 = time.perf_counter()
        lane_map.nearest_grouped(xy[..., 0], xy[..., 1], grp, max_dist_m=cfg.road.match_max_dist_m)
        tq_old.append(t1 - t0)
        tq_new.append(time.perf_counter() - t1)
    k = len(host)
    tqo, tqn = np.median(tq_old), np.median(tq_new)
    print(f"[2] {label}: {n_filters} filters x {k / n_filters:.1f} members (mean) x P={n_particles} "
          f"= {k * n_particles:,} corrected positions per step, S={len(sc.prn)}")
    print(f"    bank step: numpy {t_old * 1e3:.0f} ms -> compiled {t_new * 1e3:.0f} ms, ratio {t_old / t_new:.1f}x "
          f"(largest weight difference after {repeat} steps: {same:.1e}); {t_new * 10:.2f} s of CPU per simulated "
          f"second at 10 Hz")
    print(f"    lane-map query alone: nearest {tqo * 1e3:.0f} ms -> nearest_grouped {tqn * 1e3:.0f} ms, "
          f"ratio {tqo / tqn:.1f}x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=int, default=200)
    ap.add_argument("--vehicles", type=int, default=10)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--filters", type=int, default=150)
    ap.add_argument("--members", type=int, default=30)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--skip-exact", action="store_true", help="skip [1] (exact vs fast)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        lane_map = LaneMap.from_net(build_grid_net(Path(tmp)))
    if not args.skip_exact:
        bench_exact_vs_fast(lane_map, args.particles, args.vehicles, args.steps)
    bench_decentralized(lane_map, "rush hour, decentralized", args.particles, args.filters, args.members, args.repeat,
                        ragged=False)
    bench_decentralized(lane_map, "10% penetration, decentralized", args.particles, args.filters, 3, args.repeat,
                        ragged=True)


if __name__ == "__main__":
    main()
