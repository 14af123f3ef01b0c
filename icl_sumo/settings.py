"""Where the project finds its input data and keeps its caches.

One setting each, read from the environment at call time (no global state):

- ``ICL_SUMO_DATA``: folder with the shared real data (``osm/``, ``gnss/``, ``spmd/``).
  Default: ``../shared/data`` relative to the project root.
- ``ICL_SUMO_CACHE``: folder for built networks and routes (git-ignored).
  Default: ``.cache`` in the project root.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from .errors import DataError

PROJECT_ROOT = Path(__file__).resolve().parent.parent


def data_dir() -> Path:
    """The shared data folder (``ICL_SUMO_DATA``, default ``<root>/../shared/data``)."""
    env = os.environ.get("ICL_SUMO_DATA")
    return Path(env).expanduser().resolve() if env else (PROJECT_ROOT.parent / "shared" / "data").resolve()


def data_file(relative: str | Path) -> Path:
    """Path of a file inside the data folder; a clear error if it is missing."""
    path = data_dir() / relative
    if not path.is_file():
        raise DataError(
            f"data file not found: {path} (set ICL_SUMO_DATA to the folder that holds "
            f"osm/, gnss/ and spmd/; default is ../shared/data beside the project)"
        )
    return path


def cache_dir() -> Path:
    """The cache folder (``ICL_SUMO_CACHE``, default ``<root>/.cache``), created on demand."""
    env = os.environ.get("ICL_SUMO_CACHE")
    path = Path(env).expanduser().resolve() if env else PROJECT_ROOT / ".cache"
    path.mkdir(parents=True, exist_ok=True)
    return path


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes (hex), read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
