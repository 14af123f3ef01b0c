"""Build SUMO networks from OpenStreetMap extracts with netconvert, cached by input hash.

A network is a folder ``networks/<name>/`` in the project root holding

- ``network.toml``: ``osm = "osm/<file>"`` (path relative to the data folder,
  ``ICL_SUMO_DATA``) and ``netccfg = "<name>.netccfg"`` (relative to the folder);
- the netconvert configuration file (``.netccfg``) with the import options;
- ``README.md`` with provenance and the OSM attribution.

:func:`ensure_network` runs netconvert on first use and keeps the result under
``cache_dir()/networks/<name>-<hash>/<name>.net.xml``, where the hash covers the OSM
file bytes, ``network.toml``, the configuration file bytes and the SUMO version. The
build goes to a temporary folder that is renamed into place, so the cache never holds a
half-written network; the net's SHA-256 is kept beside it and checked on every use (a
broken net is rebuilt, see :mod:`icl_sumo.settings.cache`). netconvert's header (time stamp,
temporary path) is replaced by a fixed one, so identical builds are byte-identical.

Everything built from OSM data carries "(c) OpenStreetMap contributors" (ODbL).
"""

from __future__ import annotations

import functools
import hashlib
import re
import subprocess
import tomllib
from pathlib import Path
from typing import Callable

from ..settings.cache import cached_file, problem_of
from ..constants import OSM_ATTRIBUTION
from ..errors import DataError, IclError
from ..settings import PROJECT_ROOT, cache_dir, data_dir, file_sha256, inside, plain_name

NETWORK_TOML = "network.toml"


def networks_root() -> Path:
    """Folder that holds the network definitions (``<project>/networks``)."""
    return PROJECT_ROOT / "networks"


def list_networks() -> list[str]:
    """Names of the networks defined under ``networks/`` (folders with a network.toml)."""
    root = networks_root()
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if (p / NETWORK_TOML).is_file())


def sumo_binary(tool: str) -> Path:
    """Path of a SUMO binary (``netconvert``, ``duarouter``, ``sumo``, ...) from eclipse-sumo."""
    try:
        import sumo  # eclipse-sumo wheel
    except ImportError as exc:  # pragma: no cover - dependency is declared
        raise IclError("eclipse-sumo is not installed; fix: pip install 'eclipse-sumo==1.28.*'") from exc
    path = Path(sumo.SUMO_HOME) / "bin" / tool
    if not path.is_file():
        raise IclError(f"SUMO binary not found: {path}; fix: reinstall eclipse-sumo (pip install -U eclipse-sumo)")
    return path


def sumo_tools_dir() -> Path:
    """The ``tools`` folder of the installed SUMO (randomTrips.py, ...)."""
    import sumo

    return Path(sumo.SUMO_HOME) / "tools"


@functools.lru_cache(maxsize=None)
def sumo_version() -> str:
    """Version line of the installed SUMO, e.g. ``'Eclipse SUMO netconvert Version 1.28.0'``."""
    out = subprocess.run(
        [str(sumo_binary("netconvert")), "--version"], capture_output=True, text=True, check=False
    ).stdout
    first = out.strip().splitlines()[0] if out.strip() else "unknown"
    return " ".join(first.replace("netconvert", "").split())


def _network_spec(name: str) -> tuple[Path, dict]:
    plain_name(name, "network name", "a network folder under networks/ (" + (", ".join(list_networks()) or "none") + ")")
    folder = networks_root() / name
    spec_path = folder / NETWORK_TOML
    if not spec_path.is_file():
        known = ", ".join(list_networks()) or "none"
        raise IclError(f"unknown network '{name}'; fix: use one of: {known} (folders under {networks_root()})")
    with open(spec_path, "rb") as f:
        try:
            spec = tomllib.load(f)
        except tomllib.TOMLDecodeError as exc:
            raise IclError(f"bad {spec_path}: {exc}; fix: correct the TOML syntax") from exc
    for key in ("osm", "netccfg"):
        if not isinstance(spec.get(key), str):
            raise IclError(f"{spec_path} lacks the string key '{key}'; fix: add {key} = \"...\"")
    return folder, spec


def network_files(name: str, *, osm_path: Path | None = None) -> tuple[Path, Path, Path]:
    """``(osm_file, netccfg_file, network_toml)`` of network ``name``; errors name the fix."""
    folder, spec = _network_spec(name)
    cfg = inside(folder, spec["netccfg"], f"netccfg in {folder / NETWORK_TOML}", root_name=f"the network folder")
    if not cfg.is_file():
        raise IclError(f"netconvert configuration missing: {cfg}; fix: restore it from git")
    if osm_path is not None:
        osm = Path(osm_path).expanduser().resolve()
        if not osm.is_file():
            raise DataError(f"OSM file not found: {osm}; fix: pass an existing OSM file")
    else:
        osm = inside(data_dir(), spec["osm"], f"osm in {folder / NETWORK_TOML}",
                     root_name="the data folder (ICL_SUMO_DATA)")
        if not osm.is_file():
            raise DataError(
                f"OSM file for network '{name}' not found: {osm}; fix: set ICL_SUMO_DATA to the "
                f"folder that holds {spec['osm']} (default ../shared/data beside the project)"
            )
    return osm, cfg, folder / NETWORK_TOML


#: Bump when the build procedure or the written file changes (part of the cache key).
NETWORK_CODE_VERSION = "2"  # 2: netconvert's volatile header replaced, checksum beside the net

_XML_HEADER_COMMENT = re.compile(rb"\A\s*(<\?xml[^>]*\?>)\s*<!--.*?-->\s*", re.S)


def network_key(name: str, *, osm_path: Path | None = None) -> str:
    """Cache key (16 hex digits) of network ``name``: OSM bytes, config bytes, SUMO version."""
    osm, cfg, toml_path = network_files(name, osm_path=osm_path)
    h = hashlib.sha256()
    for part in (file_sha256(osm).encode(), file_sha256(cfg).encode(), file_sha256(toml_path).encode(),
                 sumo_version().encode(), NETWORK_CODE_VERSION.encode()):
        h.update(part)
    return h.hexdigest()[:16]


def stable_net_header(net_xml: bytes, note: str) -> bytes:
    """``net_xml`` with netconvert's header comment (a time stamp and the temporary output
    path: different bytes on every build) replaced by ``note``, so that identical builds are
    byte-identical and the network's SHA-256 (the manifest's input hash, the key of the
    routes and lane maps made from it) depends only on what it is built from."""
    m = _XML_HEADER_COMMENT.match(net_xml)
    body = net_xml[m.end():] if m else net_xml
    decl = m.group(1) if m else b'<?xml version="1.0" encoding="UTF-8"?>'
    comment = note.replace("--", "- -")
    return decl + b"\n\n<!-- " + comment.encode() + b" -->\n\n" + body


def cached_network(name: str, *, cache_root: Path | None = None, osm_path: Path | None = None) -> Path | None:
    """Path of the built ``.net.xml`` of ``networks/<name>/`` if the cache holds it whole
    (it matches its SHA-256), else None; never builds (for readers such as the report).
    Raises like :func:`ensure_network` for an unknown name or a missing OSM file."""
    key = network_key(name, osm_path=osm_path)
    base = Path(cache_root) if cache_root is not None else cache_dir()
    path = base / "networks" / f"{name}-{key}" / f"{name}.net.xml"
    return path if problem_of(path) is None else None


def ensure_network(name: str, *, cache_root: Path | None = None, osm_path: Path | None = None,
                   log: Callable[[str], None] | None = None) -> Path:
    """Path of the built ``.net.xml`` of ``networks/<name>/``, building it on first use.

    ``cache_root`` defaults to :func:`icl_sumo.settings.cache_dir`; ``osm_path`` replaces
    the OSM file named in ``network.toml``. The cached net is checked against its SHA-256
    on every call and rebuilt (with a line to ``log``) when broken. Raises
    :class:`IclError` for an unknown name or a failed build and :class:`DataError` for a
    missing OSM file.
    """
    osm, cfg, _ = network_files(name, osm_path=osm_path)
    if "," in str(osm):
        raise DataError(f"the OSM file {osm} has a comma in its path, and netconvert splits its file lists at commas; "
                        f"move the data (ICL_SUMO_DATA) to a folder whose path has no comma")
    key = network_key(name, osm_path=osm_path)
    base = Path(cache_root) if cache_root is not None else cache_dir()
    filename = f"{name}.net.xml"

    def build(tmp: Path) -> None:
        tmp_net = tmp / filename
        cmd = [
            str(sumo_binary("netconvert")),
            "-c", str(cfg),
            "--osm-files", str(osm),
            "--output-file", str(tmp_net),
            "--log", str(tmp / "netconvert.log"),
        ]
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if proc.returncode != 0 or not tmp_net.is_file():
            errs = [l for l in proc.stderr.splitlines() if l.startswith("Error")] or proc.stderr.splitlines()[-1:]
            raise IclError(
                f"netconvert failed for network '{name}': {' | '.join(errs)[:300]}; "
                f"fix: check {cfg} and the OSM file {osm}"
            )
        note = (f"icl_sumo network '{name}' (cache key {key}), built by {sumo_version()} netconvert with "
                f"{cfg.name}; derived from OpenStreetMap data, {OSM_ATTRIBUTION}, ODbL 1.0")
        tmp_net.write_bytes(stable_net_header(tmp_net.read_bytes(), note))
        (tmp / "build_info.txt").write_text(
            f"network: {name}\nkey: {key}\nosm: {osm}\nconfig: {cfg}\nsumo: {sumo_version()}\n"
            f"command: {' '.join(cmd)}\nattribution: {OSM_ATTRIBUTION}, ODbL 1.0\n"
        )

    return cached_file(base / "networks" / f"{name}-{key}", filename, build, what="network", log=log)
