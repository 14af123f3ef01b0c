"""CMM error vs number of cooperating vehicles and road-direction diversity (synthetic).

What it measures: on the synthetic GNSS scenario of ``icl_sumo/experiment/synthetic.py``
(a real ``LaneMap`` of a netgenerate 4 x 4 grid of 200 m blocks placed at Ann Arbor,
satellites on straight lines at ~20,200 km, pseudo-ranges = range + clock + a constant
common bias per satellite + white noise, each vehicle's own EKF fix from ``ReceiverBank``),
``N`` vehicles driving along lanes cooperate in ONE centralized fast RBPF
(``MechanismRunner`` with mechanisms raw + centralized, a channel whose ``max_range_m`` is
large enough that all vehicles form one component; every other estimation setting is the package default, e.g.
200 particles and filter updates at 2 Hz). Two layouts:

- ``parallel``: every vehicle on an east-west lane (both travel directions allowed);
- ``crossing``: half the vehicles on east-west lanes, half on north-south lanes.

For N = 1 the layouts coincide (reported once, as ``single``). The same seed gives the
same satellites, common bias and noise to both layouts. The common bias is drawn per
satellite, ``N(0, bias_sigma^2)``, constant over the run.

Per (N, layout) over the seeds: RMSE of the raw fixes and of CMM (over every vehicle and
epoch, and over the last ``--tail`` seconds), and the CMM error split along and across
each vehicle's lane (projection on the lane direction), RMSE of each component. Theory:
parallel roads constrain only the across-road component (the along-road error stays at
its raw size), crossing roads constrain both, and more vehicles help.

Usage::

    python tools/study_diversity.py [--n 1,2,4,8] [--seeds 1,2,3,4,5] [--duration 30]
                                    [--rate 10] [--bias-sigma 4] [--est KEY=VALUE ...]
                                    [--out /tmp/study_diversity]

Deterministic for a given seed (seeded ``np.random.default_rng`` only, no global RNG).
"""

from __future__ import annotations

import argparse
import ast
import time
from pathlib import Path

import numpy as np
import pandas as pd

from icl_sumo.estimation.config import EstimationConfig
from icl_sumo.estimation.runner import MechanismRunner
from icl_sumo.experiment.synthetic import build_grid_net, estimator_input, lossless, make_scenario, receiver_fixes, road_lanes
from icl_sumo.network.lanes import LaneMap

N_SATS = 8


def _ints(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v.strip()]


def choose_lanes(lane_map: LaneMap, n: int, layout: str, rng: np.random.Generator) -> np.ndarray:
    """``n`` distinct lane indices: all east-west (parallel) or half/half (crossing)."""
    ew, ns = road_lanes(lane_map, "ew"), road_lanes(lane_map, "ns")
    if layout in ("parallel", "single"):
        return rng.choice(ew, size=n, replace=False)
    n_ew = (n + 1) // 2
    return np.r_[rng.choice(ew, size=n_ew, replace=False), rng.choice(ns, size=n - n_ew, replace=False)]


def run_case(lane_map: LaneMap, n: int, layout: str, seed: int, args) -> dict:
    """One synthetic run; error statistics of raw and centralized CMM."""
    n_epochs = int(round(args.duration * args.rate))
    dt = 1.0 / args.rate
    rng = np.random.default_rng([seed, 12345])  # same bias for both layouts of a seed
    bias = args.bias_sigma * rng.standard_normal(N_SATS)
    lanes = choose_lanes(lane_map, n, layout, np.random.default_rng([seed, n, 0 if layout == "crossing" else 1]))
    sc = make_scenario(lane_map, lanes, speeds_mps=np.full(n, args.speed), n_epochs=n_epochs, dt_s=dt,
                       bias_m=bias, noise_sigma_m=args.noise_sigma, n_sats=N_SATS, seed=seed)
    fixes = receiver_fixes(sc)
    cfg = EstimationConfig(**{"mechanisms": ("raw", "centralized"), **args.est})
    runner = MechanismRunner(cfg, lane_map, np.random.default_rng([seed, 777]), frame=sc.frame)
    channel = lossless(100_000.0)  # every vehicle hears every other: one component
    est = np.empty((n_epochs, n, 2))
    raw = np.empty((n_epochs, n, 2))
    ess = np.full(n_epochs, np.nan)
    for k, f in enumerate(fixes):
        st = runner.step(estimator_input(sc, f, k, channel, update=runner.will_update()))
        c = st.by_mechanism["centralized"]
        est[k, :, 0], est[k, :, 1] = c.x_m, c.y_m
        raw[k] = f.xy_m
        if st.updated:
            ess[k] = float(np.nanmean(c.ess))
    # lane direction of each vehicle (it drives along its lane's first segment)
    d = sc.truth_xy_m[-1] - sc.truth_xy_m[0]
    u = d / np.linalg.norm(d, axis=1, keepdims=True)  # [V, 2]
    perp = np.stack([-u[:, 1], u[:, 0]], axis=1)
    tail = sc.t_s >= sc.t_s[-1] - args.tail + 1e-9
    out = {"N": n, "layout": layout, "seed": seed}
    for name, xy in (("raw", raw), ("cmm", est)):
        e = xy - sc.truth_xy_m  # [T, V, 2]
        along = np.einsum("tvd,vd->tv", e, u)
        cross = np.einsum("tvd,vd->tv", e, perp)
        out[f"{name}_rmse_m"] = float(np.sqrt(np.mean(np.sum(e**2, axis=-1))))
        out[f"{name}_tail_rmse_m"] = float(np.sqrt(np.mean(np.sum(e[tail] ** 2, axis=-1))))
        out[f"{name}_along_rmse_m"] = float(np.sqrt(np.mean(along**2)))
        out[f"{name}_cross_rmse_m"] = float(np.sqrt(np.mean(cross**2)))
        out[f"{name}_tail_along_rmse_m"] = float(np.sqrt(np.mean(along[tail] ** 2)))
        out[f"{name}_tail_cross_rmse_m"] = float(np.sqrt(np.mean(cross[tail] ** 2)))
    out["min_ess"] = float(np.nanmin(ess))
    return out


def markdown(table: pd.DataFrame) -> str:
    lines = [
        "| N | layout | seeds | raw RMSE | raw along / cross | CMM RMSE | CMM along / cross | red % | "
        "CMM RMSE last | CMM along / cross last | red % last | CMM RMSE per seed |",
        "|" + "---|" * 12,
    ]
    for (n, layout), g in table.groupby(["N", "layout"], sort=False):
        m = g.mean(numeric_only=True)
        rms = lambda c: float(np.sqrt(np.mean(np.square(g[c]))))  # pooled over seeds
        red = 100.0 * (1.0 - rms("cmm_rmse_m") / rms("raw_rmse_m"))
        red_t = 100.0 * (1.0 - rms("cmm_tail_rmse_m") / rms("raw_tail_rmse_m"))
        per = " ".join(f"{v:.2f}" for v in g["cmm_rmse_m"])
        lines.append(
            f"| {n} | {layout} | {len(g)} | {rms('raw_rmse_m'):.2f} | {rms('raw_along_rmse_m'):.2f} / "
            f"{rms('raw_cross_rmse_m'):.2f} | {rms('cmm_rmse_m'):.2f} | {rms('cmm_along_rmse_m'):.2f} / "
            f"{rms('cmm_cross_rmse_m'):.2f} | {red:.0f} | {rms('cmm_tail_rmse_m'):.2f} | "
            f"{rms('cmm_tail_along_rmse_m'):.2f} / {rms('cmm_tail_cross_rmse_m'):.2f} | {red_t:.0f} | {per} |"
        )
        del m
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", default="1,2,4,8", help="numbers of cooperating vehicles")
    ap.add_argument("--seeds", default="1,2,3,4,5")
    ap.add_argument("--duration", type=float, default=30.0, help="seconds per run")
    ap.add_argument("--rate", type=float, default=10.0, help="GNSS epochs per second")
    ap.add_argument("--speed", type=float, default=5.0, help="vehicle speed [m/s] (the grid's lanes are ~186 m)")
    ap.add_argument("--bias-sigma", type=float, default=4.0, help="1-sigma of the constant common bias per satellite [m]")
    ap.add_argument("--noise-sigma", type=float, default=1.0, help="white pseudo-range noise [m]")
    ap.add_argument("--tail", type=float, default=10.0, help="the 'last' columns: the final this many seconds")
    ap.add_argument("--est", action="append", default=[], metavar="KEY=VALUE",
                    help="an EstimationConfig field for the CMM filter, e.g. --est n_particles=1000 "
                         "--est use_residual=False (Python literal; repeatable)")
    ap.add_argument("--out", type=Path, default=Path("/tmp/study_diversity"))
    args = ap.parse_args(argv)
    est = {}
    for text in args.est:
        key, sep, value = text.partition("=")
        if not sep or key.strip() not in EstimationConfig.__dataclass_fields__:
            ap.error(f"--est {text!r}: expected KEY=VALUE with KEY a field of EstimationConfig")
        est[key.strip()] = ast.literal_eval(value.strip())
    args.est = est
    if args.speed * args.duration > 170.0:
        ap.error(f"--speed x --duration = {args.speed * args.duration:g} m is longer than the grid's lanes "
                 "(~186 m, 170 m usable); lower --speed or --duration")
    args.out.mkdir(parents=True, exist_ok=True)
    lane_map = LaneMap.from_net(build_grid_net(args.out))
    plan = []
    for n in _ints(args.n):
        for layout in (("single",) if n == 1 else ("parallel", "crossing")):
            plan += [(n, layout, s) for s in _ints(args.seeds)]
    t0 = time.perf_counter()
    rows = []
    for i, (n, layout, seed) in enumerate(plan):
        t1 = time.perf_counter()
        r = run_case(lane_map, n, layout, seed, args)
        rows.append(r)
        print(f"run {i + 1}/{len(plan)}: N={n} {layout:<8} seed={seed}: raw {r['raw_rmse_m']:.2f} m, CMM "
              f"{r['cmm_rmse_m']:.2f} m (along {r['cmm_along_rmse_m']:.2f}, cross {r['cmm_cross_rmse_m']:.2f}), "
              f"min ESS {r['min_ess']:.0f}  [{time.perf_counter() - t1:.1f} s]", flush=True)
    table = pd.DataFrame(rows)
    table.to_csv(args.out / "study_diversity.csv", index=False)
    md = markdown(table)
    settings = (f"{args.duration:g} s at {args.rate:g} Hz, speed {args.speed:g} m/s, common bias N(0, {args.bias_sigma:g} m) "
                f"per satellite ({N_SATS} satellites), noise {args.noise_sigma:g} m, seeds {args.seeds}; RMSE pooled over "
                f"seeds; 'last' = final {args.tail:g} s; estimation overrides {args.est or 'none'}; {len(plan)} runs, wall {time.perf_counter() - t0:.0f} s")
    (args.out / "study_diversity.md").write_text(md + "\n\n" + settings + "\n")
    print()
    print(md)
    print()
    print(settings)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
