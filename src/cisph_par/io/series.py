"""The run's time series: one CSV row per output time, written by rank 0.

Floats are written with ``repr`` (the shortest text that reads back to the same double, at
most 17 significant digits), so a restarted run can be compared with an uninterrupted one to
round-off. On a restart (``append=True``) rows at ``t >= t_restart`` — and a half-written last
line left by a crash — are dropped first by rewriting the file through a temporary and a rename,
so the series continues without duplicates or gaps.
"""
from __future__ import annotations

import csv
import io
import math
import numbers
import os
from typing import IO

from ..errors import InputError
from .guard import agreed, first_line


def _fmt(value) -> str:
    """Text of one cell: exact round-trip for floats, plain for ints, empty for None."""
    if value is None:
        return ""
    if isinstance(value, (bool, numbers.Integral)):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return repr(float(value))
    return str(value)


def _kept_rows(path: str, t_restart: float | None) -> list[dict]:
    """Rows of an existing series at ``t < t_restart`` (all if None); bad lines dropped."""
    with open(path, newline="") as fh:
        text = fh.read()
    if text and not text.endswith("\n"):  # a crash cut the last row short
        text = text[: text.rfind("\n") + 1]
    rows = list(csv.DictReader(io.StringIO(text)))
    kept = []
    for row in rows:
        try:
            t = float(row.get("t") or "nan")
        except ValueError:
            continue
        # a row cut short by a crash has missing cells (None): drop it with the stale ones
        if math.isnan(t) or None in row.values() or None in row:
            continue
        if t_restart is None or t < t_restart:
            kept.append(row)
    return kept


class SeriesWriter:
    """CSV time series (header ``t,...``), one row per :meth:`write_row`; only rank 0 writes.

    Collective to construct (errors reach every rank); :meth:`write_row` may be called on all
    ranks with the same dict — the other ranks only check the keys, so a bad key fails alike
    everywhere.
    """

    def __init__(self, comm, path: str, columns: list[str], append: bool = False,
                 t_restart: float | None = None):
        self.comm, self.path = comm, path
        self.columns = list(columns)
        if not self.columns or self.columns[0] != "t":
            raise ValueError(f"series columns must start with 't', got {self.columns}")
        if len(set(self.columns)) != len(self.columns):
            raise ValueError(f"series columns repeat: {self.columns}")
        self._fh: IO[str] | None = None
        self.kept_rows: list[dict] = []  # rank 0: the earlier rows continued on a restart (text)
        err = None
        if comm.rank == 0:
            try:
                self._open(append, t_restart)
            except (OSError, csv.Error, UnicodeDecodeError) as exc:
                err = f"{path}: cannot {'continue' if append else 'write'} the series: " \
                      f"{first_line(exc)}"
        err = comm.bcast(err)
        if err:
            raise InputError(err)

    def _open(self, append: bool, t_restart: float | None) -> None:
        """Rank 0: start the file, or rewrite the kept rows of an existing one, then append."""
        rows = _kept_rows(self.path, t_restart) if append and os.path.exists(self.path) else []
        self.kept_rows = rows
        tmp = self.path + ".tmp"
        with open(tmp, "w", newline="") as fh:
            # columns present before but not now are dropped; new ones are empty in old rows
            writer = csv.DictWriter(fh, self.columns, restval="", extrasaction="ignore",
                                    lineterminator="\n")
            writer.writeheader()
            writer.writerows(rows)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.path)
        self._fh = open(self.path, "a", newline="")
        self._writer = csv.writer(self._fh, lineterminator="\n")

    def write_row(self, row: dict) -> None:
        """Append one row (missing columns empty) and flush it. Collective: a failed write on
        rank 0 raises OutputFailure on every rank."""
        unknown = set(row) - set(self.columns)
        if unknown:
            raise KeyError(f"series {self.path}: unknown column(s) {sorted(unknown)}")
        with agreed(self.comm, self.path, f"write the row at t = {row.get('t')}"):
            if self._fh is not None:
                self._writer.writerow([_fmt(row.get(c)) for c in self.columns])
                self._fh.flush()

    def close(self) -> None:
        """Close the file (rank 0); further rows are ignored. Not collective: a failed close
        (the last row's flush) is reported on rank 0 only, after the run has ended."""
        if self._fh is not None:
            fh, self._fh = self._fh, None
            fh.close()

    def __enter__(self) -> "SeriesWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
