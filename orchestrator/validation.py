"""One validation policy: every check of an FMU or a system in one table, :data:`CHECKS`.

Each check has a code (the ``check`` of every :class:`~orchestrator.errors.Problem` it
finds), a severity, and whether a flaw it finds can change a run of this master.  ``dmservo
validate`` prints every problem; ``dmservo simulate`` refuses to run when there is an error
(:func:`blocking`), except that ``--accept-flawed-fmu`` runs an FMU whose only errors are of
checks that do not affect the run, printing them as warnings.  fmpy's ``validate_fmu`` findings
are sorted into the table by their text (:func:`fmi_problems`).
"""
from __future__ import annotations

import collections
import hashlib
import io
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

from .errors import Problem, SystemStructureError, errors_of


@dataclass(frozen=True)
class Check:
    code: str
    severity: str  # "error" or "warning"
    affects_run: bool  # False: the master does not read what it checks (an error it may run despite)
    what: str


#: every check, in the order of the README's table
CHECKS: dict[str, Check] = {c.code: c for c in (
    Check("archive", "error", True, "an `.ssp` or `.fmu` that the extraction refuses: not a zip, truncated or corrupt, "
          "an unsafe entry (absolute, `..`, backslash, link, special file), beyond the size or entry bounds"),
    Check("description", "error", True, "an FMU's modelDescription.xml missing, over 64 MiB, unreadable, not FMI 2.0 "
          "or 3.0, or without co-simulation"),
    Check("fmi.schema", "error", True, "the modelDescription violates the FMI 2.0 or 3.0 XML schema (fmpy's "
          "validation; FMI 3.0: an instantiationToken among what it requires)"),
    Check("fmi.variables", "error", True, "a variable name or value reference used twice, a start value missing or "
          "not allowed, an illegal combination of causality, variability and initial (fmpy)"),
    Check("fmi.model-structure", "error", False, "ModelStructure inconsistent: `dependencies` and `dependenciesKind` "
          "counts differ, Outputs not one per output, InitialUnknowns not the expected set (fmpy). The master reads "
          "only Outputs' `dependencies`, an output they do not list as depending on every input"),
    Check("fmi.units", "error", False, "a unit or display unit used but not defined (fmpy); the master compares unit "
          "names only"),
    Check("fmi.variable-names", "error", False, "a name that breaks the variableNamingConvention, or holds a tab or "
          "line break (fmpy); the master uses names as keys only"),
    Check("fmi.independent", "error", False, "not exactly one independent variable (fmpy); the master keeps its own time"),
    Check("fmi.other", "error", True, "any other finding of fmpy's validation"),
    Check("fmi3.types", "error", True, "an FMI 3.0 input or output of a type the master does not exchange: Int64, "
          "UInt64 and Enumeration (64-bit values, not exact in the master's doubles), Binary, Clock (Float64, "
          "Float32, Int8 to UInt32, Boolean and String are exchanged); a parameter of such a type cannot be set "
          "(`parameters`)"),
    Check("fmi3.arrays", "error", True, "an FMI 3.0 input or output with Dimension elements (an array): the master "
          "exchanges scalars; an array parameter cannot be set (`parameters`)"),
    Check("fmi3.clocks", "error", True, "FMI 3.0 clocks or clocked variables: they tick in Event Mode or Scheduled "
          "Execution, which the master does not use (it would run the FMU with its clocks never active)"),
    Check("fmi3.event-mode", "warning", False, "an FMI 3.0 FMU with `hasEventMode`: the master instantiates it with "
          "eventModeUsed = false, as FMI 3.0 allows, so it handles its events inside fmi3DoStep; a step that sets "
          "eventHandlingNeeded all the same fails naming it"),
    Check("fmi3.intermediate-update", "warning", False, "an FMI 3.0 FMU with `providesIntermediateUpdate`, "
          "`mightReturnEarlyFromDoStep`, `canReturnEarlyAfterIntermediateUpdate` or `providesEvaluateDiscreteStates`: "
          "the master passes no intermediateUpdate callback, asks for no intermediate variables and allows no early "
          "return (earlyReturnAllowed = false), so every fmi3DoStep completes its step; an early return fails naming "
          "it"),
    Check("ssd", "error", True, "SystemStructure.ssd or an .ssv not well-formed, against the SSP 1.0 schema, "
          "inconsistent (names used twice, a source outside the SSP) or using an unsupported feature"),
    Check("ssd.parameter-prefix", "warning", False, "a parameter whose name lacks its binding's prefix: ignored"),
    Check("ssd.empty-binding", "warning", False, "a parameter binding without a source or values: ignored"),
    Check("ssd.untyped-connector", "warning", False, "a connector without a type element (the FMU's type is used)"),
    Check("ssd.namespace-prefix", "warning", False, "an SSP namespace with another prefix than libcosim expects"),
    Check("ssd.no-base-step", "warning", False, "no osp:FixedStepAlgorithm baseStepSize (give --step-size)"),
    Check("connections", "error", True, "the SSD against the FMUs: an unknown component, connector or variable, "
          "causality, type or unit mismatches, an input driven twice, the system's own connectors"),
    Check("connections.unconnected-input", "warning", False, "an input no connection drives: its start value is used"),
    Check("gauss-seidel.algebraic-loop", "error", True, "outputs that depend on themselves within a step through "
          "direct feedthrough (ModelStructure): Gauss-Seidel cannot order them (Jacobi runs them)"),
    Check("parameters", "error", True, "a value that cannot be set: malformed, unknown component or variable, not "
          "settable by FMI 2.0 or 3.0 before initialization (FMI 3.0: a structural parameter, set only in "
          "Configuration Mode, which the master does not use; an array; a type it does not exchange), of the wrong "
          "type, beyond fmi2Integer (or the FMI 3.0 integer type) or the variable's min/max"),
    Check("parameters.several-bindings", "warning", False, "a component with several parameter bindings (all apply, "
          "later ones win; libcosim applies the first)"),
    Check("parameters.set-names", "warning", False, "parameter sets of different names (Ecos applies one name)"),
    Check("inputs", "error", True, "an input file that is not a table of the FMU's inputs: unreadable, a header "
          "not `time` and input names, values not numbers, times that decrease (`dmservo simulate --input-file` "
          "only: `ValueError`)"),
    Check("inputs.between-steps", "warning", False, "an input change between communication points of an FMU that "
          "cannot take a variable step: it reaches the FMU at the next point"),
    Check("settings", "error", True, "start, stop, step, output interval, step-size hints or decimation that the "
          "integer time grid cannot hold (`dmservo simulate` only: `ValueError`)"),
    Check("output-file", "error", True, "an output file that cannot be written whole (`dmservo simulate` only: "
          "`ValueError`)"),
)}

#: what the command line's flag is called, for the messages
ACCEPT_FLAG = "--accept-flawed-fmu"


def check_of(p: Problem) -> Check:
    """The table's entry of ``p`` (``fmi.other``'s severity rules for an unknown code)."""
    return CHECKS.get(p.check) or CHECKS["fmi.other"]


def harmless(p: Problem) -> bool:
    """An error of a check that does not affect the run."""
    return p.severity == "error" and not check_of(p).affects_run


def blocking(problems: list[Problem], accept_flawed_fmu: bool = False) -> list[Problem]:
    """The errors that keep ``simulate`` from running: every error, or with
    ``accept_flawed_fmu`` those of checks that affect the run."""
    return [p for p in errors_of(problems) if not (accept_flawed_fmu and harmless(p))]


def refuse_or_warn(source: str, problems: list[Problem], accept_flawed_fmu: bool, log) -> None:
    """Raise the SystemStructureError of ``problems`` if any blocks the run; else log each of
    them as a warning (the errors it runs despite, marked so)."""
    if blocking(problems, accept_flawed_fmu):
        raise SystemStructureError(source, problems)
    for p in problems:
        if p.severity == "error":
            log.warning("accepted (%s): %s", ACCEPT_FLAG, p)
        else:
            log.warning("%s", p)


# -- fmpy's findings, sorted into the table ------------------------------------------------------
_FMPY_CHECKS = (
    (r"^(ERROR|WARNING|FATAL) \(line \d+, column \d+\)", "fmi.schema"),
    (r"contains a backslash", "archive"),
    (r"dependencies|ModelStructure|referenced by the continuous state derivative", "fmi.model-structure"),
    (r"unit .* is not defined", "fmi.units"),
    (r"illegal (carriage return|line feed|tab) character|is not a legal variable name", "fmi.variable-names"),
    (r"independent variable must be defined", "fmi.independent"),
    (r"is not unique|same value reference|has no start value|combination causality|initial=\"calculated\" "
     r"but provides a start value|causality=\"independent\" but provides|is of type", "fmi.variables"),
)


def fmpy_check(message: str) -> str:
    """The code of the check that fmpy's validation ``message`` reports."""
    for pattern, code in _FMPY_CHECKS:  # re caches the compiled patterns: none compiled on a clean run
        if re.search(pattern, message):
            return code
    return "fmi.other"


# FMI 2.0's "structured" variable names (2.2.9), the grammar fmpy checks with lark, as one regular
# expression (lark's parser costs about 1 ms a name, 70 ms for the controller at each run). Inside
# quotes it accepts what fmpy's grammar does as lark reads it: the quoted characters, a backslash,
# \' , a double quote, and tab, line feed, form feed and carriage return themselves.
_BNAME = r"(?:[_a-zA-Z][_a-zA-Z0-9]*|'(?:\\'|[_a-zA-Z0-9!#$%&()*+,\-./:;<>=?@\[\]^{}|~ \\\"\t\n\f\r])+')"
_IDENTIFIER = rf"{_BNAME}(?:\[[0-9]+(?:,[0-9]+)*\])?(?:\.{_BNAME}(?:\[[0-9]+(?:,[0-9]+)*\])?)*"
_STRUCTURED = rf"(?:{_IDENTIFIER}|der\({_IDENTIFIER}(?:,[0-9]+)?\))"


def name_problems(md) -> list[str]:
    """fmpy's findings of its variable-name check (``validate_variable_names``), in its words."""
    found = []
    for v in md.modelVariables:
        if md.variableNamingConvention == "flat":
            for char, what in (("\r", "carriage return"), ("\n", "line feed"), ("\t", "tab")):
                if char in v.name:
                    found.append(f'Variable "{v.name}" (line {v.sourceline}) contains an illegal {what} character '
                                 f'(U+{ord(char):04X}).')
        elif not re.fullmatch(_STRUCTURED, v.name):
            found.append(f'"{v.name}" (line {v.sourceline}) is not a legal variable name for naming convention '
                         '"structured".')
    return found


#: fmpy's findings by the SHA-256 of the description (a sweep validates the same FMUs each run)
_FOUND: "collections.OrderedDict[bytes, tuple[str, ...]]" = collections.OrderedDict()


def fmi_problems(path: Path | str, where: str) -> list[Problem]:
    """fmpy's validation of the FMU at ``path`` (schema, variables, ModelStructure, units, names:
    what ``fmpy.validation.validate_fmu`` finds, on the bounded description, the names checked by
    :func:`name_problems`), each finding a Problem of its check, then what the master does not
    support of an FMI 3.0 FMU (:func:`fmi3_problems`).  Call it only once the archive
    checks and the bounded read passed (``fmu_problems``)."""
    from .modeldescription import model_description_bytes, store, stored

    raw = model_description_bytes(path)
    key = hashlib.sha256(raw).digest()
    if key not in _FOUND:
        kept = stored("fmpy", raw)  # another process's validation of the same description
        if isinstance(kept, list) and all(isinstance(m, str) for m in kept):
            _FOUND[key] = tuple(kept)
    if key not in _FOUND:
        from fmpy import read_model_description
        from fmpy.model_description import ValidationError

        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w", zipfile.ZIP_STORED) as zf:
            zf.writestr("modelDescription.xml", raw)
        buffer.seek(0)
        try:
            md = read_model_description(buffer, validate=True, validate_model_structure=True)
            found: tuple[str, ...] = tuple(name_problems(md))
        except ValidationError as exc:
            found = tuple(exc.problems)
            if not any(fmpy_check(m) == "fmi.schema" for m in found):  # fmpy would have checked the names too
                buffer.seek(0)
                found += tuple(name_problems(read_model_description(buffer, validate=False)))
        except Exception as exc:  # noqa: BLE001 - fmpy raises bare Exceptions for unreadable descriptions
            found = (f"cannot be validated: {exc}",)
        _FOUND[key] = found
        if not found or not found[0].startswith("cannot be validated"):  # not what lxml or fmpy lacked here
            store("fmpy", raw, list(found))
        while len(_FOUND) > 64:
            _FOUND.popitem(last=False)
    _FOUND.move_to_end(key)
    found_here = [Problem("error", where, m.strip(), fmpy_check(m)) for m in _FOUND[key]]
    from .modeldescription import read_model_info

    try:
        found_here += fmi3_problems(read_model_info(path), where)
    except ValueError:  # an unreadable description: reported as the description's problem
        pass
    return found_here


def fmi3_problems(info, where: str) -> list[Problem]:
    """What this master does not support of the FMI 3.0 FMU described by ``info`` (a
    ``ModelInfo``), each a Problem of its check (none for FMI 2.0): every name given."""
    from .modeldescription import FMI3_TYPES

    if info.fmi_version != "3.0":
        return []
    found: list[Problem] = []
    exchanged = [v for v in info.variables.values() if v.causality in ("input", "output")]
    types = [f"{v.name} ({v.causality}, {v.fmi_type})" for v in exchanged if v.fmi_type not in FMI3_TYPES]
    if types:
        found.append(Problem("error", where, f"the master does not exchange FMI 3.0 variables of these types: "
                                             f"{', '.join(types)}", "fmi3.types"))
    arrays = [f"{v.name} ({v.causality})" for v in exchanged if v.array]
    if arrays:
        found.append(Problem("error", where, f"arrays (Dimension) cannot be exchanged, the master exchanges scalars: "
                                             f"{', '.join(arrays)}", "fmi3.arrays"))
    clocks = [v.name for v in info.variables.values() if v.fmi_type == "Clock" or v.clocked]
    if clocks:
        found.append(Problem("error", where, f"clocks and clocked variables need Event Mode or Scheduled Execution, "
                                             f"which the master does not use: {', '.join(clocks)}", "fmi3.clocks"))
    if "hasEventMode" in info.unused_capabilities:
        found.append(Problem("warning", where, "hasEventMode: instantiated with eventModeUsed = false, the FMU "
                                               "handles its events inside fmi3DoStep", "fmi3.event-mode"))
    others = [c for c in info.unused_capabilities if c != "hasEventMode"]
    if others:
        found.append(Problem("warning", where, f"{', '.join(others)}: not used (no intermediateUpdate callback, "
                                               "earlyReturnAllowed = false): every fmi3DoStep completes its step",
                             "fmi3.intermediate-update"))
    return found


def check_table_markdown() -> str:
    """The README's table of the checks (kept equal to :data:`CHECKS` by a test)."""
    lines = ["| check | severity | affects the run | what |", "|---|---|---|---|"]
    for c in CHECKS.values():
        lines.append(f"| `{c.code}` | {c.severity} | {'yes' if c.affects_run else 'no'} | {c.what} |")
    return "\n".join(lines)
