"""Observers: what a run records, and where (CSV or Parquet file, numpy structured array, a
progress bar, your own).

Rows are stamped with the time their values belong to: the row at ``t`` holds every recorded
output as read after the step that ended at ``t`` (the first row: after initialization).
Columns are ``component.variable``, time first.

:class:`CsvWriter` and :class:`ParquetWriter` write rows, a block at a time, to a temporary file
next to the destination and rename it into place only when the run succeeded (:class:`~orchestrator.fileio.AtomicOutput`: atomic on
one file system, new files with the umask, devices written through, never replaced): a failed
run leaves the previous file, if any, untouched and no half-written one.
:class:`ArrayRecorder` preallocates the whole structured array at the start, so a long run with
an output interval allocates nothing per step.
"""
from __future__ import annotations

import csv
import io
import json
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Protocol, Sequence

import numpy as np

try:
    import orjson
except ImportError:  # formatted through repr instead (the same text, about 10x slower)
    orjson = None

from .fileio import AtomicOutput, write_error
from .modeldescription import Value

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

    # optional: ``record_rows(rows)``, many rows at once, as the master's compiled loop gives
    # them: a float64 array (k, 1 + columns), time first, an Integer exactly, a Boolean as 0/1.
    # Without it the master calls ``record`` per row.


#: struct codes of the packed row of :class:`_Blocks`, by numpy type (the block's unaligned layout)
_STRUCT_CODES = {np.dtype(np.float64): "d", np.dtype(np.int32): "i", np.dtype(np.bool_): "?"}


def _copy_fields(dest: np.ndarray, rows: np.ndarray) -> None:
    """Rows of doubles (time, then each column) into the structured ``dest``: an Integer column's
    doubles are exact integers, a Boolean's 0/1 (numpy casts them to the same values that
    ``record`` would have stored)."""
    for j, name in enumerate(dest.dtype.names):
        dest[name] = rows[:, j]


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

    def record_rows(self, rows: np.ndarray) -> None:
        n, k = self._n, len(rows)
        if self._rows is not None:
            self._rows[n:n + k] = rows
        else:
            _copy_fields(self._array[n:n + k], rows)
        self._n += k

    def finish(self, ok: bool) -> None:
        pass

    @property
    def data(self) -> np.ndarray:
        return self._array[: self._n] if self._array is not None else np.zeros(0)


#: rows per block of the file writers: 4096 x 23 float64 are 750 kB, formatted in one call
BLOCK_ROWS = 4096

# orjson formats a float64 array as the shortest round-trip decimal, the digits Python's repr
# gives, about 10x faster than repr (which csv.writer calls per value: about 1 s of 2.8 s for
# the 60 s sine_facac at 1 ms).  It differs from repr in the notation of small numbers only:
# 1e-05 <= |x| < 1e-04 fixed ("0.00001234", repr "1.234e-05") and a one-digit negative exponent
# unpadded ("1e-7", repr "1e-07").  _repr_notation rewrites just those, found with bytes.find
# (a regular expression over the whole text cost more than the formatting), so the file is byte
# for byte what csv.writer wrote (tests/unit/test_result_files.py checks it over the whole exponent
# range).  NaN and infinities, which orjson writes as null, send their block through repr.
_DIGITS = frozenset(b"0123456789")
_ENDS = frozenset(b",\r")


def _repr_notation(text: bytes) -> bytes:
    """orjson's text of CSV rows with its small numbers in repr's notation (see above)."""
    parts, pos, n = [], 0, len(text)
    i = text.find(b"e-")
    while i >= 0:  # "1e-7," -> "1e-07,"
        if i + 3 < n and text[i + 3] in _ENDS or i + 3 == n:
            parts += (text[pos:i + 2], b"0")
            pos = i + 2
        i = text.find(b"e-", i + 3)
    if parts:
        text = b"".join(parts) + text[pos:]
        parts, pos, n = [], 0, len(text)
    i = text.find(b"0.0000")
    while i >= 0:  # ",0.00001234," -> ",1.234e-05,"  (a number's start: not after a digit or ".")
        if i == 0 or text[i - 1] not in _DIGITS and text[i - 1] != 46:
            j = i + 6
            while j < n and text[j] in _DIGITS:
                j += 1
            digits = text[i + 6:j]
            parts += (text[pos:i], digits[:1], b"." if len(digits) > 1 else b"", digits[1:], b"e-05")
            pos = j
            i = text.find(b"0.0000", j)
        else:
            i = text.find(b"0.0000", i + 6)
    if parts:
        text = b"".join(parts) + text[pos:]
    return text


def _orjson_rows(block: np.ndarray) -> bytes:
    text = orjson.dumps(np.ascontiguousarray(block, dtype=np.float64), option=orjson.OPT_SERIALIZE_NUMPY)
    return text[2:-2].replace(b"],[", b"\r\n") + b"\r\n"


def _repr_rows(block: np.ndarray) -> bytes:
    # repr of the nested list, in C: "[[a, b], [c, d]]" (no float's repr holds ", " or "]")
    text = repr(block.tolist())[2:-2].replace("], [", "\r\n").replace(", ", ",")
    return text.encode("ascii") + b"\r\n"


#: |x| in [1e-9, 1e-4) is where orjson's notation differs from repr's; rows with a value in this
#: wider band go through repr when they are few (exact either way: a superset costs only time)
_ODD_LOW, _ODD_HIGH = 1e-10, 2e-4


def format_csv_rows(block: np.ndarray) -> bytes:
    """The rows of a 2-D float64 array as CSV lines, exactly as ``csv.writer`` writes them
    (``repr`` of each value, ``,`` between, ``\\r\\n`` after each row)."""
    if len(block) == 0:
        return b""
    if orjson is None or not np.isfinite(block).all():
        return _repr_rows(block)
    magnitude = np.abs(block)
    odd = np.flatnonzero(((magnitude >= _ODD_LOW) & (magnitude < _ODD_HIGH)).any(axis=1))
    if len(odd) == 0:
        return _orjson_rows(block)
    if len(odd) * 8 > len(block):  # many: one pass over the text rewrites the notation
        return _repr_notation(_orjson_rows(block)[:-2]) + b"\r\n"
    # few (the usual case: a signal crossing zero): those rows through repr, the runs between
    # through orjson; cheaper than scanning the whole text for them
    parts, start = [], 0
    for i in odd.tolist():
        if i > start:
            parts.append(_orjson_rows(block[start:i]))
        parts.append(_repr_rows(block[i:i + 1]))
        start = i + 1
    if start < len(block):
        parts.append(_orjson_rows(block[start:]))
    return b"".join(parts)


def format_mixed_rows(block: np.ndarray) -> bytes | None:
    """The rows of a structured block of Real, Integer and Boolean columns as CSV lines, as
    ``csv.writer`` writes them with Booleans as 0/1; None where this way does not apply (a String
    column, a non-finite Real, no orjson): the caller then writes them through ``csv.writer``.
    orjson formats the rows' Python floats as it formats a float64 array (the digits of repr, the
    notation fixed by :func:`_repr_notation`) and the integers as ``str`` does."""
    if orjson is None or len(block) == 0:
        return None if orjson is None else b""
    dtype = block.dtype
    plain = []
    for name in dtype.names:
        t = dtype[name]
        if t == np.float64:
            if not np.isfinite(block[name]).all():
                return None
            plain.append((name, t))
        elif t == np.int32 or t == np.bool_:
            plain.append((name, np.int32))  # a Boolean as 0/1
        else:
            return None
    rows = block.astype(np.dtype(plain)).tolist()
    text = orjson.dumps(rows)[2:-2].replace(b"],[", b"\r\n")
    return _repr_notation(text) + b"\r\n"


class _Blocks:
    """Rows gathered into a preallocated block and handed to ``flush_to`` whenever it is full, and
    at the end: the file writers format and write whole blocks, never a row at a time, and nothing
    is allocated per row, so memory stays flat however long the run (tests/integration/test_master_fmus.py).
    When every column is a Real, a row is one ``struct.pack_into`` of its doubles into a bytearray
    that a 2-D float64 array views (about 0.5 us; numpy's row assignment from a list cost 2 us).
    :meth:`add` is the writers' ``record``.  The arrays handed over are views of the block: a
    writer that keeps them must copy."""

    def __init__(self, columns: Sequence[Column], flush_to, rows: int = BLOCK_ROWS) -> None:
        self.dtype = result_dtype(columns)
        self.floats = all(self.dtype[i] == np.float64 for i in range(len(self.dtype)))
        self.flush_to = flush_to
        self.rows = rows
        self.count = 0  # rows handed over so far
        self.n = 0  # rows in the block
        width = len(self.dtype)
        codes = [_STRUCT_CODES.get(self.dtype[i]) for i in range(width)]
        if None not in codes:  # Reals, Integers, Booleans: packed as numpy lays out the block
            self._row = struct.Struct("=" + "".join(codes))
            self._buffer = bytearray(self._row.size * rows)
            self.array = np.frombuffer(self._buffer, dtype=self.dtype).reshape(rows)
            self._view = (np.frombuffer(self._buffer, dtype=np.float64).reshape(rows, width)
                          if self.floats else None)
            self.add = self._add_packed
        else:  # a String column
            self._view = None
            self.array = np.zeros(rows, dtype=self.dtype)

    def _add_packed(self, time: float, values: Sequence[Value]) -> None:
        self._row.pack_into(self._buffer, self.n * self._row.size, time, *values)
        self.n += 1
        if self.n == self.rows:
            self.flush()

    def add(self, time: float, values: Sequence[Value]) -> None:
        self.array[self.n] = (time, *values)
        self.n += 1
        if self.n == self.rows:
            self.flush()

    def add_rows(self, rows: np.ndarray) -> None:
        """Many rows at once (an observer's ``record_rows``), copied into the block."""
        done, k = 0, len(rows)
        while done < k:
            take = min(self.rows - self.n, k - done)
            part = rows[done:done + take]
            if self._view is not None:
                self._view[self.n:self.n + take] = part
            else:
                _copy_fields(self.array[self.n:self.n + take], part)
            self.n += take
            done += take
            if self.n == self.rows:
                self.flush()

    def flush(self) -> None:
        """Hand over the rows so far: (structured array, its 2-D float64 view or None)."""
        n = self.n
        if not n:
            return
        self.n = 0
        self.count += n
        self.flush_to(self.array[:n], None if self._view is None else self._view[:n])


class _BlockFileWriter:
    """What the CSV and Parquet writers share: the atomic destination (checked when the writer is
    made), rows gathered a block at a time by :class:`_Blocks`, and the row count."""

    def __init__(self, path: Path | str) -> None:
        self._out = AtomicOutput(path)
        self.path = self._out.path
        self._file = None
        self._blocks: _Blocks | None = None
        self._rows = 0

    def record(self, time: float, values: Sequence[Value]) -> None:  # replaced by start()
        raise RuntimeError(f"{type(self).__name__}: record() before start()")

    def record_rows(self, rows: np.ndarray) -> None:
        if self._blocks is None:
            raise RuntimeError(f"{type(self).__name__}: record_rows() before start()")
        self._blocks.add_rows(rows)

    @property
    def rows(self) -> int:
        """Rows recorded so far."""
        b = self._blocks
        return self._rows if b is None else b.count + b.n

    def _end(self, ok: bool) -> None:
        """What a format does after the last block and before its file is closed."""

    def _writing(self, flush_to):
        """``flush_to`` (a format's block writer), its write errors naming the result file."""
        def write(block, floats):
            try:
                flush_to(block, floats)
            except OSError as exc:  # disk full, a broken pipe: say which file
                raise write_error(exc, self.path) from None
        return write

    def finish(self, ok: bool) -> None:
        if self._file is None:
            return
        try:
            try:
                if ok:
                    self._blocks.flush()
                self._end(ok)
                self._file.close()
            except OSError as exc:
                if ok:
                    raise write_error(exc, self.path) from None
            if ok:
                self._out.commit()
        finally:
            self._out.discard()
            self._file = None
            self._rows = self.rows
            self._blocks = None
            self.__dict__.pop("record", None)


class CsvWriter(_BlockFileWriter):
    """Writes rows to ``path`` (time first, header ``time,component.variable,...``), atomically.

    The destination is checked when the writer is made, before the run (:class:`AtomicOutput`:
    an empty name, a folder, a socket are refused; a device or FIFO is written through).  Rows
    are formatted a block at a time (:func:`format_csv_rows`); the text is what ``csv.writer``
    writes (Booleans as 0/1, Strings quoted when needed)."""

    def start(self, columns: Sequence[Column], n_rows: int) -> None:
        self._file = self._out.open("wb", buffering=1 << 20)
        header = io.StringIO(newline="")
        csv.writer(header).writerow(["time"] + [c.name for c in columns])
        self._file.write(header.getvalue().encode("utf-8"))
        self._blocks = _Blocks(columns, self._writing(self._write_block))
        self.record = self._blocks.add  # the master calls it for every row: no method in between

    def _write_block(self, block: np.ndarray, floats: np.ndarray | None) -> None:
        if floats is not None:
            self._file.write(format_csv_rows(floats))
            return
        text = format_mixed_rows(block)
        if text is not None:
            self._file.write(text)
            return
        # String columns, or no orjson: csv.writer row by row (Booleans as 0/1)
        text = io.StringIO(newline="")
        writer = csv.writer(text)
        bools = [i for i, name in enumerate(block.dtype.names) if block.dtype[name] == np.bool_]
        for row in block.tolist():
            if bools:
                row = list(row)
                for i in bools:
                    row[i] = int(row[i])
            writer.writerow(row)
        self._file.write(text.getvalue().encode("utf-8"))



_ARROW_TYPES = {"Real": "float64", "Integer": "int32", "Enumeration": "int32", "Boolean": "bool_",
                "String": "string"}


class ParquetWriter(_BlockFileWriter):
    """Writes rows to ``path`` as a Parquet file (same columns as the CSV: ``time`` first, then
    ``component.variable``), atomically like :class:`CsvWriter`.

    Each column's field carries its unit (field metadata ``unit``); the file's schema metadata
    holds ``dmservo`` (JSON): :attr:`metadata` as set before the run (the SSP digest, the
    parameters applied, the algorithm, the step; see ``system.simulate``) and ``units``
    (``{column: unit}``).  One row group per :data:`PARQUET_ROWS` rows."""

    def __init__(self, path: Path | str, metadata: dict | None = None) -> None:
        import pyarrow  # noqa: F401 - a missing pyarrow is reported before the run, not after it

        super().__init__(path)
        self.metadata = dict(metadata or {})
        self._writer = None

    def start(self, columns: Sequence[Column], n_rows: int) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        fields = [pa.field("time", pa.float64(), nullable=False, metadata={"unit": "s"})]
        for c in columns:
            fields.append(pa.field(c.name, getattr(pa, _ARROW_TYPES.get(c.type, "string"))(), nullable=False,
                                   metadata={"unit": c.unit} if c.unit else None))
        meta = dict(self.metadata)
        meta["units"] = {"time": "s", **{c.name: c.unit for c in columns if c.unit}}
        self._schema = pa.schema(fields, metadata={"dmservo": json.dumps(meta, sort_keys=True)})
        self._file = self._out.open("wb")
        # no dictionary encoding: simulated signals hardly repeat, and trying it cost 5x the write
        self._writer = pq.ParquetWriter(self._file, self._schema, use_dictionary=False)
        # gathered in small blocks as for the CSV (a row group's worth of live Python floats at
        # once cost twice the time), written a row group at a time
        self._pending: list[np.ndarray] = []
        self._blocks = _Blocks(columns, self._writing(self._gather))
        self.record = self._blocks.add  # the master calls it for every row: no method in between

    def _gather(self, block: np.ndarray, floats: np.ndarray | None) -> None:
        self._pending.append(block.copy())  # the block's buffer is refilled next
        if sum(len(b) for b in self._pending) >= PARQUET_ROWS:
            self._write_pending()

    def _write_pending(self) -> None:
        import pyarrow as pa

        if not self._pending:
            return
        block = np.concatenate(self._pending)
        self._pending = []
        arrays = [pa.array(block[name], type=field.type) for name, field in zip(block.dtype.names, self._schema)]
        self._writer.write_table(pa.Table.from_arrays(arrays, schema=self._schema))

    def _end(self, ok: bool) -> None:
        if ok:
            self._write_pending()
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.close()


#: rows per Parquet row group (and per block gathered for it)
PARQUET_ROWS = 1 << 16
#: file name endings written as Parquet; anything else is CSV
PARQUET_SUFFIXES = (".parquet", ".pq")


#: endings of figure files (dmservo plot, simulate --plot): never a result table's name
FIGURE_SUFFIXES = (".png", ".svg", ".pdf")


def result_writer(path: Path | str, inputs: Mapping[str, Path | str | None] | None = None) -> CsvWriter | ParquetWriter:
    """The writer for ``path``: Parquet for ``.parquet``/``.pq``, else CSV.  Refused before the run
    (ValueError): a figure's name (a CSV named ``r.png`` would then be overwritten by the plot, or
    taken for one), and one of the run's ``inputs`` (``{what: path}``: the SSP or FMU, an input
    table; :func:`~orchestrator.fileio.inputs_problem`)."""
    from .fileio import inputs_problem

    name = os.fspath(path)
    if name.lower().endswith(FIGURE_SUFFIXES):
        raise ValueError(f"output file {name}: a figure's name; the result is a table: name it .csv, or .parquet "
                         "or .pq for Parquet (the plot has its own name: simulate --plot-output)")
    why = inputs_problem({"output file": path}, dict(inputs or {}))
    if why:
        raise ValueError(why)
    if name.lower().endswith(PARQUET_SUFFIXES):
        return ParquetWriter(path)
    return CsvWriter(path)


class ProgressBar:
    """A tqdm progress bar on ``stream`` (default stderr): simulated time against its total, and
    the rate in simulated s per wall s.  Shown only when ``stream`` is a terminal, and only once the
    run has taken ``delay`` s (a short run prints nothing); ``tqdm`` is imported only then.

    The bar is updated about 500 times a run, not every row: a row costs one counter decrement."""

    def __init__(self, stream=None, delay: float = 2.0, updates: int = 500) -> None:
        import sys

        self.stream = stream if stream is not None else sys.stderr
        self.delay = delay
        self.updates = updates
        self.bar = None
        self._enabled = False

    def start(self, columns: Sequence[Column], n_rows: int) -> None:
        isatty = getattr(self.stream, "isatty", None)
        self._enabled = bool(isatty and isatty()) and n_rows > 1
        self._rows_left = n_rows
        self._t0 = None
        self._every = max(1, (n_rows - 1) // self.updates)
        self._count = 0

    def record(self, time: float, values: Sequence[Value]) -> None:
        if not self._enabled:
            return
        if self._t0 is None:
            self._t0, self._last = time, time
            return
        if self.bar is None:  # the second row gives the interval, hence the total simulated time
            from tqdm import tqdm

            total = (time - self._t0) * (self._rows_left - 1)
            try:  # a terminal that reports no size (a bare pty): tqdm would hide the bar (0 rows)
                columns, lines = os.get_terminal_size(self.stream.fileno())
            except (AttributeError, OSError, ValueError, io.UnsupportedOperation):
                columns, lines = 0, 0
            self.bar = tqdm(total=round(total, 9), unit="s", unit_scale=False, file=self.stream, delay=self.delay,
                            ncols=columns or 80, nrows=lines or 24, leave=False, desc="simulated",
                            bar_format="{desc} {n:.3f}/{total:.3f} s |{bar}| {rate_fmt} {elapsed}<{remaining}")
        self._count += 1
        if self._count >= self._every:
            self._count = 0
            self.bar.update(time - self._last)
            self._last = time

    def record_rows(self, rows: np.ndarray) -> None:
        if not self._enabled or not len(rows):
            return
        first = 0
        while self.bar is None and first < len(rows):  # the first two rows set the bar up
            self.record(float(rows[first, 0]), ())
            first += 1
        if first < len(rows):
            self._count += len(rows) - first - 1
            self.record(float(rows[-1, 0]), ())

    def finish(self, ok: bool) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        self._enabled = False
