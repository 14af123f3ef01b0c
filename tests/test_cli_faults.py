"""What the command line does with bad input, broken caches, signals, full and read-only
disks: one table of cases (docs/faults.md lists the same).

Each case runs ``python -m icl_sumo`` in a working folder of its own, with its own copy of a
cache prepared once (the Plymouth network, the crossroad's routes, warm-up state and lane
map), and checks

- the exit code (2: a user error, 130: Ctrl-C, 143: SIGTERM);
- one line it must print (a regex searched line by line in stdout and stderr); a user error
  is exactly one line on stderr, ``error: ...``; no case prints a traceback;
- the state of the output folder afterwards: ``absent`` (nothing written), ``complete`` /
  ``interrupted`` / ``failed`` (the manifest's final status; vehicles.csv ends on a whole
  line and no temporary file is left), ``unchanged`` (what was there before is untouched).

Cases fail before SUMO starts where they can; the others run the crossroad for 1-2 s. Cases
with signals, and a few others, run ``python -m icl_sumo`` in a subprocess; the rest go
through ``icl_sumo.cli.main`` in this process (same code path, no interpreter start-up).
Cases that need a read-only or a small disk mount a tmpfs and are skipped where that is not
allowed. The cases that run SUMO, a subprocess or a signal are marked ``slow`` (:func:`_params`),
but for one full short run and one Ctrl-C: the default suite (``-m "not slow"``) keeps those and
every case that fails before SUMO starts.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import pandas as pd
import pytest

from icl_sumo.settings import PROJECT_ROOT, data_dir

CROSSROAD = str(PROJECT_ROOT / "scenarios" / "crossroad4")
RAW = 'estimation.mechanisms=["raw"]'
RUN = ["run", CROSSROAD, "--out", "{out}", "--no-progress", "--duration", "1", "--set", RAW,
       "--set", "output.figures=false"]
SWEEP = ["sweep", CROSSROAD, "--penetration", "1.0", "--out", "{out}", "--workers", "1", "--no-progress",
         "--duration", "1", "--set", RAW, "--set", "output.figures=false"]
LONG = ["run", CROSSROAD, "--out", "{out}", "--no-progress", "--duration", "300", "--set", RAW]


@dataclass
class Ctx:
    """One case's world: ``tmp`` (its folder), ``work`` (the working folder), ``out`` (the
    --out path), ``cache`` (its own copy of the prepared cache), ``env``."""

    tmp: Path
    work: Path
    out: Path
    cache: Path
    env: dict
    before: object = None
    lines: list = field(default_factory=list)


@dataclass
class Case:
    id: str
    argv: list[str]
    rc: int
    line: str  # regex, searched in every printed line
    after: str  # absent | complete | interrupted | failed | unchanged
    setup: Callable[[Ctx], None] | None = None
    check: Callable[[Ctx], None] | None = None
    signals: tuple = ()  # ((signum, trigger(ctx) -> bool), ...) sent in order
    subprocess: bool = False  # run as 'python -m icl_sumo' (always with signals); else through main() here


# ----------------------------------------------------------------------------- helpers
def _files(root: Path) -> dict:
    if not root.exists():
        return {}
    if root.is_file():
        return {".": (root.stat().st_size, root.stat().st_mtime_ns)}
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(root.rglob("*"))}


def _entry(ctx: Ctx, kind: str, filename: str) -> Path:
    (path,) = (ctx.cache / kind).glob(f"*/{filename}")
    return path


def _truncate(kind: str, filename: str, size: int = 1000):
    def setup(ctx: Ctx) -> None:
        os.truncate(_entry(ctx, kind, filename), size)
    return setup


def _flip_byte(kind: str, filename: str):
    def setup(ctx: Ctx) -> None:
        path = _entry(ctx, kind, filename)
        data = bytearray(path.read_bytes())
        data[len(data) // 2] ^= 0x20
        path.write_bytes(bytes(data))
    return setup


def _write(relative: str, data: bytes):
    def setup(ctx: Ctx) -> None:
        p = ctx.tmp / relative
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
    return setup


def _both(*setups):
    def setup(ctx: Ctx) -> None:
        for s in setups:
            s(ctx)
    return setup


def _env(**values):
    def setup(ctx: Ctx) -> None:
        ctx.env.update({k: v.format(tmp=ctx.tmp, out=ctx.out) for k, v in values.items()})
    return setup


def _out_is_file(ctx: Ctx) -> None:
    ctx.out.write_text("not a folder\n")


def _data_copy(ctx: Ctx) -> Path:
    """A data folder of links to the shared data, for cases that replace one file."""
    d = ctx.tmp / "data"
    for sub in ("osm", "gnss", "spmd"):
        (d / sub).mkdir(parents=True)
        for f in (data_dir() / sub).iterdir():
            (d / sub / f.name).symlink_to(f)
    ctx.env["ICL_SUMO_DATA"] = str(d)
    return d


def _bad_data_file(relative: str, data: bytes):
    def setup(ctx: Ctx) -> None:
        d = _data_copy(ctx)
        (d / relative).unlink(missing_ok=True)
        (d / relative).write_bytes(data)
    return setup


def _sweep_first(*extra):
    def setup(ctx: Ctx) -> None:
        argv = [a.format(out=ctx.out) for a in SWEEP] + ["--seeds", "1,2", *extra]
        proc = _cli(ctx, argv)
        assert proc.returncode == 0, proc.stderr
    return setup


def _mark_interrupted(name: str):
    def setup(ctx: Ctx) -> None:
        m = ctx.out / name / "manifest.json"
        data = json.loads(m.read_text())
        data["status"] = "interrupted"
        m.write_text(json.dumps(data))
    return setup


def _fake_run_folder(ctx: Ctx) -> None:
    ctx.out.mkdir()
    (ctx.out / "manifest.json").write_text('{"status": "complete"}\n')
    (ctx.out / "config.toml").write_text("seed = 1\n")


def _unrelated_folder(ctx: Ctx) -> None:
    ctx.out.mkdir()
    (ctx.out / "notes.txt").write_text("my notes\n")


def _mount(ctx: Ctx, path: Path, options: str) -> None:
    path.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({proc.stderr.decode().strip()})")
    ctx.env.setdefault("_MOUNTS", "")
    ctx.env["_MOUNTS"] += f"{path}\n"


def _readonly_parent(ctx: Ctx) -> None:
    _mount(ctx, ctx.tmp / "ro", "ro,size=64k")
    ctx.out = ctx.tmp / "ro" / "run"


def _readonly_cache(ctx: Ctx) -> None:
    _mount(ctx, ctx.tmp / "rocache", "ro,size=64k")
    ctx.env["ICL_SUMO_CACHE"] = str(ctx.tmp / "rocache")


def _small_disk(ctx: Ctx) -> None:
    _mount(ctx, ctx.tmp / "small", "size=256k")
    ctx.out = ctx.tmp / "small" / "run"


def _vehicles_grow(size: int = 5000):
    return lambda ctx: (ctx.out / "vehicles.csv").exists() and (ctx.out / "vehicles.csv").stat().st_size > size


def _warmup_running(ctx: Ctx) -> bool:
    return any((ctx.cache / "states").glob(".warmup-*.tmp"))


def _printed(text: str):
    return lambda ctx: any(text in line for line in list(ctx.lines))


def _net_verifies(ctx: Ctx) -> None:
    from icl_sumo.settings.cache import problem_of

    assert problem_of(_entry(ctx, "networks", "plymouth.net.xml")) is None


def _no_temporary_cache_entries(ctx: Ctx) -> None:
    left = [p for p in ctx.cache.rglob("*") if p.name.endswith((".tmp", ".broken"))]
    assert not left, left


def _resumed(ctx: Ctx) -> None:
    assert (ctx.out / "pen1_seed2.unfinished-1").is_dir()
    for name in ("pen1_seed1", "pen1_seed2"):
        assert json.loads((ctx.out / name / "manifest.json").read_text())["status"] == "complete"


def _plot_written(relative: str):
    def check(ctx: Ctx) -> None:
        assert (ctx.tmp / relative).stat().st_size > 5000
    return check


def _summary_kept(ctx: Ctx) -> None:
    assert (ctx.out / "summary.csv").exists()


def _finite_estimates(ctx: Ctx) -> None:
    """Every row with a fix has finite positions and errors of every mechanism."""
    table = pd.read_csv(ctx.out / "vehicles.csv")
    fixed = table[table["n_sats"] >= 4]
    cols = [c for c in table.columns if c.endswith(("_x_m", "_y_m", "_err_m"))]
    assert len(fixed) > 0 and any(c.startswith("centralized_") for c in cols)
    assert fixed[cols].notna().all().all(), fixed[cols].isna().sum()


def _nothing_outside(ctx: Ctx) -> None:
    assert not (ctx.work / "runs").exists() and not (ctx.tmp / "evil").exists()


# ----------------------------------------------------------------------------- the table
LATIN1 = 'seed = 1\n[scenario]\nname = "caf\xe9"\n'.encode("latin-1")
CASES = [
    # --- clean behaviours that must stay clean
    Case("out-of-range setting", RUN + ["--penetration", "1.5"], 2,
         r"^error: traffic\.penetration = 1\.5 is out of range: expected a number in \[0\.0, 1\.0\]$", "absent"),
    Case("wrong-type setting", RUN + ["--set", "sumo.duration_s=abc"], 2,
         r"^error: sumo\.duration_s = 'abc' is not allowed: expected a finite number", "absent"),
    Case("unknown key", RUN + ["--set", "sumo.bogus=1"], 2, r"^error: unknown key 'sumo\.bogus'; keys allowed in \[sumo\]",
         "absent", subprocess=True),
    Case("malformed TOML", ["run", "{tmp}/sc", "--out", "{out}"], 2, r"^error: .*scenario\.toml: not valid TOML", "absent",
         setup=_write("sc/scenario.toml", b"seed = = 1\n")),
    Case("missing data folder", RUN, 2, r"^error: OSM file for network 'plymouth' not found: .*set ICL_SUMO_DATA", "absent",
         setup=_env(ICL_SUMO_DATA="{tmp}/nodata")),
    Case("ephemeris does not cover the time", RUN + ["--set", "gnss.start_utc=2030-01-01T00:00:00Z"], 2,
         r"^error: brdc2800\.15n has no valid orbits for 2030-01-01T00:00:00Z \(it covers .*\)", "absent"),
    Case("bad ephemeris file", RUN + ["--set", "gnss.ephemeris_file=gnss/brdc2800.15n"], 2,
         r"^error: cannot read RINEX navigation file .*brdc2800\.15n", "absent",
         setup=_bad_data_file("gnss/brdc2800.15n", b"this is not RINEX\n" * 5)),
    Case("bad OSM file", RUN, 2, r"^error: netconvert failed for network 'plymouth'", "absent",
         setup=_bad_data_file("osm/plymouth_murfin.osm", b"<osm><node id='1' lat='x'/>"),
         check=_no_temporary_cache_entries),
    Case("bad command line", RUN + ["--seed", "abc"], 2,
         r"^error: argument --seed: invalid int value: 'abc' \(see: python -m icl_sumo run --help\)$", "absent",
         subprocess=True),
    Case("Ctrl-C during the run", LONG, 130, r"^interrupted: the results written so far are kept", "interrupted",
         signals=((signal.SIGINT, _vehicles_grow()),), check=_summary_kept),
    Case("Ctrl-C during the warm-up", LONG + ["--set", "sumo.warmup_s=4000", "--set", "sumo.warmup_step_length_s=0.01"],
         130, r"^interrupted$", "absent", signals=((signal.SIGINT, _warmup_running),),
         check=_no_temporary_cache_entries),
    Case("interrupted sweep resumed", SWEEP + ["--seeds", "1,2"], 0, r"^1 of 2 runs already complete; running 1$",
         "sweep", setup=_both(_sweep_first(), _mark_interrupted("pen1_seed2")), check=_resumed),
    Case("largest seed", RUN + ["--seed", str(2**63 - 1)], 0, r"^results in ", "complete"),
    # --- 1: a resumed sweep with other settings
    Case("sweep resumed with other settings", SWEEP + ["--seeds", "1,2", "--duration", "2", "--set",
                                                       "estimation.n_particles=50"], 2,
         r"^error: .* holds 2 complete run\(s\) made with other settings than requested \(pen1_seed1: "
         r"estimation\.n_particles: 200 there, 50 requested; sumo\.duration_s: 1\.0 there, 2\.0 requested\); "
         r"to start afresh choose another --out or remove ", "unchanged", setup=_sweep_first()),
    # --- 2: broken cache entries are found, rebuilt and named
    Case("lane map truncated", RUN + ["--set", 'estimation.mechanisms=["raw","centralized"]'], 0,
         r"^cache: lane map .*lanes\.npz was corrupt \(1000 of \d+ bytes\); rebuilt$", "complete",
         setup=_truncate("lanemaps", "lanes.npz")),
    Case("network truncated", RUN, 0, r"^cache: network .*plymouth\.net\.xml was corrupt \(1000 of \d+ bytes\); rebuilt$",
         "complete", setup=_truncate("networks", "plymouth.net.xml")),
    Case("network edited (same size)", RUN, 0,
         r"^cache: network .*plymouth\.net\.xml was corrupt \(content differs from its SHA-256\); rebuilt$", "complete",
         setup=_flip_byte("networks", "plymouth.net.xml")),
    Case("network build repairs a truncated net", ["network", "build", "plymouth"], 0,
         r"^cache: network .* was corrupt \(1000 of \d+ bytes\); rebuilt$", "absent",
         setup=_truncate("networks", "plymouth.net.xml"), check=_net_verifies),
    Case("warm-up state truncated", RUN, 0, r"^cache: warm-up state .*state\.xml\.gz was corrupt \(\d+ of \d+ bytes\); rebuilt$",
         "complete", setup=_truncate("states", "state.xml.gz", 300)),
    Case("route file truncated", RUN, 0,
         r"^cache: stationary route file .*stationary\.rou\.xml was corrupt \(500 of \d+ bytes\); rebuilt$", "complete",
         setup=_truncate("routes", "stationary.rou.xml", 500)),
    Case("checksum file deleted", RUN, 0, r"^cache: network .* was corrupt \(no checksum file\); rebuilt$", "complete",
         setup=lambda ctx: _entry(ctx, "networks", "plymouth.net.xml.sha256").unlink()),
    # --- 3: runs that cannot produce a fix
    Case("no satellites above the mask", RUN + ["--set", "gnss.start_utc=2015-10-08T01:00:00Z"], 2,
         r"^error: gnss\.start_utc = 2015-10-08T01:00:00Z: only 0 healthy satellite\(s\) of brdc2800\.15n above the 10 deg "
         r"elevation mask at t = 0 s of the run .* a fix needs 4", "absent"),
    Case("three satellites above the mask", RUN + ["--set", "gnss.elevation_mask_deg=60"], 2,
         r"^error: .*only 3 healthy satellite\(s\) .* above the 60 deg elevation mask", "absent"),
    Case("infinite noise", RUN + ["--set", "gnss.noise_sigma_m=inf"], 2,
         r"^error: gnss\.noise_sigma_m = inf is not allowed: expected a finite number in \[0\.0, 30\.0\]$", "absent"),
    Case("NaN setting", RUN + ["--set", "sumo.duration_s=nan"], 2,
         r"^error: sumo\.duration_s = nan is not allowed: expected a finite number", "absent"),
    # --- 4: signals
    Case("SIGTERM during the run", LONG, 143, r"^interrupted: the results written so far are kept", "interrupted",
         signals=((signal.SIGTERM, _vehicles_grow()),), check=_summary_kept),
    Case("SIGTERM during the warm-up", LONG + ["--set", "sumo.warmup_s=4000", "--set", "sumo.warmup_step_length_s=0.01"],
         143, r"^interrupted$", "absent", signals=((signal.SIGTERM, _warmup_running),),
         check=_no_temporary_cache_entries),
    Case("second Ctrl-C while the summary and figures are made", LONG[:-2], 130,
         r"^interrupted: the results written so far are kept", "interrupted",
         signals=((signal.SIGINT, _vehicles_grow()), (signal.SIGINT, _printed("interrupted:"))), check=_summary_kept),
    # --- 5: a full disk
    Case("disk full during the run", LONG + ["--set", "output.figures=false"], 2,
         r"^error: no space left on the disk mounted at .*/small \(No space left on device.*\) while writing "
         r".*vehicles\.csv; free some space there or choose --out on another disk$", "failed", setup=_small_disk),
    # --- 6: filesystem errors
    Case("--out in a read-only folder", RUN, 2, r"^error: --out .*/ro/run: cannot create it, .*/ro is not writable", "absent",
         setup=_readonly_parent),
    Case("--out is a file (run)", RUN, 2, r"^error: --out .* is a file, not a folder; choose a new folder path$",
         "unchanged", setup=_out_is_file),
    Case("--out is a file (sweep)", SWEEP, 2, r"^error: --out .* is a file, not a folder; give a new folder or a sweep",
         "unchanged", setup=_out_is_file),
    Case("cache folder is a file", RUN, 2, r"^error: the cache folder .* \(ICL_SUMO_CACHE\) is a file, not a folder; "
         r"set ICL_SUMO_CACHE to a folder$", "absent",
         setup=_both(_write("cachefile", b"x"), _env(ICL_SUMO_CACHE="{tmp}/cachefile"))),
    Case("cache folder read-only", RUN, 2, r"^error: the cache folder .* \(ICL_SUMO_CACHE\) is not writable; set "
         r"ICL_SUMO_CACHE to a writable folder$", "absent", setup=_readonly_cache),
    Case("binary scenario.toml", ["run", "{tmp}/sc", "--out", "{out}"], 2,
         r"^error: .*scenario\.toml is not UTF-8 text \(byte 0x80 at offset 128\); a scenario is a TOML file", "absent",
         setup=_write("sc/scenario.toml", bytes(range(256)))),
    Case("scenario.toml in Latin-1", ["run", "{tmp}/sc", "--out", "{out}"], 2,
         r"^error: .*scenario\.toml is not UTF-8 text \(byte 0xe9 at offset \d+\)", "absent",
         setup=_write("sc/scenario.toml", LATIN1)),
    Case("scenario.toml of NUL bytes", ["run", "{tmp}/sc", "--out", "{out}"], 2, r"^error: .*: not valid TOML", "absent",
         setup=_write("sc/scenario.toml", b"\0" * 64)),
    # --- 7: names, places and paths
    Case("scenario name escapes runs/", ["run", CROSSROAD, "--no-progress", "--duration", "1", "--set",
                                         'scenario.name="../../evil"'], 2,
         r"^error: scenario\.name = '\.\./\.\./evil' is not allowed", "absent", check=_nothing_outside),
    Case("junction_lonlat with one number", RUN + ["--set", "stationary.junction_lonlat=[-83.72]"], 2,
         r"^error: stationary\.junction_lonlat = \[-83\.72\] is not allowed: expected two numbers", "absent"),
    Case("junction_lonlat at latitude 95", RUN + ["--set", "stationary.junction_lonlat=[-83.72, 95]"], 2,
         r"^error: stationary\.junction_lonlat = .*latitude 95\.0 is out of range", "absent"),
    Case("junction_lonlat far from the network", RUN + ["--set", "stationary.junction_lonlat=[-83.60, 42.20]"], 2,
         r"^error: stationary\.junction_lonlat = \[-83\.6, 42\.2\] is \d+ m from the nearest junction", "absent"),
    Case("network plot into a folder", ["network", "plot", "plymouth", "--out", "{tmp}/figs"], 0,
         r"^wrote .*/figs/plymouth\.png$", "absent", setup=lambda ctx: (ctx.tmp / "figs").mkdir(),
         check=_plot_written("figs/plymouth.png")),
    Case("network plot without extension", ["network", "plot", "plymouth", "--out", "{tmp}/netpic"], 0,
         r"^wrote .*/netpic\.png$", "absent", check=_plot_written("netpic.png")),
    Case("network plot onto an existing file", ["network", "plot", "plymouth", "--out", "{out}"], 2,
         r"^error: --out .*out\.png exists; choose another path, remove it, or pass --force to replace it$", "unchanged",
         setup=lambda ctx: setattr(ctx, "out", ctx.tmp / "out.png") or ctx.out.write_bytes(b"my figure")),
    Case("network plot, unknown extension", ["network", "plot", "plymouth", "--out", "{tmp}/p.xyz"], 2,
         r"^error: --out .*p\.xyz: unknown image type '\.xyz'; use one of .*\.png", "absent"),
    Case("sweep --seeds -1", SWEEP + ["--seeds", "-1"], 2,
         r"^error: seed = -1 is out of range: expected an integer in \[0, 9223372036854775807\]$", "absent"),
    Case("sweep --seeds repeated", SWEEP + ["--seeds", "1,1"], 2, r"^error: --seeds '1,1' lists 1 twice; give each once$",
         "absent"),
    Case("sweep without a grid", [a for a in SWEEP if a not in ("--penetration", "1.0")], 2,
         r"^error: sweep needs --penetration R1,R2,\.\.\. or --grid SECTION\.KEY=V1,V2,\.\.\. \(or both\)$", "absent"),
    Case("sweep --grid without values", SWEEP + ["--grid", "dsrc.max_range_m="], 2,
         r"^error: --grid dsrc\.max_range_m has no values; write --grid dsrc\.max_range_m=V1,V2,\.\.\.$", "absent"),
    Case("sweep --grid of an unknown setting", SWEEP + ["--grid", "dsrc.range=1,2"], 2, r"^error: unknown key 'dsrc\.range'", "absent"),
    Case("sweep --grid value out of range", SWEEP + ["--grid", "dsrc.max_range_m=-5,600"], 2,
         r"^error: dsrc\.max_range_m = -5(\.0)? is out of range", "absent"),
    Case("sweep --grid over the seed", SWEEP + ["--grid", "seed=1,2"], 2,
         r"^error: --grid seed=\.\.\. is not a setting to sweep; give the seeds with --seeds 1,2,3$", "absent"),
    Case("sweep --workers 0", SWEEP + ["--workers", "0"], 2,
         r"^error: argument --workers: 0 is not allowed: expected 1 or more", "absent"),
    Case("sweep --out is a run folder", SWEEP, 2, r"^error: --out .* is the folder of a single run", "unchanged",
         setup=_fake_run_folder),
    Case("sweep --out is an unrelated folder", SWEEP, 2, r"^error: --out .* is not a sweep folder \(it holds 'notes\.txt'",
         "unchanged", setup=_unrelated_folder),
    # --- 8: seeds above 2^53
    Case("seed above 2^53 kept exactly", ["show", CROSSROAD, "--seed", str(2**53 + 1)], 0, r"^seed = 9007199254740993$",
         "absent"),
    Case("seed above the largest", RUN + ["--seed", str(2**63)], 2,
         r"^error: seed = 9223372036854775808 is out of range: expected an integer in \[0, 9223372036854775807\]$",
         "absent"),
    # --- 9: SUMO's file lists and options
    Case("comma in the cache path", RUN, 2, r"^error: the cache folder .*a,b \(ICL_SUMO_CACHE\) has a comma in its path.* "
         r"set ICL_SUMO_CACHE to a folder whose path has no comma$", "absent", setup=_env(ICL_SUMO_CACHE="{tmp}/a,b")),
    Case("unknown SUMO option", RUN + ["--set", 'sumo.extra_args=["--bogus"]'], 2,
         r"^error: sumo\.extra_args = \['--bogus'\] is not accepted by SUMO .*No option with the name 'bogus'", "absent"),
    Case("bad SUMO option value (warm-up fails)", RUN + ["--set", 'sumo.extra_args=["--max-depart-delay","abc"]'], 2,
         r"^error: the SUMO warm-up failed \(Error: Invalid Number Format \(double\) abc\)", "absent",
         check=_no_temporary_cache_entries),
    Case("bad SUMO option value (SUMO does not start)", RUN + ["--set", "sumo.warmup_s=0", "--set",
                                                               'sumo.extra_args=["--max-depart-delay","abc"]'], 2,
         r"^error: SUMO did not start \(Invalid Number Format \(double\) abc\); fix: check sumo\.extra_args", "absent"),
    # --- 10: settings that used to crash a run or to be taken silently
    Case("PDR table distance beyond 100 km", RUN + ["--set", "dsrc.pdr_table=[[0,0.7],[1e300,0.1]]"], 2,
         r"^error: dsrc\.pdr_table distances \[0\.0, 1e\+300\] are not allowed: expected increasing distances in "
         r"\[0, 100000\] \[m\]$", "absent"),
    Case("PDR table of strings", RUN + ["--set", 'dsrc.pdr_table=[["a",0.7]]'], 2,
         r"^error: dsrc\.pdr_table\[0\]\[0\] \(distance_m\) = 'a' is not allowed: expected a list of \[distance_m, pdr\] "
         r"pairs of numbers, e\.g\. \[\[0, 0\.7\], \[150, 0\.7\], \[600, 0\.1\]\]$", "absent"),
    Case("PDR table with a bool and a quoted number", RUN + ["--set", 'dsrc.pdr_table=[[0,true],[100,"0.5"]]'], 2,
         r"^error: dsrc\.pdr_table\[0\]\[1\] \(pdr\) = True is not allowed: expected a list of \[distance_m, pdr\] pairs "
         r"of numbers", "absent"),
    Case("integer of 5000 digits (--set)", RUN + ["--set", "estimation.n_particles=" + "9" * 5000], 2,
         r"^error: estimation\.n_particles = <an integer of 5000 digits> is out of range: expected an integer in "
         r"\[2, 100000\]$", "absent"),
    Case("one particle for icl", RUN + ["--set", "icl.n_particles=1"], 2,
         r"^error: icl\.n_particles = 1: a particle filter needs at least 2 particles; fix: set 2 or more, or 0 for "
         r"estimation\.n_particles$", "absent"),
    Case("integer of 5000 digits (scenario.toml)", ["run", "{tmp}/sc", "--out", "{out}"], 2,
         r"^error: seed = <an integer of 5000 digits> is out of range: expected an integer in \[0, 9223372036854775807\]$",
         "absent", setup=_write("sc/scenario.toml", b"seed = " + b"9" * 5000 + b"\n")),
    Case("integer beyond the largest float", RUN + ["--set", "traffic.penetration=" + "9" * 400], 2,
         r"^error: traffic\.penetration = <an integer of 400 digits> is out of range: expected a number in \[0\.0, 1\.0\]$",
         "absent"),
    Case("mechanism listed twice", RUN + ["--set", 'estimation.mechanisms=["raw","icl","icl"]'], 2,
         r"^error: estimation\.mechanisms = \['raw', 'icl', 'icl'\] lists 'icl' twice; list each mechanism once$", "absent"),
    Case("raw listed twice", RUN + ["--set", 'estimation.mechanisms=["raw","raw"]'], 2,
         r"^error: estimation\.mechanisms = \['raw', 'raw'\] lists 'raw' twice; list each mechanism once$", "absent"),
    Case("one mechanism under two names", RUN + ["--set", 'estimation.mechanisms=["centralized","centralized:all"]'], 2,
         r"^error: estimation\.mechanisms = \['centralized', 'centralized:all'\] runs 'centralized:all' twice, as "
         r"'centralized' and 'centralized:all' \('centralized' takes centralized\.scope = 'all'\); list each mechanism "
         r"once$", "absent"),
    Case("receiver velocity sigma 1e10", RUN + ["--set", "gnss.receiver.init_vel_sigma_mps=1e10"], 2,
         r"^error: gnss\.receiver\.init_vel_sigma_mps = 10000000000\.0 is out of range: expected a number in "
         r"\[0\.0, 100\.0\]$", "absent"),
    Case("receiver noise 1e200", RUN + ["--set", "gnss.noise_sigma_m=1e200"], 2,
         r"^error: gnss\.noise_sigma_m = 1e\+200 is out of range: expected a number in \[0\.0, 30\.0\]$", "absent"),
    Case("satellite error 1e200", RUN + ["--set", "gnss.sat_clock_orbit_sigma_m=1e200"], 2,
         r"^error: gnss\.sat_clock_orbit_sigma_m = 1e\+200 is out of range: expected a number in \[0\.0, 100\.0\]$",
         "absent"),
    Case("every GNSS error at its upper bound", RUN + [
        "--set", 'estimation.mechanisms=["raw","centralized"]', "--set", "gnss.noise_sigma_m=30",
        "--set", "gnss.multipath_sigma_m=50", "--set", "gnss.sat_clock_orbit_sigma_m=100",
        "--set", "gnss.tropo_zenith_sigma_m=10", "--set", "gnss.gradient_sigma_m_per_km=10",
        "--set", "gnss.common_scale=10", "--set", "gnss.noncommon_scale=10", "--set", "gnss.iono_residual_fraction=2",
        "--set", "gnss.phase_noise_sigma_m=0.1", "--set", "gnss.rx_clock_h0=2e-17", "--set", "gnss.rx_clock_h_2=2e-18",
        "--set", "gnss.rx_clock_bias0_sigma_m=3e5", "--set", "gnss.rx_clock_drift0_sigma_mps=3000",
        "--set", "gnss.receiver.accel_psd_m2_s3=100", "--set", "gnss.receiver.clock_h0=2e-17",
        "--set", "gnss.receiver.clock_h_2=2e-18", "--set", "gnss.receiver.init_vel_sigma_mps=100",
        "--set", "gnss.receiver.init_drift_sigma_mps=3000"], 0, r"^results in ", "complete", check=_finite_estimates),
    Case("moved range key below the default effective range", RUN + ["--set", "estimation.range_m=100"], 0,
         r"^warning: estimation\.range_m is now dsrc\.max_range_m; the value 100 was taken over, and "
         r"dsrc\.effective_range_m is lowered from its default 150\.0 to 100 \(ER may not exceed MR\)", "complete"),
    Case("moved key in the file, its new key in --set", ["show", "{tmp}/sc", "--set", "dsrc.max_range_m=500"], 0,
         r"^warning: estimation\.range_m is now dsrc\.max_range_m; the value 1000\.0 in the scenario file is not used: "
         r"--set dsrc\.max_range_m=500 overrides it", "absent",
         setup=_write("sc/scenario.toml", b"[estimation]\nrange_m = 1000.0\n")),
    Case("moved key with a refused value", RUN + ["--set", "estimation.range_m=-3"], 2,
         r"^error: dsrc\.max_range_m = -3\.0 is out of range: expected a number in \[0\.0, 100000\.0\] "
         r"\(estimation\.range_m is now dsrc\.max_range_m: rename it, the old key goes in the next release\)$", "absent"),
]


# ----------------------------------------------------------------------------- running

# ----------------------------------------------------------------------------- issue 28's cases
HEADER_ONLY_RINEX = (
    b"     2.10           N: GPS NAV DATA                         RINEX VERSION / TYPE\n"
    b"                                                            END OF HEADER\n")


def _copy_network(name: str):
    """A copy of networks/plymouth at ``{tmp}/<name>`` (a network folder outside networks/)."""
    def setup(ctx: Ctx) -> None:
        shutil.copytree(PROJECT_ROOT / "networks" / "plymouth", ctx.tmp / name)
    return setup


def _nothing_built_outside(name: str):
    def check(ctx: Ctx) -> None:
        assert not list(ctx.tmp.glob(f"{name}*.net.xml")) and not (ctx.tmp / f"{name}.net.xml").exists()
        assert not [p for p in (ctx.cache / "networks").iterdir() if name in p.name]
    return check


def _out_loop(ctx: Ctx) -> None:
    (ctx.tmp / "loopA").symlink_to(ctx.tmp / "loopB")
    (ctx.tmp / "loopB").symlink_to(ctx.tmp / "loopA")
    ctx.out = ctx.tmp / "loopA"


def _bsm_with(column: str, value: str):
    """A data folder whose Safety Pilot CSV has ``value`` in ``column`` of its 10th row."""
    def setup(ctx: Ctx) -> None:
        d = _data_copy(ctx)
        src = data_dir() / "spmd" / "bsmp1_device1566_2trips.csv"
        table = pd.read_csv(src, dtype=str)
        table.loc[10, column] = value
        (d / "spmd" / src.name).unlink()
        table.to_csv(d / "spmd" / src.name, index=False)
    return setup


def _elapsed(seconds: float):
    """A trigger: true ``seconds`` after it is first asked (after the signal before it)."""
    start: list[float] = []

    def trigger(ctx: Ctx) -> bool:
        if not start:
            start.append(time.time())
        return time.time() - start[0] >= seconds
    return trigger


def _channel_written(ctx: Ctx) -> None:
    manifest = json.loads((ctx.out / "manifest.json").read_text())
    assert (ctx.out / "dsrc.csv").is_file() and "dsrc" in manifest and "unwritten" not in manifest, manifest


def _shows(pattern: str):
    def check(ctx: Ctx) -> None:
        assert any(re.search(pattern, line) for line in ctx.lines), ctx.lines
    return check


#: the crossroad with the Safety Pilot trip as its host: the trip is read before anything else of it is checked
HOST = RUN + ["--set", 'host.trajectory="spmd/bsmp1_device1566_2trips.csv"', "--set", "host.trip_id=1158355"]


def _entry_replaced_by_file(ctx: Ctx) -> None:
    folder = _entry(ctx, "networks", "plymouth.net.xml").parent
    shutil.rmtree(folder)
    folder.write_text("not a folder\n")

CASES += [
    # --- 11: paths from settings stay inside their folders (issue 28)
    Case("network build of a folder outside networks/", ["network", "build", "{tmp}/evilnet"], 2,
         r"^error: network name = '.*/evilnet' is not allowed: expected a network folder under networks/", "absent",
         setup=_copy_network("evilnet"), check=_nothing_built_outside("evilnet")),
    Case("network build with ../", ["network", "build", "../../../tmp/evilnet"], 2,
         r"^error: network name = '\.\./\.\./\.\./tmp/evilnet' is not allowed", "absent"),
    Case("network.name with ../ in a run", RUN + ["--set", 'network.name="../networks/plymouth"'], 2,
         r"^error: network\.name = '\.\./networks/plymouth' is not allowed: expected a network folder", "absent"),
    Case("ephemeris file outside the data folder", RUN + ["--set", 'gnss.ephemeris_file="../data/gnss/brdc2800.15n"'],
         2, r"^error: gnss\.ephemeris_file = '\.\./data/gnss/brdc2800\.15n' is not allowed: '\.\.' leads out of the "
         r"data folder", "absent"),
    Case("ephemeris file as an absolute path", RUN + ["--set", 'gnss.ephemeris_file="/etc/hostname"'], 2,
         r"^error: gnss\.ephemeris_file = '/etc/hostname' is not allowed: it is an absolute path", "absent"),
    Case("--out a loop of symbolic links", RUN, 2, r"^error: --out .*loopA is a loop of symbolic links", "absent",
         setup=_out_loop),
    # --- 12: a section given as a table is merged, never a reset
    Case("--set of a section as a table merges", ["show", CROSSROAD, "--set", "sumo={{duration_s=5.0}}"], 0,
         r"^warmup_s = 1\.0$", "absent", check=_shows(r"^duration_s = 5\.0$"), subprocess=True),
    Case("--set of an empty section", ["show", CROSSROAD, "--set", "stationary={{}}"], 2,
         r"^error: --set 'stationary=\{\}' sets no key; a section is merged key by key, never replaced", "absent"),
    Case("a nested list in a setting", RUN + ["--set", 'estimation.mechanisms=[["raw"]]'], 2,
         r'^error: estimation\.mechanisms\[0\] = \["raw"\] is not allowed: a list where one of .* belongs', "absent"),
    Case("scenario.toml with a UTF-8 BOM", ["show", "{tmp}/sc"], 0, r"^seed = 7$", "absent",
         setup=_write("sc/scenario.toml", b"\xef\xbb\xbfseed = 7\n")),
    # --- 13: runs that measure nothing
    Case("duration 0", RUN[:-6] + ["--duration", "0", "--set", RAW], 2,
         r"^error: sumo\.duration_s = 0 measures nothing: it is shorter than one SUMO step", "absent"),
    Case("penetration 0 without a host", RUN + ["--penetration", "0"], 2,
         r"^error: traffic\.penetration = 0 connects no vehicle", "absent"),
    Case("no vehicle ever connected", RUN + ["--penetration", "0.01"], 2,
         r"^error: the run recorded nothing: no connected vehicle in its 1 s", "empty"),
    # --- 14: files of any shape
    Case("RINEX file with a header only", RUN, 2, r"^error: .*brdc2800\.15n holds no GPS ephemeris record", "absent",
         setup=_bad_data_file("gnss/brdc2800.15n", HEADER_ONLY_RINEX)),
    Case("Safety Pilot CSV with a text GenTime", HOST, 2,
         r"^error: host\.trajectory: the BSM CSV .*: column GenTime holds 'soon' in data row 11, not a number", "absent",
         setup=_bsm_with("GenTime", "soon")),
    Case("Safety Pilot CSV with a text FileId", HOST, 2,
         r"^error: host\.trajectory: the BSM CSV .*: column FileId holds 'x' in data row 11, not a number", "absent",
         setup=_bsm_with("FileId", "x")),
    Case("cache entry replaced by a file", RUN, 0,
         r"^cache: network .*plymouth\.net\.xml was corrupt \(its folder is a file or a broken link\); rebuilt$",
         "complete", setup=lambda ctx: _entry_replaced_by_file(ctx)),
    Case("a cache folder of one kind replaced by a file", RUN, 0,
         r"^cache: .*/states was a file, not a folder; removed it \(what it held is rebuilt\)$", "complete",
         setup=lambda ctx: (shutil.rmtree(ctx.cache / "states"), (ctx.cache / "states").write_text("x"))),
    # --- 15: signals in the loop's closing
    Case("three Ctrl-C 0.3 s apart", LONG[:-2], 130, r"^interrupted: the results written so far are kept",
         "interrupted", signals=((signal.SIGINT, _vehicles_grow()), (signal.SIGINT, _elapsed(0.3)),
                                 (signal.SIGINT, _elapsed(0.3))), check=_channel_written),
]



def _cli(ctx: Ctx, argv: list[str], **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "icl_sumo", *argv], cwd=ctx.work, env=ctx.env,
                          capture_output=True, text=True, timeout=180, **kw)


@pytest.fixture(scope="module")
def prepared_cache(tmp_path_factory):
    """A cache holding everything the crossroad needs (made by one short run)."""
    cache = tmp_path_factory.mktemp("fault_cache")
    env = {**os.environ, "ICL_SUMO_CACHE": str(cache), "PYTHONPATH": str(PROJECT_ROOT), "MPLBACKEND": "Agg"}
    out = tmp_path_factory.mktemp("fault_prep") / "run"
    subprocess.run([sys.executable, "-m", "icl_sumo", "run", CROSSROAD, "--out", str(out), "--no-progress",
                    "--duration", "1", "--set", 'estimation.mechanisms=["raw","centralized"]',
                    "--set", "output.figures=false"], env=env, check=True, capture_output=True, cwd=PROJECT_ROOT)
    return cache


def _ctx(tmp_path: Path, prepared_cache: Path) -> Ctx:
    cache = tmp_path / "cache"
    shutil.copytree(prepared_cache, cache)
    work = tmp_path / "work"
    work.mkdir()
    env = {**os.environ, "ICL_SUMO_CACHE": str(cache), "PYTHONPATH": str(PROJECT_ROOT), "MPLBACKEND": "Agg",
           "PYTHONUNBUFFERED": "1"}
    env.pop("ICL_SUMO_DATA", None)
    return Ctx(tmp_path, work, tmp_path / "out", cache, env)


def _run_case(ctx: Ctx, case: Case) -> tuple[int, list[str], str]:
    argv = [a.format(out=ctx.out, tmp=ctx.tmp) for a in case.argv]
    env = {k: v for k, v in ctx.env.items() if not k.startswith("_")}
    proc = subprocess.Popen([sys.executable, "-m", "icl_sumo", *argv], cwd=ctx.work, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stderr_parts: list[str] = []

    def pump(stream, sink):
        for line in stream:
            sink.append(line.rstrip("\n"))

    threads = [threading.Thread(target=pump, args=(proc.stdout, ctx.lines), daemon=True),
               threading.Thread(target=pump, args=(proc.stderr, stderr_parts), daemon=True)]
    for t in threads:
        t.start()
    for signum, trigger in case.signals:
        deadline = time.time() + 90
        while time.time() < deadline and proc.poll() is None and not trigger(ctx):
            time.sleep(0.05)
        assert proc.poll() is None, f"the command ended before the signal: {stderr_parts}"
        proc.send_signal(signum)
    try:
        rc = proc.wait(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    for t in threads:
        t.join(timeout=10)
    ctx.lines.extend(stderr_parts)
    return rc, ctx.lines, "\n".join(stderr_parts)


def _check_folder(ctx: Ctx, state: str) -> None:
    out = ctx.out
    if state == "absent":
        assert not out.exists(), sorted(_files(out))
    elif state == "unchanged":
        assert _files(out) == ctx.before
    elif state in ("complete", "interrupted", "failed"):
        manifest = json.loads((out / "manifest.json").read_text())
        assert manifest["status"] == state, manifest
        data = (out / "vehicles.csv").read_bytes()
        assert data.endswith(b"\n")
        table = pd.read_csv(out / "vehicles.csv")  # whole lines: every row has every column
        assert len(table) > 0 and table["t_s"].notna().all()
        left = [p.name for p in out.iterdir() if p.name.endswith(".tmp") or p.name.startswith(".")]
        assert not left, left
        if state == "failed":
            assert "error" in manifest
    elif state == "empty":  # ran, recorded nothing: the manifest says so, no summary pretends otherwise
        manifest = json.loads((out / "manifest.json").read_text())
        assert manifest["status"] == "empty" and "recorded nothing" in manifest["error"], manifest
        assert not (out / "summary.csv").exists()
    elif state == "sweep":
        assert (out / "sweep_summary.csv").exists()
    else:  # pragma: no cover
        raise AssertionError(f"unknown folder state {state}")


def _run_in_process(ctx: Ctx, case: Case, monkeypatch, capsys) -> tuple[int, list[str], str]:
    """The same command through ``main()`` in this process (no interpreter start-up)."""
    from icl_sumo.cli import main

    argv = [a.format(out=ctx.out, tmp=ctx.tmp) for a in case.argv]
    for key in ("ICL_SUMO_CACHE", "ICL_SUMO_DATA"):
        if key in ctx.env:
            monkeypatch.setenv(key, ctx.env[key])
        else:
            monkeypatch.delenv(key, raising=False)
    monkeypatch.chdir(ctx.work)
    capsys.readouterr()
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse
        rc = exc.code
    captured = capsys.readouterr()
    lines = captured.out.splitlines() + captured.err.splitlines()
    return rc, lines, captured.err


#: Cases that start SUMO or netconvert (a run, a warm-up, a network build or plot) though
#: they go through main() in this process: with the signal and subprocess cases they are
#: ``slow`` (``python -m pytest`` runs them; ``-m "not slow"`` leaves them out).
RUNS_SUMO = {
    "interrupted sweep resumed", "sweep resumed with other settings",
    "lane map truncated", "network truncated", "network edited (same size)", "network build repairs a truncated net",
    "warm-up state truncated", "route file truncated", "checksum file deleted", "cache entry replaced by a file",
    "a cache folder of one kind replaced by a file", "bad OSM file",
    "bad SUMO option value (warm-up fails)", "bad SUMO option value (SUMO does not start)", "unknown SUMO option",
    "no vehicle ever connected", "every GNSS error at its upper bound", "disk full during the run",
    "moved range key below the default effective range",
    "network plot into a folder", "network plot without extension",
}
#: The default suite keeps one full short run and one Ctrl-C of a run (a subprocess) of those.
DEFAULT_SUITE = {"largest seed", "Ctrl-C during the run"}


def _params(cases):
    """The table as pytest parameters: a case that runs SUMO, runs in a subprocess or sends
    a signal is marked ``slow`` unless it is one of :data:`DEFAULT_SUITE`."""
    def slow(c):
        return c.id not in DEFAULT_SUITE and bool(c.signals or c.subprocess or c.id in RUNS_SUMO)
    return [pytest.param(c, id=c.id, marks=pytest.mark.slow) if slow(c) else pytest.param(c, id=c.id) for c in cases]


def test_the_slow_and_default_lists_name_cases_of_the_table():
    ids = {c.id for c in CASES}
    assert len(ids) == len(CASES)  # ids are unique
    assert RUNS_SUMO <= ids and DEFAULT_SUITE <= ids, (RUNS_SUMO | DEFAULT_SUITE) - ids


@pytest.mark.parametrize("case", _params(CASES))
def test_cli_fault(case: Case, tmp_path, prepared_cache, monkeypatch, capsys):
    ctx = _ctx(tmp_path, prepared_cache)
    try:
        if case.setup is not None:
            case.setup(ctx)
        ctx.before = _files(ctx.out)
        if case.signals or case.subprocess:
            rc, lines, stderr = _run_case(ctx, case)
        else:
            rc, lines, stderr = _run_in_process(ctx, case, monkeypatch, capsys)
        assert "Traceback" not in stderr, stderr
        assert rc == case.rc, "\n".join(lines)
        assert any(re.search(case.line, line) for line in lines), "\n".join(lines)
        if rc == 2:  # a user error is one line on stderr
            err_lines = [l for l in stderr.splitlines() if l.strip()]
            assert len(err_lines) == 1 and err_lines[0].startswith("error: "), stderr
        _check_folder(ctx, case.after)
        if case.check is not None:
            case.check(ctx)
    finally:
        for mount in ctx.env.get("_MOUNTS", "").split():
            subprocess.run(["umount", mount], capture_output=True)


@pytest.mark.slow
def test_concurrent_runs_on_one_empty_cache_agree_byte_for_byte(tmp_path):
    """Two runs at once on an empty cache: both build (or wait for) the same entries, both
    complete, and their tables are byte-identical (also to a third, later rerun)."""
    cache = tmp_path / "cache"
    env = {**os.environ, "ICL_SUMO_CACHE": str(cache), "PYTHONPATH": str(PROJECT_ROOT), "MPLBACKEND": "Agg"}
    cmds = [[sys.executable, "-m", "icl_sumo", *[str(tmp_path / n) if a == "{out}" else a for a in RUN]] for n in "abc"]
    procs = [subprocess.Popen(c, env=env, cwd=PROJECT_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for c in cmds[:2]]
    results = [p.communicate(timeout=180) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], results
    assert all("Traceback" not in err and "corrupt" not in err for _out, err in results)
    third = subprocess.run(cmds[2], env=env, cwd=PROJECT_ROOT, capture_output=True, text=True, timeout=180)
    assert third.returncode == 0, third.stderr
    a, b, c = ((tmp_path / n / "vehicles.csv").read_bytes() for n in "abc")
    assert a == b == c
    for n in "abc":
        assert json.loads((tmp_path / n / "manifest.json").read_text())["status"] == "complete"
    assert not [p for p in cache.rglob("*") if p.name.endswith((".tmp", ".broken"))]
