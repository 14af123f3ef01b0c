"""The import layers of the package: no upward import, no import cycle, every folder placed.

The layers follow the data flow, ground first (docs/architecture.md, "Layers"). A module
may import from its own layer or any layer below; an import from a higher layer is
"upward". Every import counts, also one inside a function (a lazy import is still a
dependency). A top-level module or folder of the package missing from :data:`LAYERS` is
"unplaced", so the list is kept current with the code.

Besides the test, ``python tests/test_layers.py [PACKAGE_DIR]`` prints the report.
"""

from __future__ import annotations

import ast
import sys
from dataclasses import dataclass
from pathlib import Path

#: Ground first; the top-level modules and folders of ``icl_sumo`` in each layer.
LAYERS: list[set[str]] = [
    {"errors", "config", "settings", "keyed_random", "constants"},  # ground: no project imports
    {"network"},                       # lanes, geometry, coordinates
    {"traffic", "gnss", "truth"},      # what the world does: SUMO and replayed truth, satellites and errors
    {"comms"},                         # who hears whom
    {"estimation"},                    # what vehicles infer from what they observed and heard
    {"report"},                        # summaries and figures of outputs
    {"scenario"},                      # the settings tree of a run
    {"experiment"},                    # the loop, runs, sweeps, studies, synthetic scenarios
    {"api"},                           # the Python surface for notebooks and scripts
    {"cli", "__main__"},               # the command line, a thin layer over the API
]


@dataclass
class LayerReport:
    """What :func:`check_layers` found: ``upward`` (importer, imported) pairs, ``cycles``
    (each a list of modules, first == last) and the ``unplaced`` top-level names."""

    modules: int
    upward: list[tuple[str, str]]
    cycles: list[list[str]]
    unplaced: set[str]

    def text(self) -> str:
        lines = [f"{self.modules} modules; {len(self.upward)} upward imports; {len(self.cycles)} import cycles; "
                 f"unplaced: {sorted(self.unplaced) or 'none'}"]
        lines += [f"  upward: {m} imports {t}" for m, t in sorted(self.upward)]
        lines += ["  cycle: " + " -> ".join(c) for c in self.cycles]
        return "\n".join(lines)


def _top(mod: str) -> str:
    """``icl_sumo.estimation.rbpf`` -> ``estimation``; the package itself -> ''."""
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else ""


def layer_of(mod: str, layers: list[set[str]] = LAYERS) -> int | None:
    top = _top(mod)
    for i, names in enumerate(layers):
        if top in names:
            return i
    return None


def _modules(root: Path) -> dict[str, Path]:
    mods = {}
    for p in sorted(root.rglob("*.py")):
        rel = p.relative_to(root.parent).with_suffix("")
        mods[".".join(rel.parts[:-1] if p.name == "__init__.py" else rel.parts)] = p
    return mods


def _imports(path: Path, mod: str, pkg: str, mods: dict[str, Path]) -> set[str]:
    """The package modules ``mod`` imports (``from .x import y`` counts ``x.y`` when that is a module)."""
    out: set[str] = set()
    base = mod.split(".") + (["__init__"] if path.name == "__init__.py" else [])
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == pkg}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                name = ".".join(base[: len(base) - node.level] + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            if name.split(".")[0] != pkg:
                continue
            subs = {f"{name}.{a.name}" for a in node.names if f"{name}.{a.name}" in mods}
            out |= subs if subs and len(subs) == len(node.names) else subs | {name}
    return out


def _resolve(target: str, mods: dict[str, Path]) -> str:
    """The longest module name ``target`` starts with ('' if none)."""
    while target and target not in mods:
        target = target.rsplit(".", 1)[0] if "." in target else ""
    return target


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    cycles: list[list[str]] = []
    seen: set[tuple[str, ...]] = set()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(u: str) -> None:
        state[u] = 1
        stack.append(u)
        for v in sorted(graph.get(u, ())):
            if state.get(v) == 1:
                cyc = stack[stack.index(v):]
                k = cyc.index(min(cyc))
                key = tuple(cyc[k:] + cyc[:k])
                if key not in seen:
                    seen.add(key)
                    cycles.append([*key, key[0]])
            elif v not in state:
                visit(v)
        stack.pop()
        state[u] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    return cycles


def check_layers(root: Path, layers: list[set[str]] = LAYERS) -> LayerReport:
    """Upward imports, import cycles and unplaced names of the package folder ``root``."""
    root = Path(root)
    pkg = root.name
    mods = _modules(root)
    graph = {m: {_resolve(t, mods) for t in _imports(p, m, pkg, mods)} - {"", m, pkg} for m, p in mods.items()}
    upward, unplaced = [], set()
    for m, targets in graph.items():
        if m == pkg:  # the package's __init__: lazy re-exports of the API, above everything
            continue
        lm = layer_of(m, layers)
        if lm is None:
            unplaced.add(_top(m))
            continue
        for t in targets:
            lt = layer_of(t, layers)
            if lt is not None and lt > lm:
                upward.append((m, t))
    return LayerReport(len(mods), sorted(upward), _cycles(graph), unplaced)


PACKAGE = Path(__file__).resolve().parent.parent / "icl_sumo"


def test_package_has_no_upward_import_no_cycle_and_every_folder_placed():
    report = check_layers(PACKAGE)
    assert report.modules > 50
    assert (report.upward, report.cycles, report.unplaced) == ([], [], set()), report.text()


def _write(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text, encoding="utf-8")


def test_checker_reports_an_upward_import_a_cycle_and_an_unplaced_folder(tmp_path):
    pkg = tmp_path / "icl_sumo"
    _write(pkg, {
        "__init__.py": "",
        "errors.py": "def f():\n    from .cli import main  # upward, even lazily\n",
        "cli.py": "def main():\n    pass\n",
        "network/__init__.py": "",
        "network/a.py": "from .b import g\n",
        "network/b.py": "import icl_sumo.network.a\n\ndef g():\n    pass\n",
        "network/c.py": "from icl_sumo.errors import f\nfrom . import a\n",  # downward and sideways: fine
        "elsewhere/__init__.py": "from ..network import c\n",
    })
    report = check_layers(pkg)
    assert report.upward == [("icl_sumo.errors", "icl_sumo.cli")], report.text()
    assert report.cycles == [["icl_sumo.network.a", "icl_sumo.network.b", "icl_sumo.network.a"]], report.text()
    assert report.unplaced == {"elsewhere"}
    assert "1 upward imports; 1 import cycles; unplaced: ['elsewhere']" in report.text()


def test_checker_finds_a_cycle_through_layers_and_submodules_named_in_from_imports(tmp_path):
    pkg = tmp_path / "icl_sumo"
    _write(pkg, {
        "__init__.py": "",
        "experiment/__init__.py": "",
        "experiment/run.py": "from ..report import plots\n",
        "report/__init__.py": "",
        "report/plots.py": "def draw():\n    from ..experiment.run import x\n",
    })
    report = check_layers(pkg)
    assert report.upward == [("icl_sumo.report.plots", "icl_sumo.experiment.run")]
    assert report.cycles == [["icl_sumo.experiment.run", "icl_sumo.report.plots", "icl_sumo.experiment.run"]]


if __name__ == "__main__":
    found = check_layers(Path(sys.argv[1]) if len(sys.argv) > 1 else PACKAGE)
    print(found.text())
    sys.exit(1 if (found.upward or found.cycles or found.unplaced) else 0)
