"""Cache entries that are written whole, checked on every use and rebuilt when broken.

An entry is a folder ``<kind>/<key>/`` (``key`` covers everything the entry is made from)
holding its file, any companions (logs, build notes) and ``<file>.sha256``: the file's
SHA-256 and size. :func:`cached_file`

- returns the file at once when its size and hash match the checksum file;
- otherwise builds the entry in a temporary folder of its own (``tempfile.mkdtemp``:
  unique per process) and renames that folder into place, so an entry appears whole or
  not at all and concurrent builders never share a temporary name;
- holds a lock (``fcntl.flock`` on ``<kind>/.<key>.lock``) while building, so processes
  that need the same entry wait for one build instead of each making their own;
- replaces a broken entry (file missing, truncated, edited, no checksum) and says so in
  one line: ``cache: lane map <path> was corrupt (1024 of 52000 bytes); rebuilt``.

A cache folder that cannot be written (read-only, full, a file) is an :class:`IclError`
naming the folder and ``ICL_SUMO_CACHE``.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Iterator

from ..errors import IclError
from . import file_sha256, umask

CHECKSUM_SUFFIX = ".sha256"
#: Waiting for another process's build longer than this is announced in one line.
_QUIET_WAIT_S = 2.0


def log_to_stderr(line: str) -> None:
    """Default sink of cache notes: one line on stderr."""
    print(line, file=sys.stderr, flush=True)


def checksum_path(path: Path) -> Path:
    """The checksum file beside ``path`` (``<name>.sha256``)."""
    return path.with_name(path.name + CHECKSUM_SUFFIX)


def write_checksum(path: Path) -> None:
    """Write ``<path>.sha256``: ``<sha256 hex> <size in bytes> <file name>``."""
    checksum_path(path).write_text(f"{file_sha256(path)} {path.stat().st_size} {path.name}\n", encoding="utf-8")


def problem_of(path: Path) -> str | None:
    """Why the cached file ``path`` cannot be used, or None if it matches its checksum.

    ``"missing"`` means the entry was never built (its folder does not exist).
    """
    path = Path(path)
    if os.path.lexists(path.parent) and not path.parent.is_dir():
        return "its folder is a file or a broken link"
    if not path.parent.is_dir():
        return "missing"
    if not path.is_file():
        return "file missing"
    try:
        digest, size, *_ = checksum_path(path).read_text(encoding="utf-8").split()
        size = int(size)
    except FileNotFoundError:
        return "no checksum file"
    except (OSError, ValueError, UnicodeDecodeError):
        return "unreadable checksum file"
    actual = path.stat().st_size
    if actual != size:
        return f"{actual} of {size} bytes"
    if file_sha256(path) != digest:
        return "content differs from its SHA-256"
    return None


def cache_write_error(folder: Path, exc: OSError) -> IclError:
    """One line for a cache folder that cannot be written."""
    why = exc.strerror or type(exc).__name__
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        free = _free_text(folder)
        return IclError(f"cache folder {folder}: no space left on the device ({why}{free}); free some space or "
                        f"set ICL_SUMO_CACHE to a folder on another disk")
    blocker = next((p for p in (Path(folder), *Path(folder).parents) if os.path.lexists(p) and not p.is_dir()), None)
    if blocker is not None and exc.errno in (errno.EEXIST, errno.ENOTDIR):  # a file where a cache folder belongs
        return IclError(f"the cache holds a file where a folder belongs: {blocker}; remove it (the cache rebuilds "
                        f"what it held) or set ICL_SUMO_CACHE to another folder")
    return IclError(f"cannot write the cache folder {folder} ({why}); set ICL_SUMO_CACHE to a writable folder")


def _free_text(folder: Path) -> str:
    p = Path(folder)
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        return f", {shutil.disk_usage(p).free / 1e6:.1f} MB free"
    except OSError:
        return ""


@contextlib.contextmanager
def _build_lock(lock_path: Path, what: str, log: Callable[[str], None]) -> Iterator[None]:
    fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        deadline = time.monotonic() + _QUIET_WAIT_S
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:  # a long build (a warm-up): say why we wait
                    log(f"cache: another process is making this {what} ({lock_path.parent}); waiting for it")
                    fcntl.flock(fd, fcntl.LOCK_EX)
                    break
                time.sleep(0.05)
        yield
    finally:
        os.close(fd)  # releases the lock


def _discard(entry_dir: Path) -> None:
    """Move a broken entry out of the way (one rename), then delete it."""
    aside = Path(tempfile.mkdtemp(prefix=f".{entry_dir.name}.", suffix=".broken", dir=entry_dir.parent))
    try:
        os.replace(entry_dir, aside / "entry")
    except FileNotFoundError:
        pass
    shutil.rmtree(aside, ignore_errors=True)


def cached_file(
    entry_dir: Path,
    filename: str,
    build: Callable[[Path], None],
    *,
    what: str,
    log: Callable[[str], None] | None = None,
) -> Path:
    """Path of the verified file ``entry_dir/filename``; built or rebuilt if needed.

    ``build(tmp_dir)`` writes ``filename`` (and any companions) into the empty folder
    ``tmp_dir``; exceptions from it propagate (the temporary folder is removed).
    ``what`` names the entry in messages (``"network"``, ``"lane map"``, ...).
    """
    entry_dir = Path(entry_dir)
    path = entry_dir / filename
    if problem_of(path) is None:
        return path
    log = log or log_to_stderr
    parent = entry_dir.parent
    with contextlib.ExitStack() as stack:
        if os.path.lexists(parent) and not parent.is_dir() and parent.parent.is_dir():
            _discard(parent)  # a file where the cache's folder of this kind belongs: the cache is ours to mend
            log(f"cache: {parent} was a file, not a folder; removed it (what it held is rebuilt)")
        try:
            parent.mkdir(parents=True, exist_ok=True)
            stack.enter_context(_build_lock(parent / f".{entry_dir.name}.lock", what, log))
        except OSError as exc:
            raise cache_write_error(parent, exc) from exc
        problem = problem_of(path)  # another process may have made it while we waited
        if problem is None:
            return path
        tmp = None
        try:
            if problem != "missing":
                _discard(entry_dir)
            tmp = Path(tempfile.mkdtemp(prefix=f".{entry_dir.name}.", suffix=".tmp", dir=parent))
            build(tmp)
            write_checksum(tmp / filename)
            os.chmod(tmp, 0o777 & ~umask())  # mkdtemp makes it private; an entry is as readable as any folder
            os.rename(tmp, entry_dir)
        except OSError as exc:
            raise cache_write_error(parent, exc) from exc
        finally:
            if tmp is not None and tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
    if problem != "missing":
        log(f"cache: {what} {path} was corrupt ({problem}); rebuilt")
    return path
