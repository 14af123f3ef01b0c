"""Reading the files the tool wrote or a user gave, whatever their shape; writing small
files whole (:func:`atomic_write_bytes` and its text, JSON and CSV forms).

Every reader here either returns what the file holds, in the shape the caller asked for,
or raises one :class:`~icl_sumo.errors.DataError` line that names the file and what is
wrong with it: missing, a folder, a loop of links, unreadable, not UTF-8, empty, cut
short, not JSON / TOML / CSV, a list where a table belongs, a missing column, a cell that
is not a number. Callers that can carry on without the file catch that one class.

pandas, json and tomllib do the parsing; this module only turns their many exception
kinds (``OSError``, ``UnicodeDecodeError``, ``JSONDecodeError``, ``EmptyDataError``,
``ParserError``, ``ValueError`` of a bad cell) into that one line.

The writers put the bytes in a temporary file of their own beside the target
(``tempfile``, unique per process) and rename it into place, so the file is either
complete or absent (or unchanged); it gets the permissions of any other new file
(``0o666 & ~umask``, not ``mkstemp``'s private 0600). A failed write raises the
``OSError`` with the temporary file removed; the caller turns it into its one line
(:func:`icl_sumo.experiment.record.write_error` names a full disk).
"""

from __future__ import annotations

import errno
import io
import json
import os
import tempfile
import tomllib
from pathlib import Path
from typing import Any, Iterable, Mapping

from ..errors import DataError
from . import umask

_KINDS = {dict: "a table (JSON object)", list: "a list"}


def _os_problem(exc: OSError) -> str:
    if exc.errno == errno.ENOENT:
        return "it does not exist"
    if exc.errno == errno.EISDIR:
        return "it is a folder, not a file"
    if exc.errno == errno.ELOOP:
        return "it is a loop of symbolic links"
    return exc.strerror or str(exc)


def read_bytes(path: str | Path, what: str = "") -> bytes:
    """The file's bytes; DataError naming ``path`` (and ``what`` it is) when it cannot be read."""
    path = Path(path)
    try:
        return path.read_bytes()
    except OSError as exc:
        raise DataError(f"cannot read {_named(path, what)}: {_os_problem(exc)}") from None


def read_text(path: str | Path, what: str = "") -> str:
    """The file as UTF-8 text (a leading byte-order mark dropped); one DataError line otherwise."""
    path = Path(path)
    data = read_bytes(path, what)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DataError(f"{_named(path, what)} is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset "
                        f"{exc.start})") from None


def read_json(path: str | Path, what: str = "", *, expect: type = dict) -> Any:
    """The JSON value of the file, which must be of type ``expect`` (default a table)."""
    path = Path(path)
    text = read_text(path, what)
    if not text.strip():
        raise DataError(f"{_named(path, what)} is empty")
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise DataError(f"{_named(path, what)} is not valid JSON ({exc}); it was cut short or edited") from None
    if not isinstance(value, expect):
        raise DataError(f"{_named(path, what)} holds {_kind(value)} where {_KINDS.get(expect, expect.__name__)} "
                        f"belongs")
    return value


def read_toml(path: str | Path, what: str = "") -> dict:
    """The TOML table of the file."""
    path = Path(path)
    text = read_text(path, what)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise DataError(f"{_named(path, what)} is not valid TOML ({exc})") from None


def read_header(path: str | Path, what: str = "") -> list[str]:
    """The column names of a CSV file (its first line), without reading its rows."""
    import pandas as pd

    path = Path(path)
    if not path.is_file():
        read_bytes(path, what)  # raises the reason it cannot be read, as one line
        raise DataError(f"cannot read {_named(path, what)}: it is not a regular file")
    try:
        return list(pd.read_csv(path, nrows=0).columns)
    except (pd.errors.EmptyDataError, pd.errors.ParserError, UnicodeDecodeError, ValueError) as exc:
        raise DataError(f"{_named(path, what)} is not a CSV table ({_first_line(exc)})") from None
    except OSError as exc:
        raise DataError(f"cannot read {_named(path, what)}: {_os_problem(exc)}") from None


def read_table(path: str | Path, what: str = "", *, columns: Iterable[str] = (), numeric: Iterable[str] = (),
               usecols: Iterable[str] | None = None, dtype: dict | None = None, allow_empty: bool = True):
    """The CSV file as a pandas DataFrame.

    ``columns`` must all be present; ``numeric`` columns (those present, and every one of
    ``columns`` among them) must hold numbers or empty cells only (a cell of text is named
    with its row). ``usecols``: read only these columns (those present). ``allow_empty``:
    a header without rows is a table of no rows (else an error). A file without even a
    header is an error."""
    import pandas as pd

    path = Path(path)
    header = read_header(path, what)
    missing = [c for c in columns if c not in header]
    if missing:
        raise DataError(f"{_named(path, what)} lacks the column(s) {', '.join(missing)}")
    keep = None if usecols is None else [c for c in usecols if c in header]
    try:
        table = pd.read_csv(path, usecols=keep, dtype=dtype)
    except (pd.errors.EmptyDataError, pd.errors.ParserError, UnicodeDecodeError, ValueError) as exc:
        raise DataError(f"{_named(path, what)} is not a readable CSV table ({_first_line(exc)})") from None
    except OSError as exc:
        raise DataError(f"cannot read {_named(path, what)}: {_os_problem(exc)}") from None
    if table.empty and not allow_empty:
        raise DataError(f"{_named(path, what)} has a header but no rows")
    for col in numeric:
        if col not in table.columns or pd.api.types.is_numeric_dtype(table[col]):
            continue
        values = pd.to_numeric(table[col], errors="coerce")
        bad = values.isna() & table[col].notna()
        if bad.any():
            row = int(bad.to_numpy().nonzero()[0][0])
            raise DataError(f"{_named(path, what)}: column {col} holds {str(table[col].iloc[row])[:40]!r} in data "
                            f"row {row + 1}, not a number")
        table[col] = values
    return table


def _named(path: Path, what: str) -> str:
    return f"{what} {path}" if what else str(path)


def _kind(value: Any) -> str:
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return "a list"
    if value is None:
        return "null"
    return f"a {type(value).__name__}"


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return (text[0] if text else type(exc).__name__)[:160]


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file of its own and a rename.

    Raises OSError (the temporary file removed) if the write fails; ``path`` is then
    unchanged.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~umask())  # mkstemp's 0600 would make the output private
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    """:func:`atomic_write_bytes` of ``text`` in UTF-8."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | Path, data: Mapping) -> None:
    """:func:`atomic_write_text` of ``data`` as indented JSON with sorted keys."""
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True, default=str) + "\n")


def atomic_write_csv(path: str | Path, table) -> None:
    """:func:`atomic_write_text` of a pandas DataFrame as CSV, without its index."""
    buf = io.StringIO()
    table.to_csv(buf, index=False)
    atomic_write_text(path, buf.getvalue())
