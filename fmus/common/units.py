"""The units this project's FMUs use, as FMI 2.0 BaseUnit exponents (kg, m, s, A, rad).

The build writes ``UnitDefinitions`` from this table, so that a tool can check units on a
connection.  A unit not listed here is a build error: every unit used must be defined.
"""
from __future__ import annotations

#: unit name -> (BaseUnit exponents, factor).  "1" is the FMI spelling of dimensionless.
UNITS: dict[str, dict[str, int]] = {
    "1": {},
    "s": {"s": 1},
    "1/s": {"s": -1},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N.m/rad": {"kg": 1, "m": 2, "s": -2, "rad": -1},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "kg.m2": {"kg": 1, "m": 2},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1},
    "V/rad": {"kg": 1, "m": 2, "s": -3, "A": -1, "rad": -1},
    "V.s/rad": {"kg": 1, "m": 2, "s": -2, "A": -1, "rad": -1},
    "A": {"A": 1},
    "A/s": {"A": 1, "s": -1},
    "Ohm": {"kg": 1, "m": 2, "s": -3, "A": -2},
    "H": {"kg": 1, "m": 2, "s": -2, "A": -2},
    "N.m/A": {"kg": 1, "m": 2, "s": -2, "A": -1},
    "s/rad": {"s": 1, "rad": -1},
    "1/rad": {"rad": -1},
    "rad/V": {"rad": 1, "kg": -1, "m": -2, "s": 3, "A": 1},
    "rad2/V2": {"rad": 2, "kg": -2, "m": -4, "s": 6, "A": 2},
}
