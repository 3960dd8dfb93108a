"""Parameter values of a run, decided in one place.

Precedence, highest first:

1. the command line (``--param plant.alpha=0.3``, or ``parameters=`` of the API);
2. the SSP's parameter bindings, in document order (a later binding of the same component wins,
   as SSP 1.0 says; names are relative to the component);
3. the FMU's start value (nothing is set).

:func:`resolve_parameters` returns the values to set, each with where it came from, and every
problem found (unknown variable, a variable that may not be set, a value of the wrong type).
"""
from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from typing import Iterable, Mapping

from . import errors
from .errors import Problem, warning
from .literals import parse_typed
from .modeldescription import ModelInfo, Value, VariableInfo, initial_of, integer_range_problem
from .structure import SystemStructure

COMMAND_LINE = "command line"


@dataclass(frozen=True)
class ResolvedValue:
    value: Value
    origin: str


def did_you_mean(name: str, candidates: Iterable[str]) -> str:
    """``"; did you mean 'J_m'?"``: the candidates equal to ``name`` but for case, else the (at
    most three) closest: those it begins, then :func:`difflib.get_close_matches` ignoring case;
    ``""`` when none is close."""
    candidates = list(dict.fromkeys(candidates))
    low = name.lower()
    close = [c for c in candidates if c.lower() == low and c != name]
    if close:
        return "; did you mean " + " or ".join(repr(c) for c in close[:3]) + "?"
    close = [c for c in candidates if c.lower().startswith(low) and low]
    lowered: dict[str, list[str]] = {}
    for c in candidates:
        lowered.setdefault(c.lower(), []).append(c)
    for match in difflib.get_close_matches(low, lowered, n=3, cutoff=0.6):
        close += [c for c in lowered[match] if c not in close and c != name]
    if not close:
        return ""
    return "; did you mean " + " or ".join(repr(c) for c in close[:3]) + "?"


def parse_assignment(text: str) -> tuple[str, str, str]:
    """``"C.V=X"`` -> ``("C", "V", "X")``; ValueError with the expected form otherwise.

    The component is the part before the first dot (component names have no dots, variable
    names may)."""
    name, sep, raw = text.partition("=")
    comp, dot, var = name.strip().partition(".")
    if not sep or not dot or not comp or not var or not raw.strip():
        raise ValueError(f"--param {text!r}: expected COMPONENT.VARIABLE=VALUE, e.g. plant.alpha=0.3")
    return comp, var.strip(), raw  # the value as typed: the grammar (literals.py) refuses blanks


def error(where: str, message: str) -> Problem:
    """An error of a value to set: every one is of the parameters' check (``validation.CHECKS``)."""
    return errors.error(where, message, "parameters")


def convert(var: VariableInfo, value: Value) -> Value:
    """``value`` (a Python value or literal text) as a value of ``var``'s type; ValueError if not.

    This is where every value the master sets before initialization is checked (``--param``, the
    SSP's parameter sets, the sweep's draws, ``Master(parameters=...)``): an Integer must fit
    fmi2Integer (ctypes would wrap it modulo 2**32) and lie within the variable's own min/max."""
    value = _as_type(var, value)
    if var.type in ("Integer", "Enumeration"):
        why = integer_range_problem(value, var.fmi_type)
        if why:
            raise ValueError(f"{var.name} is {var.type}: {why}")
        if var.min is not None and value < var.min or var.max is not None and value > var.max:
            lo = "" if var.min is None else var.min
            hi = "" if var.max is None else var.max
            raise ValueError(f"{var.name} = {value} is outside its range {lo}..{hi} (the modelDescription's min/max)")
    return value


def _as_type(var: VariableInfo, value: Value) -> Value:
    t = "Integer" if var.type == "Enumeration" else var.type
    try:
        if isinstance(value, str):  # a person's text: the one grammar of literals.py
            return parse_typed(t, value)
        if t == "Real":
            if isinstance(value, bool):
                raise ValueError("a Boolean is not a Real")
            out = float(value)
            if not math.isfinite(out):
                raise ValueError(f"{value!r} is not a finite number")
            return out
        if t == "Integer":
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise ValueError(f"{value!r} is not an Integer")
            return int(value)
        if t == "Boolean":
            if isinstance(value, bool) or value in (0, 1):
                return bool(value)
            raise ValueError(f"{value!r} is not a Boolean (true, false, 1, 0)")
        return str(value)
    except ValueError as exc:
        raise ValueError(f"{var.name} is {var.type}: {exc}") from None


def settable_problem(var: VariableInfo) -> str | None:
    """Why ``var`` may not be given a value before initialization, or None.

    FMI 2.0 (the table of fmi2SetXXX in the state Instantiated, where the master sets values):
    an input, or a variable that is not constant and whose ``initial`` is "exact" or "approx"
    (parameters; outputs and states with a start value the FMU takes, e.g. an oscillator's
    initial position).  ``initial`` is the declared one or the standard's default for its
    causality and variability (fmpy fills it in), as fmpy's ``simulate_fmu`` decides."""
    if var.variability == "constant":
        return f"{var.name} is a constant"
    if var.fmi_type is not None:  # FMI 3.0
        from .modeldescription import FMI3_TYPES

        if var.causality == "structuralParameter":
            return (f"{var.name} is a structural parameter: FMI 3.0 sets those in Configuration Mode, which this "
                    "master does not use (its start value applies)")
        if var.array:
            return f"{var.name} is an array (Dimension): the master sets scalars only"
        if var.fmi_type not in FMI3_TYPES:
            return f"{var.name} is {var.fmi_type}, a type the master does not exchange"
    initial = initial_of(var)
    if var.causality == "input" or initial in ("exact", "approx"):
        return None
    initial = f'initial="{initial}"' if initial else "no initial value"
    version = "FMI 3.0" if var.fmi_type is not None else "FMI 2.0"
    return (f"{var.name} ({var.causality}, {initial}) cannot be set: {version} lets a master set inputs and "
            'variables with initial="exact" or "approx" before initialization')


def resolve_parameters(
    structure: SystemStructure | None,
    infos: Mapping[str, ModelInfo | None],
    overrides: Iterable[str] | Mapping[str, Value] = (),
) -> tuple[dict[str, dict[str, ResolvedValue]], list[Problem]]:
    """The values to set per component (``{component: {variable: ResolvedValue}}``) and problems.

    ``overrides`` are ``"C.V=X"`` strings or a mapping ``{"C.V": value}``.
    """
    problems: list[Problem] = []
    out: dict[str, dict[str, ResolvedValue]] = {name: {} for name in infos}

    def put(comp: str, var_name: str, raw: Value, origin: str, where: str, ssv_type: str | None = None) -> None:
        info = infos.get(comp)
        if info is None:
            if comp not in infos:
                problems.append(error(where, f"unknown component {comp!r} (components: {', '.join(infos) or 'none'})"
                                             f"{did_you_mean(comp, infos)}"))
            return  # an FMU that could not be read is reported elsewhere
        var = info.variables.get(var_name)
        if var is None:
            problems.append(error(where, f"component {comp!r} has no variable {var_name!r}"
                                         f"{did_you_mean(var_name, info.variables)}"))
            return
        why = settable_problem(var)
        if why:
            problems.append(error(where, f"{comp}: {why}"))
            return
        if ssv_type is not None and ssv_type != var.type and not (ssv_type == "Integer" and var.type in ("Real", "Enumeration")):
            problems.append(error(where, f"type mismatch: {comp}.{var_name} is {var.type}, the parameter set gives {ssv_type}"))
            return
        try:
            value = convert(var, raw)
        except ValueError as exc:
            problems.append(error(where, str(exc)))
            return
        out[comp][var_name] = ResolvedValue(value, origin)

    if structure is not None:
        for comp in structure.components:
            if len(comp.parameter_sets) > 1:
                problems.append(warning(comp.name, f"{len(comp.parameter_sets)} parameter bindings: all are applied "
                                                   "(later ones win); libcosim applies only the first",
                                                   "parameters.several-bindings"))
            for pset in comp.parameter_sets:
                for p in pset.values:
                    put(comp.name, p.name, p.value, f"parameter set {pset.name!r} ({p.origin})", p.origin, p.type)
        names = {pset.name for comp in structure.components for pset in comp.parameter_sets}
        if len(names) > 1:
            problems.append(warning(structure.ssd_path.name, f"parameter sets have different names {sorted(names)}: "
                                                             "Ecos applies one named set across components",
                                                             "parameters.set-names"))

    items = overrides.items() if isinstance(overrides, Mapping) else [(None, o) for o in overrides]
    for key, value in items:
        try:
            if key is None:
                comp, var, raw = parse_assignment(value)
                value = raw
            else:
                comp, dot, var = key.partition(".")
                if not dot:
                    raise ValueError(f"parameter {key!r}: expected COMPONENT.VARIABLE")
        except ValueError as exc:
            problems.append(error(COMMAND_LINE, str(exc)))
            continue
        put(comp, var, value, COMMAND_LINE, f"{COMMAND_LINE} {comp}.{var}")
    return out, problems
