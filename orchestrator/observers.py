"""Observers: what a run records, and where (CSV file, numpy structured array, your own).

Rows are stamped with the time their values belong to: the row at ``t`` holds every recorded
output as read after the step that ended at ``t`` (the first row: after initialization).
Columns are ``component.variable``, time first.

:class:`CsvWriter` streams rows to a temporary file next to the destination and renames it into
place only when the run succeeded (:class:`~dmservo_orchestrator.fileio.AtomicOutput`: atomic on
one file system, new files with the umask, devices written through, never replaced): a failed
run leaves the previous file, if any, untouched and no half-written one.
:class:`ArrayRecorder` preallocates the whole structured array at the start, so a long run with
an output interval allocates nothing per step.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, Sequence

import numpy as np

from .components import Value
from .fileio import AtomicOutput

_NUMPY_TYPES = {"Real": np.float64, "Integer": np.int32, "Enumeration": np.int32, "Boolean": np.bool_,
                "String": object}


@dataclass(frozen=True)
class Column:
    name: str  # component.variable
    type: str  # Real, Integer, Boolean, String
    unit: str | None = None


class Observer(Protocol):
    def start(self, columns: Sequence[Column], n_rows: int) -> None:
        """Called once before the first row; ``n_rows`` rows will follow if the run succeeds."""

    def record(self, time: float, values: Sequence[Value]) -> None:
        """One row: ``time`` in s, then the values in the order of the columns."""

    def finish(self, ok: bool) -> None:
        """Called once at the end, also after a failure (``ok`` False)."""


def result_dtype(columns: Sequence[Column]) -> np.dtype:
    return np.dtype([("time", np.float64)] + [(c.name, _NUMPY_TYPES.get(c.type, object)) for c in columns])


class ArrayRecorder:
    """Records into a preallocated numpy structured array; :attr:`data` holds the rows so far."""

    def __init__(self) -> None:
        self._array: np.ndarray | None = None
        self._rows: np.ndarray | None = None
        self._n = 0

    def start(self, columns: Sequence[Column], n_rows: int) -> None:
        self._array = np.zeros(n_rows, dtype=result_dtype(columns))
        # All columns float64 (the usual case): write each row through a plain 2-D view, which
        # numpy fills from a list faster than a structured row from a tuple.
        floats = all(self._array.dtype[i] == np.float64 for i in range(len(self._array.dtype)))
        self._rows = self._array.view(np.float64).reshape(n_rows, -1) if floats and n_rows else None
        self._n = 0

    def record(self, time: float, values: Sequence[Value]) -> None:
        if self._rows is not None:
            row = self._rows[self._n]
            row[0] = time
            row[1:] = values
        else:
            self._array[self._n] = (time, *values)
        self._n += 1

    def finish(self, ok: bool) -> None:
        pass

    @property
    def data(self) -> np.ndarray:
        return self._array[: self._n] if self._array is not None else np.zeros(0)


class CsvWriter:
    """Streams rows to ``path`` (time first, header ``time,component.variable,...``), atomically.

    The destination is checked when the writer is made, before the run (:class:`AtomicOutput`:
    an empty name, a folder, a socket are refused; a device or FIFO is written through)."""

    def __init__(self, path: Path | str) -> None:
        self._out = AtomicOutput(path)
        self.path = self._out.path
        self._file = None
        self._writer = None
        self.rows = 0

    def start(self, columns: Sequence[Column], n_rows: int) -> None:
        self._file = self._out.open("w", newline="", encoding="utf-8", buffering=1 << 16)
        self._writer = csv.writer(self._file)
        self._writer.writerow(["time"] + [c.name for c in columns])
        self._bool_positions = [i for i, c in enumerate(columns) if c.type == "Boolean"]
        self.rows = 0

    def record(self, time: float, values: Sequence[Value]) -> None:
        if self._bool_positions:
            values = list(values)
            for i in self._bool_positions:
                values[i] = int(values[i])
        self._writer.writerow((time, *values))
        self.rows += 1

    def finish(self, ok: bool) -> None:
        if self._file is None:
            return
        try:
            self._file.close()
            if ok:
                self._out.commit()
        finally:
            self._out.discard()
            self._file = None
