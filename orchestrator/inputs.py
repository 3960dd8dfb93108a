"""Input signals for a single FMU run (``dmservo simulate X.fmu --input-file in.csv``).

:class:`SignalSource` is a :class:`~orchestrator.components.Component` with no FMU
behind it: its outputs are the columns of an input table, and the master links them to the FMU's
inputs like any connection.  The values at a communication point ``t`` follow fmpy's
``simulate_fmu`` (``fmpy.simulation.Input``): a row at ``t`` gives its value (of two rows at the
same time, the later: the value after the jump); between rows a continuous Real is interpolated
linearly and anything else holds the row before; before the first row the first value holds,
after the last the last.  Its outputs are ``continuous`` to the master, so that the FMU is given
the value at ``t_n`` for the step from ``t_n``, under both algorithms.

The table is a CSV file as the FMI cross-check's ``<Model>_in.csv``: a header, time first and
non-decreasing, then one column per FMU input (by name, quoted or not): numbers, the text itself
for a String input.  :func:`input_change_times` gives the times at which the inputs jump, as
fmpy's ``Input.findEvents`` finds them.
"""
from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from .modeldescription import Value, VariableInfo

#: rows closer than this to ``t`` count as at ``t`` (the grid's own resolution)
TIME_TOLERANCE = 1e-9


#: the largest input table read, in bytes: far more than any table of inputs a person or a tool
#: writes for one FMU run (a day at 1 ms with two inputs is about 4 GB only as text with 17 digits)
MAX_INPUT_BYTES = 1 << 30


def read_signals(path: Path | str, inputs: Mapping[str, VariableInfo]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(times, {input name: values}) of the CSV file at ``path``; ValueError naming the problem
    (line, column) when it is not such a table or names a variable that is no input of the FMU.

    Read a row at a time into arrays of doubles (memory: 8 bytes a value, not the rows' text);
    only a regular file of at most :data:`MAX_INPUT_BYTES` is read.  A byte-order mark (Excel's
    CSV) is no part of the first column's name.  Numbers follow the project's one grammar
    (``literals``: ``1_0``, other scripts' digits and blanks are refused)."""
    import stat
    from array import array

    from .literals import REAL_EXPECTED, parse_real

    path = Path(path)
    try:
        f = open(path, newline="", encoding="utf-8-sig")
    except IsADirectoryError:
        raise ValueError(f"input file {path}: is a folder, expected a CSV file") from None
    except OSError as exc:
        raise ValueError(f"input file {path}: {exc.strerror or exc}") from None
    with f:
        st = os.fstat(f.fileno())
        if not stat.S_ISREG(st.st_mode):
            kind = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file"
            raise ValueError(f"input file {path}: is {kind}, expected a CSV file")
        if st.st_size > MAX_INPUT_BYTES:
            raise ValueError(f"input file {path}: {st.st_size} bytes, more than the {MAX_INPUT_BYTES} read for an "
                             "input table")
        reader = csv.reader(f)
        try:
            first = next(reader, None)
            if not first:
                raise ValueError(f"input file {path}: empty, expected a header 'time,<input>,...' and rows")
            header = [h.strip() for h in first]
            if header[0].lower() != "time" or len(header) < 2:
                raise ValueError(f"input file {path}: the header {','.join(header)!r} must be 'time' then the "
                                 "inputs' names")
            unknown = [h for h in header[1:] if h not in inputs]
            if unknown:
                raise ValueError(f"input file {path}: {', '.join(map(repr, unknown))} "
                                 f"{'is no input' if len(unknown) == 1 else 'are no inputs'} of the FMU "
                                 f"(its inputs: {', '.join(inputs) or 'none'})")
            if len(set(header)) != len(header):
                raise ValueError(f"input file {path}: a column is named twice in {','.join(header)!r}")
            text = {i for i, h in enumerate(header) if i and inputs[h].type == "String"}  # kept as they are
            columns = [[] if i in text else array("d") for i in range(len(header))]
            for line, row in enumerate(reader, start=2):
                if not row:
                    continue
                if len(row) != len(header):
                    raise ValueError(f"input file {path}:{line}: {len(row)} values, expected {len(header)}")
                for i, (name, column, cell) in enumerate(zip(header, columns, row)):
                    if i in text:
                        column.append(cell)
                        continue
                    try:
                        value = parse_real(cell)
                    except ValueError:
                        raise ValueError(f"input file {path}:{line}: expected numbers, got {cell!r} in column {name!r} "
                                         f"(expected {REAL_EXPECTED})") from None
                    if not math.isfinite(value):
                        raise ValueError(f"input file {path}:{line}: expected finite numbers, got {','.join(row)!r}")
                    column.append(value)
        except UnicodeDecodeError as exc:
            raise ValueError(f"input file {path}: not a UTF-8 text file ({exc.reason})") from None
        except csv.Error as exc:
            raise ValueError(f"input file {path}:{reader.line_num}: not a CSV row ({exc})") from None
        except OSError as exc:
            raise ValueError(f"input file {path}: {exc.strerror or exc}") from None
    if not columns[0]:
        raise ValueError(f"input file {path}: no rows after the header")
    times = np.frombuffer(columns[0], dtype=float)
    back = np.flatnonzero(np.diff(times) < 0)
    if len(back):
        raise ValueError(f"input file {path}:{back[0] + 3}: time {float(times[back[0] + 1])!r} is before the row above "
                         f"({float(times[back[0]])!r}): times must not decrease")
    return times, {name: np.array(column, dtype=object) if i in text else np.frombuffer(column, dtype=float)
                   for i, (name, column) in enumerate(zip(header, columns)) if i}


def input_change_times(times: np.ndarray, signals: Mapping[str, np.ndarray],
                       targets: Mapping[str, VariableInfo]) -> list[float]:
    """The times at which the inputs jump (s), as fmpy's ``Input.findEvents``: a time given on two
    rows, and for an input that is not a continuous Real, each row whose value differs from the
    row before."""
    found = set(times[1:][np.diff(times) == 0].tolist())
    for name, values in signals.items():
        var = targets[name]
        if var.type == "Real" and var.variability == "continuous":
            continue
        for i in range(1, len(times)):
            if values[i] != values[i - 1]:
                found.add(float(times[i]))
    return sorted(found)


class SignalSource:
    """A component whose outputs are tabulated signals (see the module docstring)."""

    #: its outputs are functions of time alone: a run may end between its communication points
    signal_only = True

    def __init__(self, name: str, times: np.ndarray, signals: Mapping[str, np.ndarray],
                 targets: Mapping[str, VariableInfo]) -> None:
        self.name = name
        self._times = np.asarray(times, dtype=float)
        self._signals = {k: np.asarray(v, dtype=object if targets[k].type == "String" else float)
                         for k, v in signals.items()}
        self._kind = {k: targets[k] for k in signals}
        self.variables = {k: VariableInfo(k, i, v.type if v.type != "Enumeration" else "Integer", "output",
                                          "continuous", unit=v.unit)
                          for i, (k, v) in enumerate(self._kind.items())}
        self._t = 0.0

    def value(self, name: str, t: float) -> Value:
        times, values, var = self._times, self._signals[name], self._kind[name]
        i = int(np.searchsorted(times, t + TIME_TOLERANCE, side="right")) - 1  # the last row at or before t
        if i < 0:
            v = values[0]
        elif i == len(times) - 1 or abs(times[i] - t) <= TIME_TOLERANCE:
            v = values[i]
        elif var.type == "Real" and var.variability == "continuous":  # interpolated; the rest held
            t0, t1 = times[i], times[i + 1]
            v = values[i] + (values[i + 1] - values[i]) * (t - t0) / (t1 - t0)
        else:
            v = values[i]
        if var.type == "String":
            return str(v)
        if var.type == "Real":
            return float(v)
        if var.type == "Boolean":
            return bool(v)
        return int(round(v))

    # -- the Component protocol ------------------------------------------------------------------
    def instantiate(self, start_time: float, stop_time: float | None) -> None:
        self._t = start_time

    def enter_initialization_mode(self) -> None:
        pass

    def exit_initialization_mode(self) -> None:
        pass

    def getter(self, names: Sequence[str]) -> Callable[[], list[Value]]:
        names = list(names)
        return lambda: [self.value(n, self._t) for n in names]

    def setter(self, names: Sequence[str]) -> Callable[[Sequence[Value]], None]:
        raise ValueError(f"{self.name}: an input table has no variables to set ({', '.join(names)})")

    def do_step(self, t: float, h: float) -> None:
        self._t = t + h

    def terminate(self) -> None:
        pass

    def free(self) -> None:
        pass

    def last_log_message(self) -> str | None:
        return None
