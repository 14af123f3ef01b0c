"""Check the rush-hour demand: run SUMO (libsumo) on a network with the generated routes.

Prints vehicles on the network over time (peak count and its time), teleports, departed /
arrived, and SUMO wall time per simulated second; writes a PNG of vehicles over time.

Usage:
    python tools/demand_check.py [--network annarbor] [--seed 1] [--step-length 0.5]
        [--end 7200] [--png out/demand_check.png] [--set peak_veh_per_hour=7000 ...]
    python tools/demand_check.py --step-length 0.1 --end 2400   # speed at 0.1 s steps

Time mapping: SUMO 0 s = 07:00 local time. Map data (c) OpenStreetMap contributors, ODbL.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from icl_sumo.constants import OSM_ATTRIBUTION
from icl_sumo.network.build import ensure_network
from icl_sumo.traffic.demand import DemandConfig, ensure_routes


def _parse_sets(items: list[str]) -> dict:
    out = {}
    fields = {f.name: f for f in dataclasses.fields(DemandConfig)}
    for item in items:
        key, _, val = item.partition("=")
        if key not in fields:
            raise SystemExit(f"unknown demand key {key!r}; known: {', '.join(fields)}")
        out[key] = float(val)
    return out


def hhmm(t_s: float) -> str:
    m = int(round(t_s / 60.0)) + 7 * 60
    return f"{m // 60:02d}:{m % 60:02d}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--network", default="annarbor")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--step-length", type=float, default=0.5)
    ap.add_argument("--begin", type=float, default=0.0)
    ap.add_argument("--end", type=float, default=None, help="simulation end (s); default: demand end + 900")
    ap.add_argument("--time-to-teleport", type=float, default=300.0)
    ap.add_argument("--png", default="out/demand_check.png")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="DemandConfig overrides")
    ap.add_argument("--sample-s", type=float, default=10.0, help="record the vehicle count every N s")
    args = ap.parse_args(argv)

    import libsumo
    from tqdm import tqdm

    cfg = DemandConfig(**_parse_sets(args.set))
    net = ensure_network(args.network)
    t0 = time.perf_counter()
    routes = ensure_routes(net, cfg, args.seed)
    print(f"routes: {routes} ({time.perf_counter() - t0:.1f} s)")
    end_s = args.end if args.end is not None else cfg.end_s + 900.0
    cmd = [
        "sumo", "-n", str(net), "-r", str(routes),
        "--begin", str(args.begin), "--end", str(end_s),
        "--step-length", str(args.step_length), "--seed", str(args.seed),
        "--time-to-teleport", str(args.time_to_teleport),
        "--no-step-log", "true", "--no-warnings", "true", "--duration-log.disable", "true",
    ]
    libsumo.start(cmd)
    n_steps = int(round((end_s - args.begin) / args.step_length))
    every = max(1, int(round(args.sample_s / args.step_length)))
    t_rec, n_rec, wall_rec = [], [], []
    teleports = departed = arrived = 0
    wall0 = time.perf_counter()
    try:
        for k in tqdm(range(n_steps), unit="step", mininterval=2.0):
            libsumo.simulationStep()
            teleports += libsumo.simulation.getStartingTeleportNumber()
            departed += libsumo.simulation.getDepartedNumber()
            arrived += libsumo.simulation.getArrivedNumber()
            if k % every == 0:
                t_rec.append(libsumo.simulation.getTime())
                n_rec.append(libsumo.vehicle.getIDCount())
                wall_rec.append(time.perf_counter() - wall0)
            if libsumo.simulation.getMinExpectedNumber() == 0 and libsumo.simulation.getTime() > cfg.end_s:
                break
    finally:
        libsumo.close()
    wall = time.perf_counter() - wall0
    t = np.asarray(t_rec)
    n = np.asarray(n_rec)
    w = np.asarray(wall_rec)
    sim_s = float(t[-1] - args.begin) if len(t) else 0.0
    i_peak = int(np.argmax(n))
    first_1500 = t[np.argmax(n >= 1500)] if np.any(n >= 1500) else None
    print(f"network: {args.network}  step-length: {args.step_length} s  seed: {args.seed}")
    print(f"demand: peak {cfg.peak_veh_per_hour:.0f} veh/h {hhmm(cfg.ramp_end_s)}-{hhmm(cfg.peak_end_s)}, "
          f"base {cfg.base_veh_per_hour:.0f} veh/h at {hhmm(cfg.begin_s)} and {hhmm(cfg.end_s)}")
    print(f"peak vehicles on the network: {n[i_peak]} at t={t[i_peak]:.0f} s ({hhmm(t[i_peak])})")
    print(f"first time with >= 1500 vehicles: "
          f"{'never' if first_1500 is None else f'{first_1500:.0f} s ({hhmm(first_1500)})'}")
    for probe in (1800.0, 2100.0, 2700.0, 3600.0, 4500.0):
        if len(t) and t[0] <= probe <= t[-1]:
            print(f"  vehicles at {probe:.0f} s ({hhmm(probe)}): {n[np.argmin(np.abs(t - probe))]}")
    print(f"departed {departed}, arrived {arrived}, teleports {teleports} "
          f"({100.0 * teleports / max(departed, 1):.2f}% of departed)")
    print(f"wall time {wall:.1f} s for {sim_s:.0f} simulated s: {wall / max(sim_s, 1e-9) * 1000:.2f} ms per simulated s "
          f"({wall / max(n_steps, 1) * 1000:.2f} ms per step)")
    # speed near the peak (vehicle count dependent)
    if len(t) > 2:
        rate = np.gradient(w, t)  # wall s per sim s
        print(f"  near the peak: {rate[i_peak] * 1000:.1f} ms wall per simulated s with {n[i_peak]} vehicles")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(t / 60.0, n, lw=1.2)
    ax.axhline(1500, color="0.5", ls="--", lw=0.8)
    ax.set_xlabel("minutes after 07:00 (SUMO time / 60)")
    ax.set_ylabel("vehicles on the network")
    ax.set_title(f"{args.network}: rush-hour demand, seed {args.seed}, step {args.step_length} s")
    fig.text(0.99, 0.01, OSM_ATTRIBUTION, ha="right", va="bottom", fontsize=7, color="0.3")
    fig.tight_layout()
    out = Path(args.png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    print(f"plot: {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
