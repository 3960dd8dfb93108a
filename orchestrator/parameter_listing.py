"""Every parameter of a system or an FMU with its value and where the value comes from (``dmservo params``).

The values are those a run would set, by the precedence of :mod:`.parameters` (command line >
the SSP's parameter sets > the FMU's start value), each with its unit, description and origin.
"""
from __future__ import annotations

import fnmatch
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

from . import errors
from .archive import check_archive
from .errors import Problem, SystemStructureError
from .modeldescription import ModelInfo, Value, read_model_info
from .parameters import COMMAND_LINE, ResolvedValue, did_you_mean, error, resolve_parameters

START_VALUE = "start value"


@dataclass(frozen=True)
class ParameterEntry:
    """One parameter: ``name`` is ``component.variable`` (the variable alone for a lone FMU)."""

    name: str
    type: str
    variability: str
    value: Value | None
    unit: str | None
    origin: str
    description: str


def _entries(component: str | None, info: ModelInfo, resolved: dict[str, ResolvedValue]) -> list[ParameterEntry]:
    out = []
    for var in info.variables.values():
        if var.causality != "parameter":
            continue
        r = resolved.get(var.name)
        value, origin = (r.value, r.origin) if r is not None else (var.start, f"{START_VALUE} ({info.model_identifier})")
        out.append(ParameterEntry(f"{component}.{var.name}" if component else var.name, var.type, var.variability,
                                  value, var.unit, origin, var.description or ""))
    return out


def system_parameters(path: Path | str, overrides: Iterable[str] = ()) -> tuple[list[ParameterEntry], list[Problem]]:
    """Every parameter of every component of the SSP at ``path``, and the problems found (the
    system's own and those of ``overrides``, ``"C.V=X"`` as for ``dmservo simulate --param``)."""
    from .system import open_system

    with open_system(path) as system:
        resolved, problems = resolve_parameters(system.structure, system.infos, list(overrides))
        rows = []
        for comp in system.structure.components:
            info = system.infos.get(comp.name)
            if info is not None:
                rows += _entries(comp.name, info, resolved.get(comp.name, {}))
        return rows, list(system.problems) + problems


def fmu_parameters(path: Path | str, overrides: Iterable[str] = ()) -> tuple[list[ParameterEntry], list[Problem]]:
    """Every parameter of the FMU at ``path`` (``overrides``: ``"V=X"``)."""
    path = Path(path)
    try:
        check_archive(path)
    except ValueError as exc:
        raise SystemStructureError(str(path), [errors.error("", str(exc), "archive")]) from None
    try:
        info = read_model_info(path)
    except ValueError as exc:
        raise SystemStructureError(str(path), [errors.error("", str(exc), "description")]) from None
    model = info.model_identifier
    qualified = []
    for text in overrides:
        name, eq, value = str(text).partition("=")
        if not eq or not name.strip():
            return [], [error(COMMAND_LINE, f"--param {text!r}: expected VARIABLE=VALUE, e.g. J_m=0.03")]
        qualified.append(f"{model}.{name.strip()}={value.strip()}")
    resolved, problems = resolve_parameters(None, {model: info}, qualified)
    return _entries(None, info, resolved.get(model, {})), problems


def select(rows: Sequence[ParameterEntry], patterns: Sequence[str]) -> tuple[list[ParameterEntry], list[Problem]]:
    """The rows whose name matches one of ``patterns`` (a name, a component, or a shell-style
    pattern such as ``plant.F_*``); a pattern that matches nothing is a problem with the
    closest names."""
    if not patterns:
        return list(rows), []
    chosen, problems = set(), []
    names = [r.name for r in rows]
    components = {n.partition(".")[0] for n in names if "." in n}
    for pattern in patterns:
        hits = {n for n in names if fnmatch.fnmatchcase(n, pattern) or n.partition(".")[0] == pattern}
        if not hits:
            near = did_you_mean(pattern, names if "." in pattern else sorted(components) + names)
            problems.append(error(pattern, f"no parameter matches{near or ' (see dmservo params without names)'}"))
        chosen |= hits
    return [r for r in rows if r.name in chosen], problems


def _text(value: Value | None) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value)


def format_table(rows: Sequence[ParameterEntry]) -> list[str]:
    """The rows as aligned text: name, value, unit, origin, description."""
    head = ("parameter", "value", "unit", "origin", "description")
    cells = [(r.name, _text(r.value), r.unit or "-", r.origin, r.description) for r in rows]
    widths = [max(len(c[i]) for c in [head, *cells]) for i in range(4)]
    return ["  ".join(c[i].ljust(widths[i]) for i in range(4)) + "  " + c[4] for c in [head, *cells]]
