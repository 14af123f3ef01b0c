"""Command line: argparse subcommands only, no logic; each calls the Python API (:mod:`icl_sumo.api`).

Every user error (IclError, and a bad command line) is printed as one line on stderr with
exit code 2, without a traceback; Ctrl-C exits with 130 and SIGTERM with 143, after the run
has flagged its outputs as incomplete. docs/faults.md lists what is checked.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings
from pathlib import Path

from .errors import ConfigError, IclError
from .experiment.interrupts import exit_code, sigterm_raises


class _Parser(argparse.ArgumentParser):
    """argparse, with a bad command line reported as one line (exit code 2)."""

    def error(self, message: str):
        self.exit(2, f"error: {message} (see: {self.prog} --help)\n")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is not allowed: expected 1 or more (1 runs the grid in this process)")
    return value


def _add_run_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario folder (with scenario.toml), e.g. scenarios/rush_hour")
    p.add_argument("--seed", type=int, help="root seed of the run (overrides seed)")
    p.add_argument("--duration", type=float, metavar="S", help="measured seconds (overrides sumo.duration_s)")
    p.add_argument("--penetration", type=float, metavar="R", help="share of connected vehicles (traffic.penetration)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override any scenario field, e.g. --set estimation.n_particles=300 (repeatable)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m icl_sumo", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("run", help="run a scenario and write its results")
    _add_run_options(p)
    p.add_argument("--out", type=Path, help="run folder (default: a new folder under runs/)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")

    p = sub.add_parser("sweep", help="run a scenario over a grid of settings (penetration rates, ...) x seeds, in parallel")
    p.add_argument("scenario", help="scenario folder, e.g. scenarios/rush_hour")
    p.add_argument("--penetration", metavar="R1,R2,...", help="penetration rates, e.g. 0.1,0.3,0.5")
    p.add_argument("--grid", action="append", default=[], metavar="SECTION.KEY=V1,V2,...",
                   help="a setting and its values (repeatable: the grid is the product), e.g. dsrc.max_range_m=300,600")
    p.add_argument("--seeds", default="1", metavar="S1,S2,...", help="root seeds (default 1)")
    p.add_argument("--duration", type=float, metavar="S", help="measured seconds of each run")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="scenario override (repeatable)")
    p.add_argument("--out", type=Path, required=True, help="sweep folder (re-running resumes it)")
    p.add_argument("--workers", type=_positive_int, default=2, help="local worker processes (1: run in this process)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="dask.distributed scheduler address for a cluster")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")

    p = sub.add_parser("study", help="run a named study (studies/<name>.toml) and write its table and figure")
    p.add_argument("study", help="study file or name, e.g. studies/ring4 (studies/ring4.toml)")
    p.add_argument("--seeds", metavar="S1,S2,...", help="root seeds (default: the study's)")
    p.add_argument("--duration", type=float, metavar="S", help="measured seconds of each run (default: the study's)")
    p.add_argument("--grid", action="append", default=[], metavar="SECTION.KEY=V1,V2,...",
                   help="replace the values of one of the study's grid settings (repeatable)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="scenario override for every run of the study (repeatable)")
    p.add_argument("--out", type=Path, help="study folder (default: runs/study_<name>; re-running resumes it)")
    p.add_argument("--workers", type=_positive_int, default=2, help="local worker processes (1: run in this process)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="dask.distributed scheduler address for a cluster")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")

    p = sub.add_parser("report", help="turn a run, sweep or study folder into one self-contained report.html")
    p.add_argument("folder", type=Path, help="a run, sweep or study folder")
    p.add_argument("--out", type=Path, help="report file (default: <folder>/report.html)")

    p = sub.add_parser("show", help="print a scenario's fully resolved settings (TOML)")
    _add_run_options(p)

    p = sub.add_parser("network", help="build, describe or draw a SUMO network")
    nsub = p.add_subparsers(dest="network_command", required=True, parser_class=_Parser)
    q = nsub.add_parser("build", help="build the network from OSM (cached)")
    q.add_argument("name", help="network folder under networks/, e.g. annarbor")
    q = nsub.add_parser("info", help="edges, lanes, lane-km, bounding box, projection")
    q.add_argument("name")
    q.add_argument("--json", action="store_true", help="machine-readable output")
    q = nsub.add_parser("plot", help="draw the network's lanes to a PNG")
    q.add_argument("name")
    q.add_argument("--out", type=Path, help="image path (.png, .pdf, .svg, ...; default: <name>.png; a folder: <folder>/<name>.png)")
    q.add_argument("--force", action="store_true", help="replace an existing image file")
    nsub.add_parser("list", help="the networks this project defines")
    return parser


def _cmd_run(args) -> int:
    from .api import run

    result = run(args.scenario, args.out, seed=args.seed, duration_s=args.duration, penetration=args.penetration,
                 overrides=args.set, progress=not args.no_progress)
    print(f"results in {result.folder}")
    return 0


def _cmd_sweep(args) -> int:
    from .api import sweep
    from .experiment.sweep import parse_floats, parse_grid, parse_ints

    if args.penetration is None and not args.grid:
        raise ConfigError("sweep needs --penetration R1,R2,... or --grid SECTION.KEY=V1,V2,... (or both)")
    pens = parse_floats(args.penetration, "--penetration") if args.penetration is not None else []
    result = sweep(args.scenario, args.out, penetration=pens, grid=parse_grid(args.grid),
                   seeds=parse_ints(args.seeds, "--seeds"), duration_s=args.duration, overrides=args.set,
                   workers=args.workers, scheduler=args.scheduler, progress=not args.no_progress)
    if not result.summary.empty:
        print(result.markdown, end="")
    print(f"results in {args.out}")
    return 0


def _cmd_study(args) -> int:
    from .api import study
    from .experiment.sweep import parse_grid, parse_ints

    result = study(args.study, args.out, seeds=parse_ints(args.seeds, "--seeds") if args.seeds is not None else None,
                   duration_s=args.duration, grid=parse_grid(args.grid), overrides=args.set, workers=args.workers,
                   scheduler=args.scheduler, progress=not args.no_progress)
    print(result.markdown, end="")
    print(f"results in {result.folder}")
    return 0


def _cmd_report(args) -> int:
    from .api import write_report

    print(f"wrote {write_report(args.folder, args.out)}")
    return 0


def _cmd_show(args) -> int:
    import tomli_w

    from .api import load_scenario
    from .scenario import scenario_to_dict

    scenario = load_scenario(args.scenario, args.set, seed=args.seed, duration_s=args.duration,
                             penetration=args.penetration)
    print(tomli_w.dumps(scenario_to_dict(scenario)), end="")
    return 0


def _plot_path(args) -> Path:
    """Where ``network plot`` writes, checked before the network is built."""
    from .network.info import plot_formats

    out = args.out if args.out is not None else Path(f"{args.name}.png")
    if out.is_dir():
        out = out / f"{args.name}.png"
    elif not out.suffix:
        out = out.with_name(out.name + ".png")
    ext = out.suffix[1:].lower()
    formats = plot_formats()
    if ext not in formats:
        raise ConfigError(f"--out {out}: unknown image type '.{ext}'; use one of {', '.join('.' + f for f in formats)}")
    if out.exists() and not args.force:
        raise IclError(f"--out {out} exists; choose another path, remove it, or pass --force to replace it")
    folder = out.parent if str(out.parent) else Path(".")
    anc = folder
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir() or not os.access(anc, os.W_OK | os.X_OK):
        raise IclError(f"--out {out}: cannot write in {anc} (not a writable folder); choose another path")
    return out


def _cmd_network(args) -> int:
    from .network.build import ensure_network, list_networks
    from .network.info import network_info, plot_network

    if args.network_command == "list":
        print("\n".join(list_networks()))
        return 0
    out = _plot_path(args) if args.network_command == "plot" else None
    net = ensure_network(args.name)
    if args.network_command == "build":
        print(net)
    elif args.network_command == "info":
        info = network_info(net)
        if args.json:
            print(json.dumps(info, indent=2, default=str))
        else:
            for k, v in info.items():
                print(f"{k:>22}: {v}")
    elif args.network_command == "plot":
        try:
            written = plot_network(net, out)
        except OSError as exc:
            from .experiment.record import write_error

            raise write_error(out, exc) from exc
        print(f"wrote {written}")
    return 0


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings of the tool (moved scenario keys, ...) as one line on stderr."""
    print(f"warning: {message}", file=sys.stderr if file is None else file)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    handlers = {"run": _cmd_run, "sweep": _cmd_sweep, "study": _cmd_study, "report": _cmd_report, "show": _cmd_show,
                "network": _cmd_network}
    try:
        with sigterm_raises(), warnings.catch_warnings():  # SIGTERM stops a run like Ctrl-C, exit 143
            warnings.showwarning = _one_line_warning
            return handlers[args.command](args)
    except IclError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        print("interrupted", file=sys.stderr)
        return exit_code(exc)


if __name__ == "__main__":
    sys.exit(main())
