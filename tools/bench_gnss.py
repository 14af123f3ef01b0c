"""Benchmark: pseudo-ranges and receiver fixes (WLS and EKF) for many vehicles per epoch.

    python tools/bench_gnss.py [--vehicles 2000] [--epochs 50]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=2000)
    ap.add_argument("--epochs", type=int, default=50)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()

    from icl_sumo.gnss.config import GnssConfig
    from icl_sumo.gnss.config import ReceiverConfig
    from icl_sumo.gnss.receiver import ReceiverBank
    from icl_sumo.gnss.solution import wls_fix
    from icl_sumo.gnss.simulator import GnssSimulator
    from icl_sumo.network.geo import GeoFrame

    frame = GeoFrame.ann_arbor()
    sim = GnssSimulator(GnssConfig(), frame, np.random.SeedSequence(args.seed))
    rng = np.random.default_rng(args.seed)
    v = args.vehicles
    ids = [f"veh{i}" for i in range(v)]
    xy0 = sim.ref_xy_m + rng.uniform(-4000, 4000, (v, 2))
    vel = rng.normal(0, 8, (v, 2))
    bank_e = ReceiverBank(frame, ReceiverConfig(kind="ekf"))
    t_pr = t_wls = t_ekf = 0.0
    err_w, err_e = [], []
    for k in range(args.epochs + 1):
        t = 0.1 * k
        xy = xy0 + vel * t
        a = time.perf_counter()
        ep = sim.epoch(t, ids, xy[:, 0], xy[:, 1])
        b = time.perf_counter()
        fw = wls_fix(ep.observed.pr_m, ep.observed.sat_ecef_m, frame, sigma_m=ep.observed.sigma_m, valid=ep.observed.valid, x0_xy_m=xy + 20.0)
        c = time.perf_counter()
        fe = bank_e.step(t, ids, ep.observed.pr_m, ep.observed.sat_ecef_m, ep.observed.valid, ep.observed.sigma_m)
        d = time.perf_counter()
        if k > 0:  # first epoch includes the EKF initialisation
            t_pr, t_wls, t_ekf = t_pr + b - a, t_wls + c - b, t_ekf + d - c
        err_w.append(np.linalg.norm(fw.xy_m - xy, axis=1))
        err_e.append(np.linalg.norm(fe.xy_m - xy, axis=1))
    n = args.epochs
    print(f"{v} vehicles, {ep.observed.prn.size} satellites, {n} epochs")
    print(f"pseudo-ranges (GnssSimulator.epoch): {1e3 * t_pr / n:7.1f} ms/epoch")
    print(f"WLS fix (warm start):                {1e3 * t_wls / n:7.1f} ms/epoch")
    print(f"EKF ReceiverBank.step:               {1e3 * t_ekf / n:7.1f} ms/epoch")
    print(f"horizontal error RMS: WLS {np.sqrt(np.mean(np.square(err_w))):.2f} m, EKF {np.sqrt(np.mean(np.square(err_e))):.2f} m")


if __name__ == "__main__":
    main()
