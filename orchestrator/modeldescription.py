"""What the master reads of an FMU's ``modelDescription.xml``: its variables and units.

:func:`read_model_info` gives a :class:`ModelInfo` (FMI version, model identifier, GUID or
instantiation token, whether the FMU can get and set its state, the unit definitions) with one
:class:`VariableInfo` per variable: name, value reference, type, causality, variability, start,
unit, initial and bounds, in the FMI standard's words.  FMI 2.0 and FMI 3.0 co-simulation FMUs
are read; an FMI 3.0 variable's ``type`` is the FMI 2.0 / SSP 1.0 type of its values (Float64 and
Float32 are Real, the integer types of at most 32 bits Integer), its own type is ``fmi_type``, so
that connections, parameter sets and the result columns treat both versions alike; what the
master cannot exchange (64-bit integers, Enumerations, Binary, Clocks, arrays) keeps its FMI 3.0
type and is refused where it would be used (``validation.fmi3_problems``).  The description is read with a bound
(:func:`model_description_bytes`) before fmpy's parser sees it, and parsed once per content.
The checks (``checks.py``), the parameter resolution (``parameters.py``), the recorders and the
FMU adapter (``fmu.py``) all work on these records; nothing here loads a binary.  What a parse
gives is also kept on disk, in the user's trusted cache (:func:`stored`), so that a new process
reading the same description imports neither fmpy nor lxml.
"""
from __future__ import annotations

import collections
import dataclasses
import functools
import hashlib
import importlib.util
import io
import json
import os
import stat
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

from .archive import read_bounded, read_member
from .errors import ArchiveError

#: a value of an FMI 2.0 scalar variable as Python holds it (Real, Integer/Enumeration, Boolean, String)
Value = float | int | bool | str

#: FMI 3.0 types the master exchanges, by the FMI 2.0 / SSP 1.0 type of their values
FMI3_TYPES = {"Float64": "Real", "Float32": "Real", "Int8": "Integer", "UInt8": "Integer", "Int16": "Integer",
              "UInt16": "Integer", "Int32": "Integer", "UInt32": "Integer", "Boolean": "Boolean", "String": "String"}
#: the inclusive ranges of FMI 3.0's integer types the master exchanges (FMI 2.0's Integer is Int32)
INTEGER_RANGES = {"Int8": (-2 ** 7, 2 ** 7 - 1), "UInt8": (0, 2 ** 8 - 1), "Int16": (-2 ** 15, 2 ** 15 - 1),
                  "UInt16": (0, 2 ** 16 - 1), "Int32": (-2 ** 31, 2 ** 31 - 1), "UInt32": (0, 2 ** 32 - 1)}


@dataclass(frozen=True)
class VariableInfo:
    """One scalar variable as the master sees it (FMI 2.0 terms)."""

    name: str
    value_reference: int
    type: str  # Real, Integer, Boolean, String, Enumeration
    causality: str
    variability: str
    start: Value | None = None
    unit: str | None = None
    initial: str | None = None
    min: float | int | None = None  # the modelDescription's bounds (inclusive, FMI 2.0), None when absent
    max: float | int | None = None
    #: an output's inputs of direct feedthrough (ModelStructure/Outputs ``dependencies``, inputs
    #: only); None: not declared, which FMI 2.0 reads as every input; () for anything else
    depends_on: tuple[str, ...] | None = ()
    description: str | None = None
    #: FMI 3.0: the variable's own type (Float64, Int32, ...; Int64, Binary, Clock, ... which the
    #: master does not exchange); None for FMI 2.0
    fmi_type: str | None = None
    #: FMI 3.0: an array (it has Dimension elements); the master exchanges scalars only
    array: bool = False
    #: FMI 3.0: a clocked variable (its ``clocks`` attribute names the clocks it belongs to)
    clocked: bool = False


def initial_of(var: VariableInfo) -> str | None:
    """``var``'s ``initial``: as declared, else FMI 2.0's default for its causality and
    variability (parameters and constants "exact", inputs none, the rest "calculated"); fmpy
    fills in the same for the descriptions it reads."""
    if var.initial is not None:
        return var.initial
    if var.causality in ("input", "independent"):
        return None
    if var.causality == "parameter" or var.variability == "constant":
        return "exact"
    return "calculated"


#: the range of fmi2Integer (a C int, 32 bits on every FMI 2.0 platform): ctypes wraps a larger
#: Python int modulo 2**32 without a word, so every value is checked before it is set
FMI2_INTEGER_MIN, FMI2_INTEGER_MAX = -(2 ** 31), 2 ** 31 - 1


def integer_range_problem(value: int, fmi_type: str | None = None) -> str | None:
    """Why the Python int ``value`` cannot be an fmi2Integer (``fmi_type`` None) or a value of the
    FMI 3.0 integer type ``fmi_type``, or None."""
    if fmi_type is None:
        if not FMI2_INTEGER_MIN <= value <= FMI2_INTEGER_MAX:
            return (f"{value} is outside the range of fmi2Integer (32 bits: "
                    f"{FMI2_INTEGER_MIN}..{FMI2_INTEGER_MAX})")
        return None
    lo, hi = INTEGER_RANGES.get(fmi_type, (None, None))
    if lo is not None and not lo <= value <= hi:
        return f"{value} is outside the range of fmi3{fmi_type} ({lo}..{hi})"
    return None


@dataclass(frozen=True)
class ModelInfo:
    """What the checks need of an FMU: its identity, variables and unit definitions."""

    model_identifier: str
    guid: str
    variables: Mapping[str, VariableInfo]
    units: Mapping[str, dict[str, float]]
    can_get_set_state: bool = False
    #: the CoSimulation capability flag: steps of any length (to input change times, a shorter last step)
    can_handle_variable_step: bool = False
    #: the DefaultExperiment's (startTime, stopTime, stepSize), each None when absent
    default_experiment: tuple[float | None, float | None, float | None] = (None, None, None)
    #: "2.0" or "3.0"; ``guid`` is FMI 3.0's instantiationToken
    fmi_version: str = "2.0"
    #: FMI 3.0 CoSimulation capabilities the master does not use, by their attribute names
    #: (hasEventMode, providesIntermediateUpdate, mightReturnEarlyFromDoStep, ...)
    unused_capabilities: tuple[str, ...] = ()


def _convert_start(type_: str, start) -> Value | None:
    if start is None:
        return None
    try:
        if type_ == "Real":
            return float(start)
        if type_ in ("Integer", "Enumeration"):
            return int(start)
        if type_ == "Boolean":
            return start in (True, "true", "1", 1)
    except (TypeError, ValueError):
        return None
    return str(start)


def _bound(type_: str, *texts) -> float | int | None:
    """The first of ``texts`` (the variable's min/max, then its declared type's) as a number."""
    for text in texts:
        if text is None:
            continue
        try:
            return float(text) if type_ == "Real" else int(text)
        except (TypeError, ValueError):
            return None  # fmpy's validation reports a malformed bound
    return None


#: parsed model descriptions by the SHA-256 of modelDescription.xml (a run reads each FMU's
#: description again from a fresh extraction of the SSP; parsing it is the costly part)
_INFOS: "collections.OrderedDict[bytes, ModelInfo]" = collections.OrderedDict()
_INFOS_KEPT = 64


def model_description_bytes(fmu_path: Path | str) -> bytes:
    """The modelDescription.xml of an FMU (archive or extracted folder), read with a bound
    (:data:`~orchestrator.archive.MAX_XML_BYTES`); ArchiveError (a ValueError) if the
    archive is unusable, the file missing or too large."""
    fmu_path = Path(fmu_path)
    if fmu_path.is_dir():
        md = fmu_path / "modelDescription.xml"
        if not md.is_file():
            raise ArchiveError(f"{fmu_path}: has no modelDescription.xml")
        return read_bounded(md, f"{fmu_path.name}: modelDescription.xml")
    return read_member(fmu_path, "modelDescription.xml")


def _copy(info: ModelInfo) -> ModelInfo:
    return dataclasses.replace(info, variables=dict(info.variables), units={k: dict(v) for k, v in info.units.items()})


# -- what a parse gave, kept in the trusted cache ------------------------------------------------
_STORED_LIMIT = 64 << 20


@functools.lru_cache(maxsize=None)
def _stored_folder() -> Path | None:
    from fmus.common import cachedir

    return cachedir.cache_folder("fmu-descriptions")


@functools.lru_cache(maxsize=None)
def fmpy_folder() -> Path:
    """fmpy's package folder (its schemas), found without importing fmpy: that import costs a
    run's start 30-40 ms (numpy, attrs, its simulation module)."""
    spec = importlib.util.find_spec("fmpy")
    if spec is None or spec.origin is None:
        raise ImportError("fmpy is not installed: pip install fmpy")
    return Path(spec.origin).parent


@functools.lru_cache(maxsize=None)
def _readers_digest() -> bytes:
    """The code a stored parse depends on: fmpy's version (its package's ``__init__.py``) and the
    two modules that read with it."""
    h = hashlib.sha256(b"dmservo stored descriptions\0")
    for path in (fmpy_folder() / "__init__.py", __file__, Path(__file__).with_name("validation.py")):
        h.update(Path(path).read_bytes())
    return h.digest()


def _stored_path(kind: str, raw: bytes) -> Path | None:
    folder = _stored_folder()
    if folder is None:
        return None
    return folder / f"{hashlib.sha256(_readers_digest() + raw).hexdigest()}.{kind}.json"


def stored(kind: str, raw: bytes):
    """What was stored for the description ``raw`` under ``kind`` by :func:`store` (a parse by
    this code and this fmpy), or None: nothing stored, no trusted cache, or an entry that is not
    a regular file of this user that no one else can write, or is not JSON."""
    path = _stored_path(kind, raw)
    if path is None:
        return None
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError:
        return None
    try:
        st = os.fstat(fd)
        uid = os.getuid() if hasattr(os, "getuid") else None
        if (not stat.S_ISREG(st.st_mode) or (uid is not None and st.st_uid != uid)
                or st.st_mode & (stat.S_IWGRP | stat.S_IWOTH) or st.st_size > _STORED_LIMIT):
            return None
        with os.fdopen(fd, "rb", closefd=False) as f:
            return json.loads(f.read())
    except (OSError, ValueError):
        return None
    finally:
        os.close(fd)


def store(kind: str, raw: bytes, value) -> None:
    """Keep ``value`` (JSON) for the description ``raw`` under ``kind``, written whole or not at
    all; nothing when there is no trusted cache or it cannot be written."""
    from fmus.common.atomic import replace_bytes

    path = _stored_path(kind, raw)
    if path is not None:
        try:
            replace_bytes(path, json.dumps(value).encode())
        except (OSError, TypeError, ValueError):
            pass


def _info_as_json(info: ModelInfo) -> dict:
    return {"model_identifier": info.model_identifier, "guid": info.guid, "units": info.units,
            "can_get_set_state": info.can_get_set_state, "can_handle_variable_step": info.can_handle_variable_step,
            "default_experiment": list(info.default_experiment), "fmi_version": info.fmi_version,
            "unused_capabilities": list(info.unused_capabilities),
            "variables": [[getattr(v, f.name) for f in dataclasses.fields(VariableInfo)]
                          for v in info.variables.values()]}


def _info_of_json(d: dict) -> ModelInfo | None:
    try:
        variables = {}
        for fields in d["variables"]:
            v = VariableInfo(*fields)
            if v.depends_on is not None:
                v = dataclasses.replace(v, depends_on=tuple(v.depends_on))
            variables[v.name] = v
        return ModelInfo(d["model_identifier"], d["guid"], variables, d["units"], bool(d["can_get_set_state"]),
                         bool(d["can_handle_variable_step"]), tuple(d["default_experiment"]), str(d["fmi_version"]),
                         tuple(d["unused_capabilities"]))
    except (KeyError, TypeError, ValueError):
        return None


def read_model_info(fmu_path: Path | str) -> ModelInfo:
    """The model description of an FMU (file or extracted folder); raises ValueError if unusable.

    A description read before (the same bytes) is not parsed again, in this process or, through
    the trusted cache (:func:`stored`), in another.  Only the bounded bytes of
    :func:`model_description_bytes` reach fmpy's parser (wrapped in a one-entry zip in memory:
    fmpy takes a file object as an FMU), never the FMU itself, which fmpy would read unbounded."""
    raw = model_description_bytes(fmu_path)
    key = hashlib.sha256(raw).digest()
    if key in _INFOS:
        _INFOS.move_to_end(key)
        return _copy(_INFOS[key])
    kept = stored("info", raw)
    info = _info_of_json(kept) if isinstance(kept, dict) else None
    if info is None:
        info = _parse_model_info(Path(fmu_path).name, raw)
        store("info", raw, _info_as_json(info))
    _INFOS[key] = _copy(info)
    while len(_INFOS) > _INFOS_KEPT:
        _INFOS.popitem(last=False)
    return info


def _parse_model_info(name: str, raw: bytes) -> ModelInfo:
    from fmpy import read_model_description

    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_STORED) as zf:
        zf.writestr("modelDescription.xml", raw)
    buffer.seek(0)
    fmu_path = Path(name)  # for the messages below
    try:
        md = read_model_description(buffer, validate=False)
    except Exception as exc:  # fmpy raises bare Exceptions for unreadable descriptions
        raise ValueError(f"cannot read the modelDescription of {Path(fmu_path).name}: {exc}") from None
    version = "3.0" if md.fmiVersion.startswith("3.") else md.fmiVersion
    if version not in ("2.0", "3.0"):
        raise ValueError(f"{Path(fmu_path).name} is FMI {md.fmiVersion}; only FMI 2.0 and 3.0 are supported")
    if md.coSimulation is None:
        raise ValueError(f"{Path(fmu_path).name} does not support co-simulation")
    fmi3 = version == "3.0"
    # an output the ModelStructure does not list, or lists without dependencies: every input
    dependencies = {u.variable.name: u.dependencies for u in md.outputs if u.variable is not None}
    variables = {}
    for v in md.modelVariables:
        declared = v.declaredType
        fmi_type = v.type if fmi3 else None
        type_ = FMI3_TYPES.get(v.type, v.type) if fmi3 else v.type
        numeric = type_ in ("Real", "Integer", "Enumeration") and (not fmi3 or v.type in FMI3_TYPES)
        bounds = ((None, None) if not numeric else
                  (_bound(type_, v.min, getattr(declared, "min", None)),
                   _bound(type_, v.max, getattr(declared, "max", None))))
        array = fmi3 and bool(getattr(v, "dimensions", None))
        start = None if array or (fmi3 and v.type not in FMI3_TYPES) else _convert_start(type_, v.start)
        variables[v.name] = VariableInfo(
            v.name, int(v.valueReference), type_, v.causality or "local", v.variability or "continuous",
            start, v.unit or (declared.unit if declared is not None else None), v.initial,
            *bounds, depends_on=_inputs_of(dependencies.get(v.name)) if v.causality == "output" else (),
            description=v.description, fmi_type=fmi_type, array=array,
            clocked=fmi3 and bool(getattr(v, "clocks", None)))
    units = {}
    for u in md.unitDefinitions:
        b = u.baseUnit
        units[u.name] = {} if b is None else {
            k: float(getattr(b, k)) for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad", "factor", "offset")
            if getattr(b, k, None) not in (None, 0, 0.0) or k in ("factor",)
        }
    exp = md.defaultExperiment
    experiment = tuple(None if exp is None or getattr(exp, k) is None else float(getattr(exp, k))
                       for k in ("startTime", "stopTime", "stepSize"))
    cs = md.coSimulation
    unused = tuple(name for name in _FMI3_UNUSED if fmi3 and getattr(cs, name, False))
    return ModelInfo(cs.modelIdentifier, md.guid or "", variables, units,
                     bool(cs.canGetAndSetFMUstate),
                     bool(cs.canHandleVariableCommunicationStepSize), experiment, version, unused)


#: FMI 3.0 CoSimulation capabilities this master leaves unused: it instantiates with
#: eventModeUsed = false and earlyReturnAllowed = false, no intermediate variables and no
#: intermediateUpdate callback (what that means for a run: ``validation.fmi3_problems``)
_FMI3_UNUSED = ("hasEventMode", "providesIntermediateUpdate", "mightReturnEarlyFromDoStep",
                "canReturnEarlyAfterIntermediateUpdate", "providesEvaluateDiscreteStates")


def _inputs_of(dependencies) -> tuple[str, ...] | None:
    """The names of the inputs among fmpy's ``Unknown.dependencies`` (None stays None)."""
    if dependencies is None:
        return None
    return tuple(d.name for d in dependencies if d.causality == "input")


