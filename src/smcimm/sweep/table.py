"""The sweep's results table: a CSV of one row per (variant, seed) cell, appended to as chunks finish.

Columns: the key columns (:data:`KEY_COLUMNS`), the measures of :func:`smcimm.study.sweep_metrics.study_row`
(sorted by name), then the provenance columns (:data:`smcimm.io.provenance.CSV_COLUMNS`). A table written
before a column existed gains it, atomically, with that column empty in its old rows.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from operator import itemgetter
from pathlib import Path

from smcimm.io.output_paths import write_file_atomically
from smcimm.io.provenance import CSV_COLUMNS

__all__ = ["KEY_COLUMNS", "read_results", "ResultsTable"]

KEY_COLUMNS = ("cell", "variant", "factor", "seed", "backend", "steps")


def read_results(path: str | Path) -> list[dict]:
    """Rows of a results table (numbers as float; key and provenance columns as written)."""
    path = Path(path)
    if not path.exists():
        return []
    with path.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    text = {"cell", "variant", "factor", "backend", *CSV_COLUMNS}
    for row in rows:
        for key, value in row.items():
            if key not in text:
                row[key] = float(value)
    return rows


def _header(path: Path) -> list[str]:
    """The table's header ([] for a missing or empty file)."""
    if not path.exists() or path.stat().st_size == 0:
        return []
    with path.open(newline="") as handle:
        return next(csv.reader(handle), [])


def _rewrite_with_columns(path: Path, fields: list[str]) -> None:
    with path.open(newline="") as handle:
        old = list(csv.DictReader(handle))
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=fields, restval="")
    writer.writeheader()
    writer.writerows(old)
    write_file_atomically(path, buffer.getvalue())


def _table_fields(path: Path, fields: Sequence[str]) -> tuple[list[str], bool]:
    """(header of ``path`` once it holds every column of ``fields``, whether it has to be written)."""
    header = _header(path)
    if not header:
        return list(fields), True
    missing = [f for f in fields if f not in header]
    if missing:
        _rewrite_with_columns(path, header + missing)
        header += missing
    return header, False


class ResultsTable:
    """The results table open for appending for the length of a sweep.

    Chunks arrive as a tuple of field names and rows of values in that order (what a worker sends: no
    key repeated per row); each row is written with the provenance ``columns`` in the table's column
    order, and the file is flushed after every chunk, so that what the table holds is whole rows.
    """

    def __init__(self, path: Path, columns: dict | None = None):
        self.path, self.columns = Path(path), dict(columns or {})
        self._handle, self._writer, self._fields, self._order = None, None, None, None

    def append(self, fields: tuple[str, ...], rows: Sequence[tuple]) -> None:
        """Append ``rows`` (tuples of the values of ``fields``, the key and measure columns)."""
        if not rows:
            return
        if fields != self._fields:
            self._open(fields)
        extra = tuple(self.columns.values()) + ("",)
        self._writer.writerows(map(self._order, (row + extra for row in rows)))
        self._handle.flush()

    def _open(self, fields: tuple[str, ...]) -> None:
        self.close()
        wanted = (
            list(fields)
            + [k for k in CSV_COLUMNS if k in self.columns]
            + [k for k in self.columns if k not in CSV_COLUMNS]
        )
        header, new = _table_fields(self.path, wanted)
        source = {name: i for i, name in enumerate((*fields, *self.columns))}
        blank = len(fields) + len(self.columns)  # the "" appended to every row
        indices = [source.get(name, blank) for name in header]
        self._order = itemgetter(*indices) if len(indices) > 1 else (lambda row: (row[indices[0]],))
        self._handle = self.path.open("a", newline="")
        self._writer = csv.writer(self._handle)
        if new:
            self._writer.writerow(header)
        self._fields = fields

    def close(self) -> None:
        """Close the file (appending again reopens it)."""
        if self._handle is not None:
            self._handle.close()
        self._handle, self._writer, self._fields = None, None, None
