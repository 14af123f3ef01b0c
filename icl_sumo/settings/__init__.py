"""Where the project finds its input data and keeps its caches.

One setting each, read from the environment at call time (no global state):

- ``ICL_SUMO_DATA``: folder with the shared real data (``osm/``, ``gnss/``, ``spmd/``).
  Default: ``../shared/data`` relative to the project root.
- ``ICL_SUMO_CACHE``: folder for built networks and routes (git-ignored).
  Default: ``.cache`` in the project root.
"""

from __future__ import annotations

import errno
import hashlib
import os
import re
from pathlib import Path

from ..errors import ConfigError, DataError, IclError

PROJECT_ROOT = Path(__file__).resolve().parent.parent.parent  # icl_sumo/settings/__init__.py -> project


def data_dir() -> Path:
    """The shared data folder (``ICL_SUMO_DATA``, default ``<root>/../shared/data``)."""
    env = os.environ.get("ICL_SUMO_DATA")
    return Path(env).expanduser().resolve() if env else (PROJECT_ROOT.parent / "shared" / "data").resolve()


#: A name that becomes one folder or file name: no separator, no '..', nothing hidden.
_PLAIN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")


def plain_name(value: str, setting: str, what: str) -> str:
    """``value`` unchanged if it is a plain name (1-100 letters, digits, ``.``, ``_``, ``-``,
    starting with a letter or digit), else a one-line :class:`ConfigError` naming ``setting``:
    a name that becomes a folder under the cache or a run folder can never point elsewhere
    (``../x``, ``/abs``, ``a/b``)."""
    if not isinstance(value, str) or not _PLAIN_NAME.fullmatch(value):
        raise ConfigError(f"{setting} = {value!r} is not allowed: expected {what}, a plain name of 1-100 letters, "
                          f"digits, '.', '_' or '-' starting with a letter or digit (no '/', no '..')")
    return value


def inside(root: Path, relative: str | Path, setting: str, *, root_name: str) -> Path:
    """The path ``root / relative`` (absolute, links resolved) of a path written in a
    setting, refused in one :class:`ConfigError` line naming ``setting`` unless it is
    written inside ``root``. The one place where a path taken from a setting is joined to
    the folder it belongs in (docs/faults.md, "Paths"):

    - an absolute path (also ``~...``), or one with a ``..`` part, is refused as written;
    - a symbolic link inside ``root`` is followed wherever it points: these are files the
      tool only reads, and a folder of links to a shared copy (one file replaced) is the
      usual way to assemble one; what the tool writes is named by plain names
      (:func:`plain_name`), never by such a path;
    - a loop of symbolic links is refused with its own line.

    ``root_name`` names the folder in the messages (e.g. ``"the data folder (ICL_SUMO_DATA)"``).
    The path need not exist (the caller says what is missing)."""
    text = str(relative)
    rel = Path(relative)
    fix = f"give a path relative to {root_name} ({root})"
    if rel.is_absolute() or text.startswith("~"):
        raise ConfigError(f"{setting} = {text!r} is not allowed: it is an absolute path; {fix}")
    if ".." in rel.parts:
        raise ConfigError(f"{setting} = {text!r} is not allowed: '..' leads out of {root_name}; {fix}")
    try:
        return (Path(root) / rel).resolve(strict=False)
    except (RuntimeError, OSError) as exc:  # RuntimeError: a symlink loop before Python 3.13
        if isinstance(exc, OSError) and exc.errno != errno.ELOOP:
            raise
        raise ConfigError(f"{setting} = {text!r}: {Path(root) / rel} is a loop of symbolic links; replace the "
                          f"link with the file") from None


def data_file(relative: str | Path, setting: str = "a data file") -> Path:
    """Path of a file inside the data folder (:func:`inside`: no absolute path, no ``..``);
    a clear error if it is missing. ``setting`` names the key the path
    came from, for the messages."""
    path = inside(data_dir(), relative, setting, root_name="the data folder (ICL_SUMO_DATA)")
    if not path.is_file():
        raise DataError(
            f"data file not found: {path} (set ICL_SUMO_DATA to the folder that holds "
            f"osm/, gnss/ and spmd/; default is ../shared/data beside the project)"
        )
    return path


def cache_dir() -> Path:
    """The cache folder (``ICL_SUMO_CACHE``, default ``<root>/.cache``), created on demand.

    A path that is a file, cannot be created or cannot be written, or holds a comma (SUMO
    splits its file lists at commas, so no cached file could be handed to it) is a one-line
    :class:`IclError` naming ``ICL_SUMO_CACHE``.
    """
    env = os.environ.get("ICL_SUMO_CACHE")
    try:
        path = Path(env).expanduser().resolve() if env else PROJECT_ROOT / ".cache"
    except (RuntimeError, OSError):  # a loop of symbolic links (RuntimeError before Python 3.13)
        raise IclError(f"the cache folder {env} (ICL_SUMO_CACHE) is a loop of symbolic links; set ICL_SUMO_CACHE to "
                       f"a folder") from None
    where = f"the cache folder {path} (ICL_SUMO_CACHE)" if env else f"the cache folder {path} (default; set ICL_SUMO_CACHE to move it)"
    if "," in str(path):
        raise IclError(f"{where} has a comma in its path, and SUMO splits its file lists at commas; "
                       f"set ICL_SUMO_CACHE to a folder whose path has no comma")
    if path.exists() and not path.is_dir():
        raise IclError(f"{where} is a file, not a folder; set ICL_SUMO_CACHE to a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise IclError(f"cannot create {where}: {exc.strerror or exc}; set ICL_SUMO_CACHE to a writable folder") from exc
    if not os.access(path, os.W_OK | os.X_OK):
        raise IclError(f"{where} is not writable; set ICL_SUMO_CACHE to a writable folder")
    return path


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes (hex), read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def umask() -> int:
    """The process's umask, read without changing it (Linux ``/proc``; 0o022 elsewhere).

    Files made with ``tempfile`` get mode 0600 and folders 0700; a cache entry or an output
    renamed into place gets ``0o666 & ~umask()`` (``0o777`` for folders) like any other file.
    """
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    return 0o022


def check_not_dangling(path: str | Path, option: str = "--out") -> None:
    """IclError (one line) if ``path``, or a folder above it, is a symbolic link that leads
    nowhere: a loop of links, or a link to a path that does not exist (a folder made there
    would land at the link's target, or fail late). Called before any preparation."""
    path = Path(os.path.abspath(path))
    for p in (path, *path.parents):
        if not os.path.lexists(p) or os.path.exists(p):
            continue
        where = f"{option} {path}" + (f": {p}" if p != path else "")
        try:
            os.stat(p)
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                raise IclError(f"{where} is a loop of symbolic links; give a real folder path") from None
        raise IclError(f"{where} is a symbolic link to {os.readlink(p)}, which does not exist; give a real folder "
                       f"path, or make the link's target first")
