"""``dmservo plot``: signals of a result file (CSV or Parquet) against time, one axis per signal.

Units: a Parquet result carries them (its ``dmservo`` metadata, written by the master); a CSV
holds only names and numbers (its content stays what ``csv.writer`` wrote), so its units come
from ``--ssp`` (the system's connectors, else its FMUs' model descriptions) or, for a
single-FMU run, ``--fmu``; without either a CSV's axes are labelled with names alone.

Default signals, for the paper's systems: the reference, the load angle, the error and the
command (variables ``theta_ref``, ``theta_m``, ``e``, ``u``), those present; a result without
any of them needs the signals named.
"""
from __future__ import annotations

import io
import json
import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

#: the variables shown by default, in this order (the paper's Figures 4-8)
DEFAULT_VARIABLES = ("theta_ref", "theta_m", "e", "u")
#: the figure formats ``--output`` takes (by the file name's ending)
FORMATS = ("png", "svg", "pdf")


def read_result(path: Path | str) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """({column: values}, {column: unit}) of a result file: Parquet by its ``.parquet``/``.pq``
    ending, else CSV.  The numbers are read exactly (float64 as written)."""
    import pyarrow as pa

    path = Path(path)
    if not path.exists():
        raise ValueError(f"result file {path}: no such file")
    if not path.is_file():  # a folder; /dev/zero would be read for ever
        raise ValueError(f"result file {path}: is {'a folder' if path.is_dir() else 'not a regular file'}, "
                         "expected a result of dmservo simulate (.csv, .parquet or .pq)")
    units: dict[str, str] = {}
    kind = "Parquet" if path.suffix.lower() in (".parquet", ".pq") else "CSV"
    try:
        if kind == "Parquet":
            import pyarrow.parquet as pq

            table = pq.read_table(path)
            meta = (table.schema.metadata or {}).get(b"dmservo")
            if meta:
                units = _units_of(path, meta)
            for f in table.schema:
                if f.metadata and b"unit" in f.metadata:
                    units[f.name] = f.metadata[b"unit"].decode("utf-8", "replace")
        else:
            import pyarrow.csv as pacsv

            table = pacsv.read_csv(path)
    except (pa.ArrowInvalid, OSError) as exc:
        raise ValueError(f"result file {path}: cannot be read as a {kind} result: {exc}") from None
    names = table.column_names
    if not names or names[0] != "time":
        raise ValueError(f"result file {path}: expected 'time' as its first column, got {names[:1] or 'none'}")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"result file {path}: the column{'s' if len(twice) > 1 else ''} {', '.join(map(repr, twice))} "
                         "occur more than once; a result names each column once")
    if table.num_rows == 0:
        raise ValueError(f"result file {path}: no rows (only the header {','.join(names)})")
    columns = {}
    for name in names:
        col = table.column(name)
        if not (pa.types.is_floating(col.type) or pa.types.is_integer(col.type) or pa.types.is_boolean(col.type)):
            if name == "time":
                raise ValueError(f"result file {path}: its time column holds {col.type}, expected numbers (s)")
            continue  # strings are not plotted
        columns[name] = col.to_numpy(zero_copy_only=False).astype(float, copy=False)
    return columns, units


def _units_of(path: Path, meta: bytes) -> dict[str, str]:
    """The ``units`` of a Parquet result's ``dmservo`` metadata, checked: ValueError naming the
    file when it is not what the master writes (``{column: unit}``)."""
    try:
        record = json.loads(meta)
    except ValueError as exc:
        raise ValueError(f"result file {path}: its dmservo metadata is not JSON ({exc})") from None
    units = record.get("units", {}) if isinstance(record, dict) else None
    if not isinstance(units, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in units.items()):
        raise ValueError(f"result file {path}: its dmservo metadata is not what dmservo simulate writes "
                         f"(expected an object with units = {{column: unit}}, got {str(record)[:80]!r})")
    return dict(units)


def units_of_system(path: Path | str) -> dict[str, str]:
    """{``component.variable``: unit} of every connector of an SSP (units of the SSD's connectors,
    else of the FMU variables), or of every variable of an FMU (by bare name)."""
    from orchestrator.modeldescription import read_model_info

    path = Path(path)
    if path.name.lower().endswith(".fmu"):
        return {n: v.unit for n, v in read_model_info(path).variables.items() if v.unit}
    from orchestrator.system import open_system

    units = {}
    with open_system(path) as system:
        for comp in system.structure.components:
            info = system.infos.get(comp.name)
            for k in comp.connectors.values():
                unit = getattr(k, "unit", None)
                if not unit and info is not None and k.name in info.variables:
                    unit = info.variables[k.name].unit
                if unit:
                    units[f"{comp.name}.{k.name}"] = unit
    return units


def default_signals(names: Sequence[str]) -> list[str]:
    """The columns whose variable is one of :data:`DEFAULT_VARIABLES`, in that order."""
    out = []
    for var in DEFAULT_VARIABLES:
        out += [n for n in names if n != "time" and n.rpartition(".")[2] == var and n not in out]
    return out


def label(name: str, unit: str | None) -> str:
    return f"{name} [{unit}]" if unit else name


def figure(columns: Mapping[str, np.ndarray], signals: Sequence[str], units: Mapping[str, str], title: str = "",
           screen: bool = False):
    """A matplotlib Figure: one axis per signal, sharing the time axis.  ``screen``: a pyplot
    figure, for ``plt.show()``; else a bare Figure (no GUI backend is loaded, nothing global)."""
    size = (8, 1.6 + 1.7 * len(signals))
    if screen:
        import matplotlib.pyplot as plt

        fig = plt.figure(figsize=size, layout="constrained")
    else:
        from matplotlib.figure import Figure

        fig = Figure(figsize=size, layout="constrained")
    axes = fig.subplots(len(signals), 1, sharex=True, squeeze=False)[:, 0]
    t = columns["time"]
    for ax, name in zip(axes, signals):
        ax.plot(t, columns[name], linewidth=1.0)
        ax.set_ylabel(label(name, units.get(name)))
        ax.grid(True, linewidth=0.3)
    axes[-1].set_xlabel(label("time", units.get("time", "s")))
    if title:
        axes[0].set_title(title)
    return fig


def _listed(names, at_most: int = 20) -> str:
    """Column names for a message: the first ``at_most``, then how many more; "no numeric column
    besides time" for none."""
    names = list(names)
    if not names:
        return "no numeric column besides time"
    more = len(names) - at_most
    return ", ".join(names[:at_most]) + (f" and {more} more" if more > 0 else "")


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def plot_result(result: Path | str, signals: Sequence[str] = (), output: Path | str | None = None,
                units_from: Path | str | None = None, units: Mapping[str, str] | None = None) -> Path | None:
    """Draw ``signals`` (default :func:`default_signals`) of the result file; write the figure to
    ``output`` (its format by its ending, through the atomic writer) or show it on the screen.
    Without ``output`` and without a display the figure goes to the result's name with ``.png``.
    Returns the file written, or None when shown."""
    from orchestrator.fileio import inputs_problem, write_atomic

    result = Path(result)
    if output is not None:
        fmt = Path(output).suffix.lower().lstrip(".")
        if fmt not in FORMATS:
            raise ValueError(f"--output {output}: expected a file name ending in "
                             f"{', '.join('.' + f for f in FORMATS)}")
    figure_file = output if output is not None else (None if has_display() else result.with_suffix(".png"))
    why = inputs_problem({"--output" if output is not None else "the figure": figure_file},
                         {"RESULT": result, "--ssp/--fmu": units_from})
    if why:
        raise ValueError(why)
    columns, file_units = read_result(result)
    merged = dict(file_units)
    if units_from is not None:
        merged.update(units_of_system(units_from))
    merged.update(units or {})
    names = list(columns)
    if signals:
        missing = [s for s in signals if s not in columns]
        if missing:
            raise ValueError(f"{result}: no column {', '.join(map(repr, missing))} "
                             f"(it has: {_listed(n for n in names if n != 'time')})")
        chosen = list(signals)
    else:
        chosen = default_signals(names)
        if not chosen:
            raise ValueError(f"{result}: none of the default signals ({', '.join(DEFAULT_VARIABLES)}) is in it: "
                             f"name the columns to plot (it has: {_listed(n for n in names if n != 'time')})")
    if output is None and has_display():
        import matplotlib.pyplot as plt

        figure(columns, chosen, merged, title=result.name, screen=True)
        plt.show()
        return None
    fig = figure(columns, chosen, merged, title=result.name)
    if output is None:
        output = result.with_suffix(".png")
    fmt = Path(output).suffix.lower().lstrip(".")
    buffer = io.BytesIO()
    fig.savefig(buffer, format=fmt)
    return write_atomic(output, buffer.getvalue(), "figure")
