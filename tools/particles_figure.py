"""The particles the filters held over time (``estimation.adaptive``), from runs' ``particles.csv``.

One panel per run folder: per filter mechanism, the mean particle count of a filter at each
update (KLD-sampling's count, :mod:`icl_sumo.estimation.rbpf.particle_count`), with the
fixed count for reference. Map data (c) OpenStreetMap contributors (the runs' network).

Usage::

    python tools/particles_figure.py RUN [RUN ...] --out docs/figures/adaptive_particles.png [--fixed 200]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run folders with a particles.csv")
    ap.add_argument("--out", type=Path, required=True, help="the figure (.png)")
    ap.add_argument("--fixed", type=int, default=200, help="the fixed count, drawn for reference")
    args = ap.parse_args(argv)
    tables = []
    for run in args.runs:
        f = run / "particles.csv"
        if not f.is_file():
            print(f"particles_figure: {f} does not exist; fix: give runs made with estimation.adaptive.enabled = true",
                  file=sys.stderr)
            return 2
        tables.append((run.name, pd.read_csv(f)))
    fig, axes = plt.subplots(1, len(tables), figsize=(5.0 * len(tables), 3.4), squeeze=False, sharey=True)
    for ax, (name, t) in zip(axes[0], tables):
        for mech, g in t.groupby("mechanism", sort=False):
            ax.plot(g["t_s"] - t["t_s"].min(), g["particles_per_filter"], label=mech, lw=1.2)
        ax.axhline(args.fixed, color="0.6", ls="--", lw=0.8, label=f"fixed ({args.fixed})")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("simulated time since the first update [s]")
        ax.set_ylim(0, args.fixed * 1.08)
    axes[0][0].set_ylabel("particles per filter (mean)")
    axes[0][-1].legend(fontsize=8, loc="lower right")
    fig.suptitle("Particles per filter with KLD-sampling (map data (c) OpenStreetMap contributors)", fontsize=9)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=120)
    tmp.replace(args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
