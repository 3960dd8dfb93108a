"""The reference result of ``sine_facac``: a committed run that a fresh one is compared against.

``ssp/sine_facac/reference.csv`` holds the run of the built ``sine_facac.ssp`` with the project's
master at its defaults (Gauss-Seidel, the SSP's 1 ms base step, 0 to 10 s), recorded every
:data:`OUTPUT_INTERVAL` (10 ms): ``time`` (s) and :data:`COLUMNS` (rad, V, N.m), each number as
its shortest round-trip ``repr``.  ``tests/unit/test_reference.py`` runs the system afresh and compares,
so that an unintended change of behaviour fails a test.  After an intended change, regenerate::

    dmservo build && python -m ssp.reference

(``--ssp`` another packed ``sine_facac.ssp``, ``--output`` another file) and say in the commit why
the numbers moved.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ssp import SOURCES

SYSTEM = "sine_facac"
#: reference angle, load angle (rad), command (V), the two gear contact torques (N.m)
COLUMNS = ("scenario.theta_ref", "plant.theta_m", "controller.u", "plant.tau_1", "plant.tau_2")
OUTPUT_INTERVAL = 0.01  # s
#: the committed file, next to the system's SSD (shipped with it as package data)
PATH = SOURCES / SYSTEM / "reference.csv"


def run(ssp: Path | str):
    """The reference run of the packed ``ssp``: a structured array with ``time`` and :data:`COLUMNS`."""
    from orchestrator import simulate

    return simulate(ssp, output_interval=OUTPUT_INTERVAL, record=list(COLUMNS)).data


def csv_text(data) -> str:
    names = ("time", *COLUMNS)
    lines = [",".join(names)]
    lines += [",".join(repr(float(row[n])) for n in names) for row in data]
    return "\n".join(lines) + "\n"


def read(path: Path | str = PATH) -> dict[str, np.ndarray]:
    """The columns of a reference file, by name, as float arrays."""
    with open(path) as f:
        header = f.readline().strip().split(",")
    if tuple(header) != ("time", *COLUMNS):
        raise ValueError(f"{path}: columns {header}, expected {['time', *COLUMNS]}: regenerate it "
                         "with python -m ssp.reference")
    values = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {name: values[:, i] for i, name in enumerate(header)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ssp.reference", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ssp", type=Path, default=Path("build") / "ssp" / f"{SYSTEM}.ssp",
                    help="the packed system to run (default: %(default)s, made by dmservo build)")
    ap.add_argument("--output", type=Path, default=PATH, help="the file to write (default: %(default)s)")
    args = ap.parse_args(argv)
    if not args.ssp.is_file():
        print(f"error: {args.ssp}: no such file; build it first (dmservo build) or give --ssp", file=sys.stderr)
        return 1
    from orchestrator.fileio import write_atomic

    data = run(args.ssp)
    write_atomic(args.output, csv_text(data), "reference result")
    print(f"wrote {args.output}: {len(data)} rows, time and {', '.join(COLUMNS)} of {args.ssp}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
