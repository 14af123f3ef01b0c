"""Four cars standing on crossing roads (the lock-in case of issue 9).

Synthetic grid at Ann Arbor (netgenerate), 8 satellites, common errors N(0, 4 m) per
satellite, 1 m receiver noise, 120 s at 10 Hz, centralized filter with this checkout's
defaults (plus ``key=value`` overrides of ``[estimation]``). Prints per seed, over the last
10 s: the raw error, the error, the per-axis posterior sd ``sqrt(trace / 2)``, the mean
NEES and the share of cars inside their 95 % ellipse. A filter that reports no covariance
(older code) is given its particles' spread of ``G_i c`` plus the receiver's covariance.

    python tools/study_lockin.py --seeds 1,2,3,4,5 [n_particles=1000 ...]
"""

from __future__ import annotations

import argparse
import ast
import tempfile
from pathlib import Path

import numpy as np

from icl_sumo.estimation.config import EstimationConfig
from icl_sumo.estimation.runner import MechanismRunner
from icl_sumo.network.lanes import LaneMap
from icl_sumo.report.summary import NEES_95
from icl_sumo.experiment.synthetic import build_grid_net, estimator_input, lossless, receiver_fixes, standing_crossroad


def _cov(run, est, fix) -> np.ndarray:
    cov = getattr(est, "cov_xy_m2", None)
    if cov is not None:
        return np.asarray(cov)
    bank = run.mechanisms["centralized"].filters.bank
    w = np.exp(bank.log_w[0])
    d = bank.bias_m[0] - w @ bank.bias_m[0]
    cc = d.T @ (d * w[:, None])
    g = np.asarray(fix.bias_to_xy)
    return np.array([g[i] @ cc @ g[i].T + np.asarray(fix.cov_xy_m2)[i] for i in range(len(g))])


def one_seed(lane_map, seed: int, overrides: dict) -> dict:
    sc = standing_crossroad(lane_map, seed)
    fixes = receiver_fixes(sc)
    run = MechanismRunner(EstimationConfig(mechanisms=("raw", "centralized"), **overrides), lane_map,
                          np.random.default_rng(seed), frame=sc.frame)
    channel = lossless(100_000.0)
    err, sd, nees, inside, raw = [], [], [], [], []
    for k, fix in enumerate(fixes):
        est = run.step(estimator_input(sc, fix, k, channel, update=run.will_update())).by_mechanism["centralized"]
        if k < len(fixes) - 100:
            continue
        d = np.stack([est.x_m - sc.truth_xy_m[k, :, 0], est.y_m - sc.truth_xy_m[k, :, 1]], axis=1)
        cov = _cov(run, est, fix)
        q = np.array([d[i] @ np.linalg.solve(cov[i], d[i]) for i in range(len(d))])
        err.append(np.hypot(*d.T).mean())
        sd.append(np.mean(np.sqrt(np.trace(cov, axis1=1, axis2=2) / 2)))
        nees.append(q.mean())
        inside.append(np.mean(q <= NEES_95))
        raw.append(np.hypot(*(np.asarray(fix.xy_m) - sc.truth_xy_m[k]).T).mean())
    return {"seed": seed, "raw_m": np.mean(raw), "err_m": np.mean(err), "sd_m": np.mean(sd), "nees": np.mean(nees),
            "inside95": np.mean(inside)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,2,3,4,5", help="comma-separated seeds")
    ap.add_argument("overrides", nargs="*", help="[estimation] key=value (Python literals)")
    a = ap.parse_args(argv)
    overrides = {k: ast.literal_eval(v) for k, v in (o.split("=", 1) for o in a.overrides)}
    lane_map = LaneMap.from_net(build_grid_net(Path(tempfile.mkdtemp())))
    print("| seed | raw m | error m | sd m | NEES | inside 95 % |\n|---|---|---|---|---|---|")
    for seed in (int(s) for s in a.seeds.split(",")):
        r = one_seed(lane_map, seed, overrides)
        print(f"| {seed} | {r['raw_m']:.2f} | {r['err_m']:.2f} | {r['sd_m']:.2f} | {r['nees']:.1f} | {r['inside95']:.2f} |",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
