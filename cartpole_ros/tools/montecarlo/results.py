"""The results table: one row per case, written as results arrive (no Dask).

``results.csv`` gets a row the moment a case finishes (flushed), in completion order,
so a run stopped half-way keeps every finished case; at the end (also after an
interrupt) the file is rewritten sorted by case index - the table of a seed is then
the same whatever the number of workers - and, when pyarrow is installed,
``results.parquet`` holds the same table.  Floats are written with ``repr`` (exact),
flags as ``true``/``false``, a missing value (a metric of a run that ended early) as
``nan``.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import Any, Iterable, Sequence

from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.tools.montecarlo.cases import DESIGN_KEYS
from cartpole_ros.tools.montecarlo.evaluate import METRIC_COLUMNS
from cartpole_ros.tools.montecarlo.spec import ALL_KEYS


class ResultsError(CartpoleError):
    """The results cannot be written or read (names the file)."""


def columns(varied: Iterable[str]) -> list[str]:
    """Table columns: case, grid point, noise seed, the varied keys (fixed order), the metrics."""
    varied = set(varied)
    keys = [k for k in tuple(ALL_KEYS) + tuple(DESIGN_KEYS) if k in varied]
    return ["case", "point", "noise_seed", *keys, *METRIC_COLUMNS]


def cell(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else repr(value)
    if value is None:
        return ""
    return str(value)


class TableWriter:
    """CSV rows appended and flushed as they come (completion order)."""

    def __init__(self, path: str | os.PathLike, cols: Sequence[str]):
        self.path = Path(path)
        self.columns = list(cols)
        try:
            self._file = self.path.open("w", newline="")
        except OSError as exc:
            raise ResultsError(f"{self.path}: cannot write the results table: {exc.strerror or exc}") from None
        self._csv = csv.writer(self._file, lineterminator="\n")
        self._csv.writerow(self.columns)
        self._file.flush()
        self.rows = 0

    def add(self, row: dict[str, Any]) -> None:
        self._csv.writerow([cell(row.get(c)) for c in self.columns])
        self._file.flush()
        self.rows += 1

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()


def write_sorted(path: str | os.PathLike, rows: Sequence[dict[str, Any]], cols: Sequence[str]) -> None:
    """Rewrite ``path`` with ``rows`` sorted by case (atomic: a temporary file renamed over it)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(list(cols))
        for row in sorted(rows, key=lambda r: r["case"]):
            w.writerow([cell(row.get(c)) for c in cols])
    os.replace(tmp, path)


def write_parquet(path: str | os.PathLike, rows: Sequence[dict[str, Any]], cols: Sequence[str]) -> str:
    """``results.parquet`` with pyarrow when it is installed; returns what was done (one line)."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return "Parquet not written: pyarrow is not installed (pip install pyarrow); the CSV holds the same table"
    ordered = sorted(rows, key=lambda r: r["case"])
    data = {c: [r.get(c) for r in ordered] for c in cols}
    pq.write_table(pa.table(data), str(path))
    return f"wrote {path}"


def read_table(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Read a results.csv back (numbers as float, flags as bool, fault as text)."""
    path = Path(path)
    try:
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            out = []
            for raw in reader:
                row: dict[str, Any] = {}
                for k, v in raw.items():
                    if k == "fault":
                        row[k] = v
                    elif v in ("true", "false"):
                        row[k] = v == "true"
                    else:
                        row[k] = float(v) if v != "" else math.nan
                out.append(row)
            return out
    except OSError as exc:
        raise ResultsError(f"{path}: cannot read the results table: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise ResultsError(f"{path}: not a results table ({exc})") from None


__all__ = ["TableWriter", "write_sorted", "write_parquet", "read_table", "columns", "cell", "ResultsError"]
