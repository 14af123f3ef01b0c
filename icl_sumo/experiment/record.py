"""Run outputs: the streamed per-vehicle table, atomic small files, the summary.

``vehicles.csv`` is appended one block of complete lines per recorded step (one
``write`` call per block, flushed), so an interrupted run leaves a readable file that ends
on a whole line. Small files (``config.toml``, ``manifest.json``, ``summary.csv``) are
written to a temporary name and renamed, so they are either complete or absent.
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import pandas as pd

#: Decimals kept per column kind in vehicles.csv (0.1 mm for metres, ~1 mm for degrees).
_DECIMALS = {"_deg": 9, "_m": 4, "_mps": 4, "_s": 3}


def _decimals(column: str) -> int | None:
    if column in ("hdop", "ess") or column.endswith(("_ess", "dop")):
        return 3
    if column in ("lon_deg", "lat_deg"):
        return 9
    if column.endswith("_deg"):
        return 3
    for suffix, d in _DECIMALS.items():
        if column.endswith(suffix):
            return d
    return None


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def atomic_write_json(path: Path, data: Mapping) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True, default=str) + "\n")


def atomic_write_csv(path: Path, table: pd.DataFrame) -> None:
    buf = io.StringIO()
    table.to_csv(buf, index=False)
    atomic_write_text(path, buf.getvalue())


class CsvStream:
    """Append-only CSV of fixed columns, written in blocks of whole lines.

    ``columns`` fixes the order; each :meth:`write` takes a mapping of equal-length arrays
    (missing columns are written empty).
    """

    def __init__(self, path: Path, columns: Sequence[str]):
        self.path = Path(path)
        self.columns = list(columns)
        self.rows = 0
        self._file = open(self.path, "w", encoding="utf-8", newline="")
        self._file.write(",".join(self.columns) + "\n")
        self._file.flush()

    def write(self, block: Mapping[str, np.ndarray]) -> None:
        n = len(next(iter(block.values()))) if block else 0
        if n == 0:
            return
        data = {}
        for col in self.columns:
            values = block.get(col)
            if values is None:
                data[col] = [""] * n
                continue
            values = np.asarray(values)
            d = _decimals(col)
            if d is not None and values.dtype.kind == "f":
                values = np.round(values, d)
            data[col] = values
        buf = io.StringIO()
        pd.DataFrame(data, columns=self.columns).to_csv(buf, index=False, header=False)
        self._file.write(buf.getvalue())  # one call: a block is either written or not
        self._file.flush()
        self.rows += n

    def close(self) -> None:
        if not self._file.closed:
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()

    def __enter__(self) -> "CsvStream":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
