"""The test tree mirrors the package: ``tests/<package folder>/test_<module>.py``.

Test files sit in a folder of the package's shape (``tests/estimation/`` for
``icl_sumo/estimation/``, top-level modules in ``tests/``) and their basenames are unique
across the tree (pytest's importlib mode would import two ``test_config.py`` under one name
in some tools; unique names also keep ``pytest -k`` and the durations table unambiguous).
Where two modules share a name (``gnss/config.py``, ``comms/config.py``), the test file takes
its folder's name as a prefix: ``tests/gnss/test_gnss_config.py``.

Besides the test, ``python tests/test_mirror.py [PACKAGE_DIR [TESTS_DIR]]`` prints the
modules with logic (a ``def`` or ``class``) that have no test file of their own.
"""

from __future__ import annotations

import re
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def modules_with_logic(package_dir: Path) -> list[Path]:
    """The package's modules (relative paths) that define a function or class (``__init__``
    and ``__main__`` left out)."""
    out = []
    for path in sorted(Path(package_dir).rglob("*.py")):
        if path.name.startswith("__"):
            continue
        if re.search(r"^\s*(async\s+def|def|class)\s", path.read_text(encoding="utf-8"), re.M):
            out.append(path.relative_to(package_dir))
    return out


def mirror_paths(module: Path) -> list[Path]:
    """Where the test file of ``module`` (relative to the package) may be:
    ``<folder>/test_<module>.py`` or, for a name shared with another module,
    ``<folder>/test_<folder name>_<module>.py``."""
    names = [f"test_{module.name}"] + ([f"test_{module.parent.name}_{module.name}"] if module.parent.name else [])
    return [module.parent / n for n in names]


def untested_modules(package_dir: Path, tests_dir: Path) -> list[Path]:
    """Modules with logic that have no test file of their own (:func:`mirror_paths`)."""
    return [m for m in modules_with_logic(package_dir)
            if not any((Path(tests_dir) / t).is_file() for t in mirror_paths(m))]


def duplicate_basenames(tests_dir: Path) -> dict[str, list[Path]]:
    """Test-file basenames that occur more than once, with their paths."""
    seen: dict[str, list[Path]] = defaultdict(list)
    for path in sorted(Path(tests_dir).rglob("test_*.py")):
        seen[path.name].append(path.relative_to(tests_dir))
    return {name: paths for name, paths in seen.items() if len(paths) > 1}


def misplaced_tests(package_dir: Path, tests_dir: Path) -> list[Path]:
    """Test files in a folder the package does not have."""
    return [p.relative_to(tests_dir) for p in sorted(Path(tests_dir).rglob("test_*.py"))
            if not (Path(package_dir) / p.parent.relative_to(tests_dir)).is_dir()]


def test_test_files_have_unique_basenames_in_folders_of_the_package():
    tests_dir = ROOT / "tests"
    assert duplicate_basenames(tests_dir) == {}
    assert misplaced_tests(ROOT / "icl_sumo", tests_dir) == []


def test_checker_finds_untested_modules_duplicates_and_misplaced_files(tmp_path):
    pkg, tests = tmp_path / "pkg", tmp_path / "tests"
    for rel, text in {"a.py": "def f(): pass\n", "sub/b.py": "class B: pass\n", "sub/c.py": "X = 1\n",
                      "sub/__init__.py": "def g(): pass\n", "sub/d.py": "def h(): pass\n"}.items():
        (pkg / rel).parent.mkdir(parents=True, exist_ok=True)
        (pkg / rel).write_text(text)
    for rel in ("test_a.py", "sub/test_x.py", "other/test_x.py", "sub/test_sub_d.py"):
        (tests / rel).parent.mkdir(parents=True, exist_ok=True)
        (tests / rel).write_text("")
    assert modules_with_logic(pkg) == [Path("a.py"), Path("sub/b.py"), Path("sub/d.py")]  # c.py has no logic
    assert untested_modules(pkg, tests) == [Path("sub/b.py")]  # d.py's test file has its folder's prefix
    assert duplicate_basenames(tests) == {"test_x.py": [Path("other/test_x.py"), Path("sub/test_x.py")]}
    assert misplaced_tests(pkg, tests) == [Path("other/test_x.py")]


if __name__ == "__main__":
    package = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "icl_sumo"
    tests_root = Path(sys.argv[2]) if len(sys.argv) > 2 else ROOT / "tests"
    missing = untested_modules(package, tests_root)
    print(f"{len(missing)} of {len(modules_with_logic(package))} modules with logic have no test file of their own:")
    names = [m.name for m in modules_with_logic(package)]
    for m in missing:
        shared = names.count(m.name) > 1 and m.parent.name  # a name two modules have: the folder's prefix
        print(f"  {package.name}/{m}  ->  tests/{mirror_paths(m)[1 if shared else 0].as_posix()}")
    for name, paths in duplicate_basenames(tests_root).items():
        print(f"duplicate basename {name}: {', '.join(map(str, paths))}")
    for p in misplaced_tests(package, tests_root):
        print(f"misplaced (no package folder): tests/{p}")
