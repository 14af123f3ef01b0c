"""Benchmark of whole runs: SUMO alone against the full run on the same scenario.

Each case is one ``python -m icl_sumo run`` in its own process, one after the other (never
two at once: they would share the two cores), from the cached warm-up. Per case it prints
the simulated and measured wall time (``measured_wall_s`` of the manifest: the measured
period, without start-up and figures), the ratio to the SUMO-alone case of the same
scenario (case penetration 0: SUMO, the stepping loop and the raw fix of one vehicle in a
thousand, as a run of penetration 0 is refused), the stage shares
(estimators / GNSS / SUMO, from the manifest's ``time_share``) and the process's peak
memory (``ru_maxrss`` of that child alone, from ``os.wait4``; since 9d8be89 a run resets the
kernel's high-water mark at its start, so this is the peak from the run's start on, warm-up
included: the imports before it never come near the filters' peak).

Usage::

    python tools/bench_run.py [--scenario scenarios/rush_hour] [--code DIR] [--out DIR]
        [--case "0:120" --case "0.1:120" --case "0.1:120:every=1" --case "0.3:60" --case "1.0:30"]
        [--set section.key=value ...] [--seed 1] [--markdown]

A case is ``penetration:duration_s[:every=N]`` (``every`` = ``estimation.update_every``; 5
is 2 Hz, the default; 1 is 10 Hz). The default cases are those of issue 12's table.
``--code DIR`` runs another checkout (e.g. a git worktree of an older commit) with the
same cases; given twice (``--code BEFORE --code AFTER``) each case runs under both, one
right after the other, so that the before/after ratios of a case are measured minutes
apart on the same machine state (this VM's speed drifts by tens of percent over an hour);
a last table gives them. The scenario path is resolved in each checkout.
Each checkout first makes one short run that is not measured (2 s at 0.1), which compiles
its numba kernels into its cache. Every run folder is kept under ``--out`` (default a temporary folder) with its manifest.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import tomllib
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_CASES = ("0:120", "0.1:120", "0.1:120:every=1", "0.3:60", "1.0:30")
SUMO_ALONE_PENETRATION = 0.001  # case "0": one vehicle in a thousand, raw fixes only (see run_case)


def parse_case(text: str) -> tuple[float, float, int | None]:
    """``"0.1:120:every=1"`` -> (penetration, duration_s, update_every or None)."""
    parts = text.split(":")
    try:
        pen, dur = float(parts[0]), float(parts[1])
        every = None
        for extra in parts[2:]:
            key, _, val = extra.partition("=")
            if key != "every":
                raise ValueError(extra)
            every = int(val)
    except (IndexError, ValueError):
        raise SystemExit(f"bench_run: bad case {text!r}; fix: write penetration:duration_s[:every=N], e.g. 0.1:120:every=1")
    return pen, dur, every


def run_case(code: Path, scenario: str, out: Path, pen: float, dur: float, every: int | None, seed: int,
             sets: list[str]) -> dict:
    """One run in a child process; returns its manifest figures and peak memory."""
    # "SUMO alone": a run refuses penetration 0 (it would measure nothing, since 9ae5a0e), so
    # the case connects one vehicle in a thousand with the raw fix alone (no filters, no
    # channel load): SUMO, the stepping loop, and the GNSS of about one car
    alone = pen == 0
    cmd = [sys.executable, "-m", "icl_sumo", "run", scenario, "--out", str(out), "--duration", f"{dur:g}",
           "--penetration", f"{SUMO_ALONE_PENETRATION if alone else pen:g}", "--seed", str(seed), "--no-progress"]
    if alone:
        cmd += ["--set", 'estimation.mechanisms=["raw"]']
    if every is not None:
        cmd += ["--set", f"estimation.update_every={every}"]
    for s in sets:
        cmd += ["--set", s]
    env = dict(os.environ, PYTHONPATH=str(code), MPLBACKEND="Agg")
    t0 = time.perf_counter()
    with open(out.parent / f"{out.name}.log", "w") as log:
        proc = subprocess.Popen(cmd, cwd=code, env=env, stdout=log, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"bench_run: the run failed (exit {os.waitstatus_to_exitcode(status)}); see {out}.log")
    man = json.loads((out / "manifest.json").read_text())
    share = man.get("time_share", {})
    return {
        "penetration": pen, "duration_s": dur,
        "update_every": tomllib.loads((out / "config.toml").read_text())["estimation"]["update_every"],
        "measured_wall_s": float(man["measured_wall_s"]), "process_wall_s": wall,
        "estimation": share.get("estimation_s", 0.0), "gnss": share.get("gnss_s", 0.0), "sumo": share.get("sumo_s", 0.0),
        "peak_rss_mb": usage.ru_maxrss / 1024.0, "peak_vehicles": man.get("peak_vehicles"),
        "sim_per_wall": float(man["simulated_s"]) / max(float(man["measured_wall_s"]), 1e-9),
    }


def _label(r: dict) -> str:
    if r["penetration"] == 0:
        return f"penetration 0 (SUMO and the loop), {r['duration_s']:g} s"
    return f"{r['penetration']:g}, filters at {10 / r['update_every']:g} Hz, {r['duration_s']:g} s"


def print_table(rows: list[dict], markdown: bool) -> None:
    """The issue-12 table of one checkout's runs (ratios to its own SUMO-alone run)."""
    base = next(r for r in rows if r["penetration"] == 0)
    sumo_per_s = base["measured_wall_s"] / base["duration_s"]
    hdr = ("run", "simulated", "wall", "vs SUMO alone", "sim s / wall s", "estimators / GNSS / SUMO", "peak RSS")
    lines = []
    for r in rows:
        hz = 10 / r["update_every"]
        run = "penetration 0 (SUMO and the loop)" if r["penetration"] == 0 else f"{r['penetration']:g}, filters at {hz:g} Hz"
        ratio = r["measured_wall_s"] / r["duration_s"] / sumo_per_s
        lines.append((run, f"{r['duration_s']:g} s", f"{r['measured_wall_s']:.1f} s", f"{ratio:.1f}x",
                      f"{r['sim_per_wall']:.2f}",
                      f"{100 * r['estimation']:.0f} / {100 * r['gnss']:.0f} / {100 * r['sumo']:.0f} %",
                      f"{r['peak_rss_mb']:,.0f} MB"))
    if markdown:
        print("| " + " | ".join(hdr) + " |")
        print("|" + "---|" * len(hdr))
        for ln in lines:
            print("| " + " | ".join(ln) + " |")
    else:
        w = [max(len(h), *(len(ln[i]) for ln in lines)) for i, h in enumerate(hdr)]
        print("  ".join(h.ljust(w[i]) for i, h in enumerate(hdr)))
        for ln in lines:
            print("  ".join(v.ljust(w[i]) for i, v in enumerate(ln)))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="scenarios/rush_hour")
    ap.add_argument("--code", action="append", default=None,
                    help="checkout to run (default: this one); twice: before and after, interleaved")
    ap.add_argument("--out", default=None, help="folder for the run folders (default: a temporary one)")
    ap.add_argument("--case", action="append", default=None, help="penetration:duration_s[:every=N]; repeatable")
    ap.add_argument("--set", action="append", default=[], help="extra --set for every run")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    args = ap.parse_args(argv)
    codes = [Path(c).resolve() for c in (args.code or [str(ROOT)])]
    cases = [parse_case(c) for c in (args.case or DEFAULT_CASES)]
    out = Path(args.out).resolve() if args.out else Path(tempfile.mkdtemp(prefix="bench_run_"))
    out.mkdir(parents=True, exist_ok=True)
    # SUMO alone first (the reference of every ratio): the penetration-0 case asked for,
    # or 60 s when none was
    if not any(p == 0 for p, _, _ in cases):
        cases.insert(0, (0.0, 60.0, None))
    # one short run per checkout first, not measured: it compiles the checkout's numba
    # kernels into its cache (a fresh worktree would otherwise count tens of seconds of
    # compilation in its first case with filters)
    for i, code in enumerate(codes):
        run_case(code, args.scenario, out / f"warmup{i}", 0.1, 2.0, None, args.seed, args.set)
        print(f"  warmed up {code}", file=sys.stderr, flush=True)
    rows = {i: [] for i in range(len(codes))}
    for pen, dur, every in cases:
        name = f"pen{pen:g}_{dur:g}s" + (f"_every{every}" if every is not None else "")
        for i, code in enumerate(codes):
            tag = f"code{i}_" if len(codes) > 1 else ""
            r = run_case(code, args.scenario, out / f"{tag}{name}", pen, dur, every, args.seed, args.set)
            rows[i].append(r)
            print(f"  done {tag}{name}: {r['measured_wall_s']:.1f} s measured", file=sys.stderr, flush=True)
    for i, code in enumerate(codes):
        print(f"\n{code}:")
        print_table(rows[i], args.markdown)
    if len(codes) == 2:
        print("\nafter / before (measured wall, same case, run one after the other):")
        for a, b in zip(rows[0], rows[1]):
            label = _label(a)
            print(f"  {label}: {a['measured_wall_s']:.1f} s -> {b['measured_wall_s']:.1f} s, "
                  f"{a['measured_wall_s'] / b['measured_wall_s']:.2f}x faster; peak {a['peak_rss_mb']:,.0f} -> "
                  f"{b['peak_rss_mb']:,.0f} MB")
    (out / "bench_run.json").write_text(json.dumps(
        {"codes": [str(c) for c in codes], "scenario": args.scenario, "rows": [rows[i] for i in range(len(codes))]},
        indent=1))
    print(f"runs and bench_run.json in {out}")


if __name__ == "__main__":
    main()
