"""Stationary CMM study: raw vs centralized vs decentralized on the shipped stationary scenarios.

What it measures: for ``scenarios/crossroad4`` (four vehicles standing on the four
approaches of one real crossroad) and ``scenarios/stationary`` with ``stationary.n_vehicles``
= 24, 38, 50 (vehicles standing at seeded random lanes across Ann Arbor, range 1000 m), the
overall (``vehicle_id == "ALL"``) RMSE and 95th percentile of the horizontal error of each
mechanism and the reductions against raw GNSS, per seed and averaged over seeds. Every run
goes through the public API (``load_scenario`` + ``run_scenario``), so it is an ordinary
run folder under ``--out``/runs (a complete run there is reused, not run again).

Outputs in ``--out``: ``study_stationary.md`` (the markdown table, also printed),
``study_stationary.csv`` (one row per run and mechanism) and ``study_stationary_error.png``
(error over time, mean over all vehicles per time step and over seeds, one panel per
scenario).

Usage::

    python tools/study_stationary.py [--duration 120] [--seeds 1,2,3] [--stationary-seeds 1,2]
                                     [--n-vehicles 24,38,50] [--out /tmp/study_stationary]
                                     [--set section.key=value ...] [--skip-crossroad] [--skip-stationary]

Deterministic for a given seed (same seed, same scenario: byte-identical summaries).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # run from a checkout without installing the package

from icl_sumo.experiment.run import run_scenario  # noqa: E402
from icl_sumo.scenario import load_scenario  # noqa: E402

MECHS = ("raw", "centralized", "decentralized")


def _ints(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v.strip()]


def _complete(run_dir: Path) -> bool:
    try:
        return json.loads((run_dir / "manifest.json").read_text())["status"] == "complete"
    except (OSError, ValueError, KeyError):
        return False


def run_one(scenario_dir: Path, label: str, n_vehicles: int | None, seed: int, duration_s: float, out: Path,
            extra: list[str] = ()) -> dict:
    """One run (or the complete one already in ``out``); its overall rows and error curve."""
    name = f"{label}_N{n_vehicles}_seed{seed}" if n_vehicles is not None else f"{label}_seed{seed}"
    run_dir = out / "runs" / name
    overrides = [f"sumo.duration_s={float(duration_s)!r}", f"seed={int(seed)}", "output.figures=false"]
    if n_vehicles is not None:
        overrides.append(f"stationary.n_vehicles={int(n_vehicles)}")
    overrides += list(extra)
    t0 = time.perf_counter()
    reused = _complete(run_dir)
    if not reused:
        if run_dir.exists():  # an unfinished folder: move it aside, never delete
            k = 1
            while (aside := run_dir.with_name(f"{name}.unfinished-{k}")).exists():
                k += 1
            run_dir.rename(aside)
        sc = load_scenario(scenario_dir, overrides)
        run_scenario(sc, run_dir, progress=False, log=lambda _msg: None)
    wall = time.perf_counter() - t0
    summary = pd.read_csv(run_dir / "summary.csv", dtype={"vehicle_id": str})
    n_veh = int(summary.loc[summary["vehicle_id"] != "ALL", "vehicle_id"].nunique())
    overall = summary[summary["vehicle_id"] == "ALL"].set_index("mechanism")
    cols = ["t_s"] + [f"{m}_err_m" for m in MECHS]
    veh = pd.read_csv(run_dir / "vehicles.csv", usecols=lambda c: c in cols)
    curve = veh.groupby("t_s").mean()
    row = {"scenario": label, "N": n_veh, "seed": seed}
    for m in MECHS:
        if m in overall.index:
            row[f"{m}_rmse_m"] = float(overall.loc[m, "rmse_m"])
            row[f"{m}_p95_m"] = float(overall.loc[m, "p95_m"])
    raw_r, raw_p = row["raw_rmse_m"], row["raw_p95_m"]
    for m in MECHS[1:]:
        if f"{m}_rmse_m" in row:
            row[f"{m}_rmse_red_pct"] = 100.0 * (1.0 - row[f"{m}_rmse_m"] / raw_r)
            row[f"{m}_p95_red_pct"] = 100.0 * (1.0 - row[f"{m}_p95_m"] / raw_p)
    print(f"[{name}] N={n_veh} raw {raw_r:.2f} m, cen {row.get('centralized_rmse_m', np.nan):.2f} m, "
          f"dec {row.get('decentralized_rmse_m', np.nan):.2f} m  ({'reused' if reused else f'{wall:.0f} s wall'})",
          flush=True)
    return {"row": row, "curve": curve, "key": f"{label} N={n_veh}"}


def markdown(table: pd.DataFrame) -> str:
    head = ("| scenario | N | seed | raw RMSE | cen RMSE | dec RMSE | raw p95 | cen p95 | dec p95 | "
            "cen RMSE red % | dec RMSE red % | cen p95 red % | dec p95 red % |")
    lines = [head, "|" + "---|" * 13]

    def fmt(r, seed):
        v = lambda c, d=2: f"{r[c]:.{d}f}" if c in r and np.isfinite(r[c]) else "-"
        return (f"| {r['scenario']} | {int(r['N'])} | {seed} | {v('raw_rmse_m')} | {v('centralized_rmse_m')} | "
                f"{v('decentralized_rmse_m')} | {v('raw_p95_m')} | {v('centralized_p95_m')} | {v('decentralized_p95_m')} | "
                f"{v('centralized_rmse_red_pct', 1)} | {v('decentralized_rmse_red_pct', 1)} | "
                f"{v('centralized_p95_red_pct', 1)} | {v('decentralized_p95_red_pct', 1)} |")

    for (scen, n), grp in table.groupby(["scenario", "N"], sort=False):
        for _, r in grp.iterrows():
            lines.append(fmt(r, int(r["seed"])))
        mean = grp.mean(numeric_only=True).to_dict()
        mean["scenario"], mean["N"] = f"**{scen}**", n
        lines.append(fmt(mean, f"**mean of {len(grp)}**"))
    return "\n".join(lines)


def figure(curves: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(curves)
    fig, axes = plt.subplots(len(keys), 1, figsize=(8, 2.4 * len(keys)), sharex=True, squeeze=False)
    colours = {"raw": "tab:grey", "centralized": "tab:blue", "decentralized": "tab:orange"}
    for ax, key in zip(axes[:, 0], keys):
        mean = pd.concat(curves[key]).groupby(level=0).mean()  # over seeds, per time step
        for m in MECHS:
            c = f"{m}_err_m"
            if c in mean:
                ax.plot(mean.index, mean[c], label=m, color=colours[m], lw=1.2)
        ax.set_title(f"{key} (mean over vehicles and {len(curves[key])} seed(s))", fontsize=9)
        ax.set_ylabel("error [m]")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8, ncol=3)
    axes[-1, 0].set_xlabel("simulation time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=120.0, help="measured seconds per run (scenario default 300)")
    ap.add_argument("--seeds", default="1,2,3", help="seeds of crossroad4")
    ap.add_argument("--stationary-seeds", default="1,2", help="seeds of the stationary N runs")
    ap.add_argument("--n-vehicles", default="24,38,50", help="stationary.n_vehicles values")
    ap.add_argument("--out", type=Path, default=Path("/tmp/study_stationary"))
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="extra scenario override for every run (TOML value, repeatable), e.g. "
                         "--set estimation.use_residual=false; use a fresh --out (complete runs are reused)")
    ap.add_argument("--skip-crossroad", action="store_true")
    ap.add_argument("--skip-stationary", action="store_true")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    plan = []
    if not args.skip_crossroad:
        plan += [(ROOT / "scenarios/crossroad4", "crossroad4", None, s) for s in _ints(args.seeds)]
    if not args.skip_stationary:
        plan += [(ROOT / "scenarios/stationary", "stationary", n, s)
                 for n in _ints(args.n_vehicles) for s in _ints(args.stationary_seeds)]
    t0 = time.perf_counter()
    rows, curves = [], {}
    for i, (folder, label, n, seed) in enumerate(plan):
        print(f"run {i + 1}/{len(plan)}: {label} N={n or '-'} seed={seed} ({args.duration:g} s)", flush=True)
        res = run_one(folder, label, n, seed, args.duration, args.out, args.set)
        rows.append(res["row"])
        curves.setdefault(res["key"], []).append(res["curve"])
    table = pd.DataFrame(rows)
    table.to_csv(args.out / "study_stationary.csv", index=False)
    md = markdown(table)
    settings = (f"duration {args.duration:g} s per run, overrides {args.set or 'none'}, {len(plan)} runs, "
                f"wall {time.perf_counter() - t0:.0f} s")
    (args.out / "study_stationary.md").write_text(md + "\n\n" + settings + "\n")
    figure(curves, args.out / "study_stationary_error.png")
    print()
    print(md)
    print()
    print(settings)
    print(f"figure: {args.out / 'study_stationary_error.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
