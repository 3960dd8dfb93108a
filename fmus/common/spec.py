"""Variable specifications shared by the FMUs of this project (no FMI library in here).

Each FMU declares its interface once, as a tuple of :class:`Var`.  The FMU class registers
pythonfmu variables from it, the build post-processor writes units and ranges into the
modelDescription from it, and the FMU checks every value it is given against it.  The tables
in the FMU READMEs and ``fmus/INTERFACE.md`` describe the same tuples.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable

#: FMI 2.0 causalities and variabilities this project uses.
CAUSALITIES = ("parameter", "calculatedParameter", "input", "output", "local")
VARIABILITIES = ("constant", "fixed", "tunable", "discrete", "continuous")
TYPES = ("Real", "Integer", "Boolean")


@dataclass(frozen=True)
class Var:
    """One FMI scalar variable.

    ``min``/``max`` are the physical range; ``min_open``/``max_open`` make a bound exclusive
    (``J > 0`` is ``min=0, min_open=True``).  FMI's min/max attributes are inclusive, so an
    exclusive bound is written to the modelDescription as is and enforced by the FMU.
    """

    name: str
    type: str
    causality: str
    variability: str
    start: float | int | bool | None
    unit: str | None
    description: str
    min: float | None = None
    max: float | None = None
    min_open: bool = False
    max_open: bool = False

    def __post_init__(self) -> None:
        if self.type not in TYPES:
            raise ValueError(f"Var {self.name!r}: type must be one of {TYPES}, got {self.type!r}")
        if self.causality not in CAUSALITIES:
            raise ValueError(f"Var {self.name!r}: causality {self.causality!r} is not one of {CAUSALITIES}")
        if self.variability not in VARIABILITIES:
            raise ValueError(f"Var {self.name!r}: variability {self.variability!r} is not one of {VARIABILITIES}")
        if self.type == "Real" and self.unit is None:
            raise ValueError(f"Var {self.name!r}: every Real needs a unit ('1' when dimensionless)")
        if self.start is not None and self.type != "Boolean":
            problem = self.range_problem(self.start)
            if problem:
                raise ValueError(f"Var {self.name!r}: start value is out of range: {problem}")

    @property
    def initial(self) -> str | None:
        """FMI 2.0 ``initial`` attribute: parameters and inputs have none, outputs are exact;
        a local without a start value (a state derivative) is calculated."""
        if self.causality in ("parameter", "input"):
            return None
        if self.causality == "calculatedParameter" or (self.causality == "local" and self.start is None):
            return "calculated"
        return "exact"

    def range_text(self) -> str:
        lo = "-inf" if self.min is None else repr(self.min)
        hi = "inf" if self.max is None else repr(self.max)
        return f"{'(' if self.min_open or self.min is None else '['}{lo}, {hi}{')' if self.max_open or self.max is None else ']'}"

    def range_problem(self, value: float | int) -> str | None:
        """A message naming the variable, the value and the allowed range, or None if fine."""
        if self.type == "Boolean":
            return None
        v = float(value)
        if math.isnan(v) or math.isinf(v):
            return f"{self.name} = {value!r} is not a finite number (allowed range {self.range_text()})"
        if self.min is not None and (v < self.min or (self.min_open and v == self.min)):
            return f"{self.name} = {value!r} is outside the allowed range {self.range_text()}"
        if self.max is not None and (v > self.max or (self.max_open and v == self.max)):
            return f"{self.name} = {value!r} is outside the allowed range {self.range_text()}"
        return None


def quoted(value: float) -> str:
    """A default as a description quotes it: ``%g``, small values as the paper writes them (1.8e-4)."""
    if value != 0 and abs(value) <= 1e-3:
        mantissa, exponent = f"{value:e}".split("e")
        return f"{mantissa.rstrip('0').rstrip('.')}e{int(exponent)}"
    return f"{value:g}"


def by_name(variables: Iterable[Var]) -> dict[str, Var]:
    """Index a spec by variable name, refusing duplicates."""
    table: dict[str, Var] = {}
    for var in variables:
        if var.name in table:
            raise ValueError(f"variable {var.name!r} is declared twice")
        table[var.name] = var
    return table


def real(name, causality, variability, start, unit, description, **kw) -> Var:
    return Var(name, "Real", causality, variability, start, unit, description, **kw)


def parameter(name, start, unit, description, tunable=False, **kw) -> Var:
    return Var(name, "Real", "parameter", "tunable" if tunable else "fixed", start, unit, description, **kw)
