"""The world table of issue 25: the ideal world against the realistic one, each element of
the realistic world on alone, per case, mechanism and seed (RMSE, p95, coverage of the 95 %
ellipse), with paired differences to the ideal world.

    python tools/world_table.py --out /tmp/world [--cases rush_hour,stationary24,...]
        [--worlds ideal,lateral,...,realistic] [--seeds 1-5] [--workers 1]
        [--ideal-runs OTHER]   # an earlier table's folder of ideal-world runs (consistency.py's)
        [--table-only] [--png FIGURE.png]   # RMSE and coverage per case, mechanism and world
        [--also NAME=FOLDER ...]   # runs made elsewhere (e.g. an earlier commit's) as one more world

A world is ``ideal`` (``world = "ideal"``), ``realistic`` (``world = "realistic"``), or the
name of one element of :data:`icl_sumo.scenario.WORLD_ELEMENTS` (the ideal world with that
element's settings). Each world's runs go to ``--out/<world>/`` as in
``tools/consistency.py`` (its cases; a run with its summary is not run again, so the table
resumes); the runs go seed by seed, so a table cut short still pairs its worlds. Writes
``cells.csv`` (one row per world, case, seed, mechanism and row) and ``table.md``: per case
and mechanism each world's means over its seeds and the paired difference of the RMSE to
the ideal world with a 95 % t interval, on the seeds every world of the table has for that
case (so a world cut short shortens its case's rows, never mixes seeds).
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import consistency  # noqa: E402  (the cases, the runner, the cells: one copy)

from icl_sumo.config import toml_value  # noqa: E402
from icl_sumo.scenario import WORLD_ELEMENTS  # noqa: E402


def world_sets(world: str) -> list[str]:
    """The ``--set`` settings of a world of the table."""
    if world in ("ideal", "realistic"):
        return [f"world={world}"]
    if world not in WORLD_ELEMENTS:
        raise SystemExit(f"unknown world {world!r}; known: ideal, realistic, {', '.join(WORLD_ELEMENTS)}")
    return ["world=ideal", *(f"{k}={toml_value(v)}" for k, v in WORLD_ELEMENTS[world].items())]


def paired(a: pd.Series, b: pd.Series) -> str:
    """Mean of ``a - b`` over the seeds both have, with its 95 % t interval's half-width."""
    d = (a - b).dropna()
    if len(d) == 0:
        return ""
    if len(d) == 1:
        return f"{d.mean():+.2f} (1 seed)"
    half = stats.t.ppf(0.975, len(d) - 1) * d.std(ddof=1) / np.sqrt(len(d))
    return f"{d.mean():+.2f} ± {half:.2f}"


def table(df: pd.DataFrame, worlds: list[str]) -> str:
    lines = []
    for (case, row), d in df.groupby(["case", "row"], sort=False):
        # like for like: every world's means over the seeds all the table's worlds have for this case
        present = [set(d[d.world == w].seed) for w in worlds if (d.world == w).any()]
        common = set.intersection(*present) if present else set()
        d = d[d.seed.isin(common)]
        if d.empty:
            continue
        lines += [f"### {case}" + ("" if row == "ALL" else f" ({row})"), "",
                  "| mechanism | world | seeds | RMSE m | p95 m | coverage95 | RMSE - ideal (paired) m |",
                  "|---|---|---|---|---|---|---|"]
        for mech, m in d.groupby("mechanism", sort=False):
            ideal = m[m.world == "ideal"].set_index("seed").rmse_m
            for w in worlds:
                x = m[m.world == w]
                if x.empty:
                    continue
                diff = "" if w == "ideal" else paired(x.set_index("seed").rmse_m, ideal)
                lines.append(f"| {mech} | {w} | {x.seed.nunique()} | {x.rmse_m.mean():.2f} | {x.p95_m.mean():.2f} | "
                             f"{x.coverage95.mean():.2f} | {diff} |")
        lines.append("")
    return "\n".join(lines)


def figure(df: pd.DataFrame, worlds: list[str], png: Path) -> None:
    """RMSE and coverage of the 95 % ellipse per case (a row of two panels), mechanism and
    world (bars: means over the seeds every world of the case has; dots: each seed); the
    dotted line on the coverage panels is 0.95."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = [(k, d) for k, d in df.groupby(["case", "row"], sort=False)]
    fig, axes = plt.subplots(len(groups), 2, figsize=(11, 2.6 * len(groups)), squeeze=False)
    width = 0.8 / len(worlds)
    for ((case, row), d), (ax_r, ax_c) in zip(groups, axes):
        common = set.intersection(*[set(d[d.world == w].seed) for w in worlds if (d.world == w).any()])
        d = d[d.seed.isin(common)]
        mechs = list(dict.fromkeys(d.mechanism))
        for k, w in enumerate(worlds):
            for ax, col in ((ax_r, "rmse_m"), (ax_c, "coverage95")):
                x = d[d.world == w]
                pos = np.arange(len(mechs)) + (k - (len(worlds) - 1) / 2) * width
                ax.bar(pos, x.groupby("mechanism")[col].mean().reindex(mechs), width, label=w)
                # each seed a dot: the seeds differ mostly in the size of their common errors,
                # which the worlds share (the table's paired differences cancel it)
                at = pos[[mechs.index(m) for m in x.mechanism]]
                ax.plot(at, x[col], "k.", ms=3)
        title = case + ("" if row == "ALL" else f" ({row})") + f", {len(common)} seed(s)"
        for ax, ylabel in ((ax_r, "RMSE [m]"), (ax_c, "coverage of the 95 % ellipse")):
            ax.set_xticks(range(len(mechs)), mechs)
            ax.set_ylabel(ylabel)
            ax.set_title(title, fontsize=9)
        ax_c.axhline(0.95, color="k", ls=":", lw=1)
        ax_c.set_ylim(0, 1.05)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--cases", default="rush_hour,stationary24,stationary38,stationary50,crossroad4,host_rush_hour")
    ap.add_argument("--worlds", default=",".join(["ideal", *WORLD_ELEMENTS, "realistic"]))
    ap.add_argument("--seeds", default="1-5")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--duration", type=float, default=None, help="measured seconds of every case (default: its own)")
    ap.add_argument("--ideal-runs", type=Path, default=None, help="a folder of ideal-world runs to reuse")
    ap.add_argument("--table-only", action="store_true")
    ap.add_argument("--png", type=Path, default=None, help="write the table's figure here too")
    ap.add_argument("--also", action="append", default=[], metavar="NAME=FOLDER",
                    help="a folder of runs made elsewhere (an earlier commit's, say) shown as world NAME; not run")
    a = ap.parse_args(argv)
    cases, worlds, seeds = a.cases.split(","), a.worlds.split(","), consistency.seed_list(a.seeds)
    unknown = [c for c in cases if c not in consistency.CASES]
    if unknown:
        ap.error(f"unknown case(s) {unknown}; known: {list(consistency.CASES)}")
    sets = {w: world_sets(w) for w in worlds}
    folder = {w: a.out / w for w in worlds}
    if a.ideal_runs is not None and "ideal" in worlds:
        folder["ideal"] = a.ideal_runs
    for f in [a.out, *folder.values()]:
        f.mkdir(parents=True, exist_ok=True)
    if not a.table_only:
        jobs = [(w, c, s) for s in seeds for c in cases for w in worlds]
        with ThreadPoolExecutor(a.workers) as ex:
            list(ex.map(lambda j: consistency.run_one(j[1], j[2], folder[j[0]], sets[j[0]], a.duration), jobs))
    also = dict(x.split("=", 1) for x in a.also if "=" in x)
    if len(also) != len(a.also):
        ap.error("--also takes NAME=FOLDER")
    parts = [consistency.cells(folder[w], cases, seeds).assign(world=w) for w in worlds]
    parts += [consistency.cells(Path(f), cases, seeds).assign(world=n) for n, f in also.items()]
    worlds = [*worlds[:1], *also, *worlds[1:]]  # the others beside the ideal world, before the table's own
    df = pd.concat([p for p in parts if not p.empty], ignore_index=True) if any(not p.empty for p in parts) else None
    if df is None:
        print("no runs yet")
        return 0
    df.to_csv(a.out / "cells.csv", index=False)
    text = table(df, worlds)
    (a.out / "table.md").write_text(text + "\n")
    print(text)
    if a.png is not None:
        figure(df, worlds, a.png)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
