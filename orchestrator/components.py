"""What the master needs of a component: the :class:`Component` protocol and the FMU adapter.

The stepping algorithms see only :class:`Component`; :class:`FmuComponent` implements it for an
FMI 2.0 co-simulation FMU (one instance, extracted safely into its own temporary folder, its
binary loaded with ctypes as fmpy's ``FMU2Slave`` does; fmpy provides the model description,
the FMI types and the logger proxy), and the tests implement it with in-process fakes.  An
adapter raises :class:`~dmservo_orchestrator.errors.FmiCallError` for a status worse than
Warning; the master turns that into a :class:`~dmservo_orchestrator.errors.SimulationError`
with the time.

Reading and writing values goes through pre-built accessors (:meth:`Component.getter`,
:meth:`Component.setter`) because they run every step.  The calls of the steps (``fmi2DoStep``,
``fmi2GetReal``, ``fmi2SetReal``) go through the C helper of
:mod:`~dmservo_orchestrator.accel` (one ``Call`` object per function, instance and value
references: no ctypes, no Python frame); without it, and for Integer, Boolean and String
values, through ctypes prototypes of the adapter's own with ready-made arguments and the status
checked inline (fmpy's checked wrapper and ctypes' typed-pointer conversion cost more than the
call itself: ``docs/benchmarks.md``).  For an FMU that hosts Python (a pythonfmu-style FMU: it
ships ``resources/slavemodule.txt``) these calls keep the GIL, which the FMU takes at once
anyway; other FMUs are called with the GIL released, as fmpy does.
"""
from __future__ import annotations

import collections
import ctypes
import hashlib
import io
import itertools
import logging
import os
import shutil
import tempfile
import weakref
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Protocol, Sequence, runtime_checkable

from . import accel
from .archive import read_bounded, read_member, safe_extract
from .errors import ERROR, FATAL, WARNING, ArchiveError, FmiCallError

Value = float | int | bool | str
LOG = logging.getLogger("dmservo_orchestrator.fmu")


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


#: the range of fmi2Integer (a C int, 32 bits on every FMI 2.0 platform): ctypes wraps a larger
#: Python int modulo 2**32 without a word, so every value is checked before it is set
FMI2_INTEGER_MIN, FMI2_INTEGER_MAX = -(2 ** 31), 2 ** 31 - 1


def integer_range_problem(value: int) -> str | None:
    """Why the Python int ``value`` cannot be an fmi2Integer, or None."""
    if not FMI2_INTEGER_MIN <= value <= FMI2_INTEGER_MAX:
        return (f"{value} is outside the range of fmi2Integer (32 bits: "
                f"{FMI2_INTEGER_MIN}..{FMI2_INTEGER_MAX})")
    return None


@dataclass(frozen=True)
class ModelInfo:
    """What the checks need of an FMU: its identity, variables and unit definitions."""

    model_identifier: str
    guid: str
    variables: Mapping[str, VariableInfo]
    units: Mapping[str, dict[str, float]]
    can_get_set_state: bool = False


@runtime_checkable
class Component(Protocol):
    """One co-simulation slave.  Call order: instantiate, setter/getter (any time after),
    enter_initialization_mode, exit_initialization_mode, do_step..., terminate, free."""

    name: str
    variables: Mapping[str, VariableInfo]

    def instantiate(self, start_time: float, stop_time: float | None) -> None:
        """Create the instance and set up the experiment (fmi2Instantiate + fmi2SetupExperiment)."""

    def enter_initialization_mode(self) -> None: ...

    def exit_initialization_mode(self) -> None: ...

    def getter(self, names: Sequence[str]) -> Callable[[], list[Value]]:
        """A function returning the current values of ``names``, in that order."""

    def setter(self, names: Sequence[str]) -> Callable[[Sequence[Value]], None]:
        """A function setting ``names`` to the values it is given, in that order."""

    def do_step(self, t: float, h: float) -> None:
        """Advance from communication point ``t`` (s) by ``h`` (s)."""

    def terminate(self) -> None: ...

    def free(self) -> None:
        """Release everything (instance, library, temporary files); safe to call twice."""

    def last_log_message(self) -> str | None:
        """The most recent message the component logged, for error reports."""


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
    (:data:`~dmservo_orchestrator.archive.MAX_XML_BYTES`); ArchiveError (a ValueError) if the
    archive is unusable, the file missing or too large."""
    fmu_path = Path(fmu_path)
    if fmu_path.is_dir():
        md = fmu_path / "modelDescription.xml"
        if not md.is_file():
            raise ArchiveError(f"{fmu_path}: has no modelDescription.xml")
        return read_bounded(md, f"{fmu_path.name}: modelDescription.xml")
    return read_member(fmu_path, "modelDescription.xml")


def _copy(info: ModelInfo) -> ModelInfo:
    return ModelInfo(info.model_identifier, info.guid, dict(info.variables),
                     {k: dict(v) for k, v in info.units.items()}, info.can_get_set_state)


def read_model_info(fmu_path: Path | str) -> ModelInfo:
    """The model description of an FMU (file or extracted folder); raises ValueError if unusable.

    A description read before (the same bytes) is not parsed again.  Only the bounded bytes of
    :func:`model_description_bytes` reach fmpy's parser (wrapped in a one-entry zip in memory:
    fmpy takes a file object as an FMU), never the FMU itself, which fmpy would read unbounded."""
    raw = model_description_bytes(fmu_path)
    key = hashlib.sha256(raw).digest()
    if key in _INFOS:
        _INFOS.move_to_end(key)
        return _copy(_INFOS[key])
    info = _parse_model_info(Path(fmu_path).name, raw)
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
    if md.fmiVersion != "2.0":
        raise ValueError(f"{Path(fmu_path).name} is FMI {md.fmiVersion}; only FMI 2.0 is supported")
    if md.coSimulation is None:
        raise ValueError(f"{Path(fmu_path).name} does not support co-simulation")
    variables = {}
    for v in md.modelVariables:
        declared = v.declaredType
        bounds = ((None, None) if v.type not in ("Real", "Integer", "Enumeration") else
                  (_bound(v.type, v.min, getattr(declared, "min", None)),
                   _bound(v.type, v.max, getattr(declared, "max", None))))
        variables[v.name] = VariableInfo(
            v.name, int(v.valueReference), v.type, v.causality or "local", v.variability or "continuous",
            _convert_start(v.type, v.start), v.unit or (declared.unit if declared is not None else None), v.initial,
            *bounds)
    units = {}
    for u in md.unitDefinitions:
        b = u.baseUnit
        units[u.name] = {} if b is None else {
            k: float(getattr(b, k)) for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad", "factor", "offset")
            if getattr(b, k, None) not in (None, 0, 0.0) or k in ("factor",)
        }
    return ModelInfo(md.coSimulation.modelIdentifier, md.guid, variables, units,
                     bool(md.coSimulation.canGetAndSetFMUstate))


# -- the fmpy adapter ------------------------------------------------------------------------------
# fmpy's logger proxy (it formats the printf-style messages) keeps ONE Python logger for the whole
# process: the last one registered.  So there is one logger, and each instance's
# componentEnvironment is a key that routes its messages back to its adapter.
_INSTANCES: "weakref.WeakValueDictionary[int, FmuComponent]" = weakref.WeakValueDictionary()
_KEYS = itertools.count(1)
_DISPATCH = None


def _dispatch(env, instance_name, status, category, message) -> None:
    comp = _INSTANCES.get(env or 0)
    if comp is not None:
        comp._on_log(env, instance_name, status, category, message)
    elif status >= 1:
        LOG.warning("%s [%s]: %s", (instance_name or b"?").decode("utf-8", "replace"), status,
                    (message or b"").decode("utf-8", "replace"))


def _logger():
    global _DISPATCH
    if _DISPATCH is None:
        from fmpy.fmi2 import fmi2CallbackLoggerTYPE

        _DISPATCH = fmi2CallbackLoggerTYPE(_dispatch)
    return _DISPATCH

def _status_from(exc: Exception) -> int:
    return int(getattr(exc, "status", FATAL))


# The hot-path calls.  fmi2DoStep is typed (ctypes converts the two floats); the value accessors
# are untyped and get ready-made ctypes objects (instance pointer, arrays, size), which ctypes
# passes without any conversion: cheaper than checking typed pointer arguments on every call.
_SIG_DO_STEP = (ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)
_SIG_VALUES = (ctypes.c_int,)
_FMI2_TRUE = ctypes.c_int(1)  # noSetFMUStatePriorToCurrentPoint


class FmuComponent:
    """A :class:`Component` for an FMI 2.0 co-simulation FMU: one instance of the FMU at ``fmu_path``.

    The FMU is extracted (safely) into a temporary folder of its own, removed by :meth:`free`; its
    binary is loaded and called through ctypes, the calls of the steps through the C helper of
    :mod:`~dmservo_orchestrator.accel` when it is available (see the module doc).
    Logging is switched on so that the FMU's error messages reach :meth:`last_log_message`
    (pythonfmu sends them only then); messages at Warning and above also go to the Python
    logger ``dmservo_orchestrator.fmu``.
    """

    def __init__(self, name: str, fmu_path: Path | str, info: ModelInfo | None = None, log_size: int = 20):
        self.name = name
        self.fmu_path = Path(fmu_path)
        self.info = info if info is not None else read_model_info(self.fmu_path)
        self.variables = self.info.variables
        self._log = collections.deque(maxlen=log_size)
        self._dll = None
        self._unzipdir: Path | None = None
        self._instantiated = False
        self._worst_status = 0
        self._terminated = False
        self._key = next(_KEYS)
        _INSTANCES[self._key] = self

    # -- logging ---------------------------------------------------------------------------------
    def _on_log(self, env, instance_name, status, category, message) -> None:
        text = message.decode("utf-8", "replace") if message else ""
        self._log.append((status, text))
        # Warnings go to the Python log; Discard and worse end up in the SimulationError anyway.
        LOG.log(logging.WARNING if status == 1 else logging.INFO if status > 1 else logging.DEBUG,
                "%s [%s]: %s", self.name, status, text)

    def last_log_message(self) -> str | None:
        """The last message at the worst status logged; a Python traceback is reduced to its last
        line (``ExceptionType: message``) when no plainer message of that status was logged."""
        if not self._log:
            return None
        worst = max(status for status, _ in self._log)
        texts = [text for status, text in self._log if status == worst]
        for text in reversed(texts):
            if not text.lstrip().startswith("Traceback"):
                return text
        lines = [line for line in texts[-1].strip().splitlines() if line.strip()]
        return lines[-1] if lines else texts[-1]

    def log_messages(self) -> list[tuple[int, str]]:
        """The last messages, as (status, text), oldest first."""
        return list(self._log)

    def _fail(self, function: str, exc: Exception) -> FmiCallError:
        return self._failed(function, _status_from(exc))

    def _failed(self, function: str, status: int) -> FmiCallError:
        self._worst_status = max(self._worst_status, status)
        return FmiCallError(function, status)

    def _address(self, function: str) -> int:
        try:
            return ctypes.cast(getattr(self._dll, function), ctypes.c_void_p).value
        except AttributeError:
            raise FmiCallError("loading the binary", FATAL,
                               f"the shared library of {self.info.model_identifier} has no function {function}") from None

    def _raiser(self, function: str) -> Callable[[int], None]:
        """What the C helper calls on a failed call: raises the FmiCallError (a weak reference:
        the helper's objects do not take part in garbage collection, so they must not close a
        cycle back to this component)."""
        me = weakref.ref(self)

        def fail(status: int) -> None:
            raise me()._failed(function, status)
        return fail

    def _helper_call(self, kind: str, function: str, vrs) -> Callable | None:
        """A ``_fmicall.Call`` of ``function`` (see accel.py), or None without the helper."""
        helper = accel.load()
        if helper is None:
            return None
        return helper.Call(getattr(helper, kind), self._address(function), self._c, vrs, not self._hosts_python,
                           self._raiser(function))

    def _bind(self, function: str, signature: tuple) -> Callable:
        """The FMU's ``function`` as a ctypes prototype of ``signature`` (restype first; see the
        module doc); FmiCallError if the library lacks it."""
        address = self._address(function)
        prototype = ctypes.PYFUNCTYPE if self._hosts_python else ctypes.CFUNCTYPE
        f = prototype(*signature)(address)
        if len(signature) == 1:
            f.argtypes = None  # untyped: the caller passes ctypes objects only
        return f

    def _load_binary(self) -> None:
        """Load ``binaries/<platform>/<modelIdentifier><ext>`` as fmpy's FMU2Slave does (from its
        own folder, where some libraries find their dependencies), without FMU2Slave's
        introspection of every FMI function on each instance (about 1.5 ms)."""
        import fmpy

        path = self._unzipdir / "binaries" / fmpy.platform / (self.info.model_identifier + fmpy.sharedLibraryExtension)
        if not path.is_file():
            raise FmiCallError("loading the binary", FATAL, f"Cannot find shared library {path}.")
        cwd = os.getcwd()
        os.chdir(path.parent)
        try:
            self._dll = ctypes.CDLL(str(path))
        except OSError as exc:
            raise FmiCallError("loading the binary", FATAL, f"Failed to load shared library {path}. {exc}") from None
        finally:
            os.chdir(cwd)
        self._hosts_python = (self._unzipdir / "resources" / "slavemodule.txt").is_file()

    def _check(self, function: str, status: int) -> None:
        if status > WARNING:
            raise self._failed(function, status)

    # -- life cycle --------------------------------------------------------------------------------
    def instantiate(self, start_time: float, stop_time: float | None) -> None:
        from fmpy.fmi2 import (
            fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions, fmi2CoSimulation,
        )
        from fmpy.fmi1 import calloc, free

        self._unzipdir = Path(tempfile.mkdtemp(prefix=f"dmservo_fmu_{self.name}_"))
        safe_extract(self.fmu_path, self._unzipdir)
        self._load_binary()
        c_int, c_void_p, c_double, c_char_p = ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_char_p
        fmi2_instantiate = self._bind("fmi2Instantiate", (c_void_p, c_char_p, c_int, c_char_p, c_char_p,
                                                          ctypes.POINTER(fmi2CallbackFunctions), c_int, c_int))
        self._free_instance = self._bind("fmi2FreeInstance", (None, c_void_p))
        setup = self._bind("fmi2SetupExperiment", (c_int, c_void_p, c_int, c_double, c_double, c_int, c_double))
        self._mode_calls = {name: self._bind(name, (c_int, c_void_p)) for name in (
            "fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2Terminate")}
        self._do_step = self._bind("fmi2DoStep", _SIG_DO_STEP)
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = _logger()
        callbacks.componentEnvironment = self._key
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy  # formats the printf-style varargs for us

            addLoggerProxy(ctypes.byref(callbacks))
        except Exception:  # noqa: BLE001 - without the proxy messages are unformatted, not lost
            pass
        self._callbacks = callbacks  # keep the ctypes callbacks alive as long as the instance
        resources = Path(self._unzipdir, "resources").as_uri()  # as fmpy passes it
        self._c = fmi2_instantiate(self.name.encode("utf-8"), fmi2CoSimulation, self.info.guid.encode("utf-8"),
                                   resources.encode("utf-8"), ctypes.byref(callbacks), 0, 1)
        if not self._c:
            raise FmiCallError("fmi2Instantiate", FATAL, "Failed to instantiate model")
        self._instantiated = True
        self._cp = ctypes.c_void_p(self._c)  # ready-made arguments: ctypes passes them as they are
        fast = self._helper_call("DO_STEP", "fmi2DoStep", None)
        if fast is not None:  # the master looks up do_step once: it finds the helper, not the method
            self.do_step = fast
        self._check("fmi2SetupExperiment", setup(self._cp, 0, 0.0, float(start_time), int(stop_time is not None),
                                                 0.0 if stop_time is None else float(stop_time)))

    def enter_initialization_mode(self) -> None:
        self._check("fmi2EnterInitializationMode", self._mode_calls["fmi2EnterInitializationMode"](self._cp))

    def exit_initialization_mode(self) -> None:
        self._check("fmi2ExitInitializationMode", self._mode_calls["fmi2ExitInitializationMode"](self._cp))

    def do_step(self, t: float, h: float) -> None:
        status = self._do_step(self._cp, t, h, _FMI2_TRUE)
        if status > WARNING:
            raise self._failed("fmi2DoStep", status)

    def terminate(self) -> None:
        if not self._instantiated or self._terminated or self._worst_status >= ERROR:
            return  # FMI 2.0: after Error or Fatal, fmi2Terminate is not allowed
        self._terminated = True
        self._check("fmi2Terminate", self._mode_calls["fmi2Terminate"](self._cp))

    def free(self) -> None:
        try:
            if self._instantiated and self._worst_status < FATAL:
                self._instantiated = False
                self._free_instance(self._cp)
                import fmpy

                fmpy.freeLibrary(self._dll._handle)  # unload, as fmpy's freeInstance does
        finally:
            self._instantiated = False
            self.__dict__.pop("do_step", None)
            if self._unzipdir is not None:
                shutil.rmtree(self._unzipdir, ignore_errors=True)
                self._unzipdir = None

    # -- values -----------------------------------------------------------------------------------
    def _string_function(self, name: str) -> Callable:
        return self._bind(name, (ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint), ctypes.c_size_t,
                                 ctypes.POINTER(ctypes.c_char_p)))

    def _groups(self, names: Sequence[str]):
        groups: dict[str, list[tuple[int, int]]] = {}
        for i, n in enumerate(names):
            try:
                v = self.variables[n]
            except KeyError:
                raise ValueError(f"component {self.name!r} has no variable {n!r}") from None
            t = "Integer" if v.type == "Enumeration" else v.type
            groups.setdefault(t, []).append((i, v.value_reference))
        return groups

    def getter(self, names: Sequence[str]) -> Callable[[], list[Value]]:
        from fmpy.fmi2 import fmi2Boolean, fmi2Integer, fmi2Real, fmi2ValueReference

        c, n = self._c, len(names)
        plans = []
        for t, items in self._groups(names).items():
            idx = [i for i, _ in items]
            vrs = (fmi2ValueReference * len(items))(*[vr for _, vr in items])
            if t == "String":
                plans.append((t, idx, vrs, None, self._string_function("fmi2GetString"), None))
                continue
            buf = ({"Real": fmi2Real, "Integer": fmi2Integer, "Boolean": fmi2Boolean}[t] * len(items))()
            plans.append((t, idx, vrs, buf, self._bind(f"fmi2Get{t}", _SIG_VALUES),
                          (ctypes.c_void_p(c), vrs, ctypes.c_size_t(len(items)), buf)))

        if len(plans) == 1 and plans[0][0] == "Real":  # the hot path: all Reals
            _, _, vrs, buf, get_real, (cp, _, size, _) = plans[0]
            fast = self._helper_call("GET_REAL", "fmi2GetReal", list(vrs))
            if fast is not None:
                return fast

            def get_reals() -> list[Value]:
                status = get_real(cp, vrs, size, buf)
                if status > WARNING:
                    raise self._failed("fmi2GetReal", status)
                return buf[:]
            return get_reals

        def get() -> list[Value]:
            out: list[Value] = [None] * n  # type: ignore[list-item]
            for t, idx, vrs, buf, function, addresses in plans:
                if t == "String":
                    buf = (ctypes.c_char_p * len(vrs))()
                    self._check("fmi2GetString", function(self._cp, vrs, len(vrs), buf))
                    values = [v.decode("utf-8") if isinstance(v, bytes) else v for v in buf]
                else:
                    status = function(*addresses)
                    if status > WARNING:
                        raise self._failed(f"fmi2Get{t}", status)
                    values = [bool(v) for v in buf] if t == "Boolean" else buf[:]
                for i, v in zip(idx, values):
                    out[i] = v
            return out
        return get

    def setter(self, names: Sequence[str]) -> Callable[[Sequence[Value]], None]:
        from fmpy.fmi2 import fmi2Boolean, fmi2Integer, fmi2Real, fmi2ValueReference

        c = self._c
        plans = []
        for t, items in self._groups(names).items():
            idx = [i for i, _ in items]
            vrs = (fmi2ValueReference * len(items))(*[vr for _, vr in items])
            ctype = {"Real": fmi2Real, "Integer": fmi2Integer, "Boolean": fmi2Boolean}.get(t)
            if ctype is None:
                plans.append((t, idx, vrs, None, self._string_function("fmi2SetString"), None))
                continue
            buf = (ctype * len(items))()
            plans.append((t, idx, vrs, buf, self._bind(f"fmi2Set{t}", _SIG_VALUES),
                          (ctypes.c_void_p(c), vrs, ctypes.c_size_t(len(items)), buf)))

        if len(plans) == 1 and plans[0][0] == "Real":  # the hot path: all Reals
            _, _, vrs, buf, set_real, (cp, _, size, _) = plans[0]
            fast = self._helper_call("SET_REAL", "fmi2SetReal", list(vrs))
            if fast is not None:
                return fast

            def set_reals(values: Sequence[Value]) -> None:
                try:
                    buf[:] = values  # the FMU copies the values during the call: one buffer will do
                except Exception as exc:  # a value that is no number: as fmpy's conversion did
                    raise self._fail("fmi2SetReal", exc) from None
                status = set_real(cp, vrs, size, buf)
                if status > WARNING:
                    raise self._failed("fmi2SetReal", status)
            return set_reals

        def set_(values: Sequence[Value]) -> None:
            for t, idx, vrs, buf, function, addresses in plans:
                if t == "String":
                    strings = (ctypes.c_char_p * len(vrs))(*[str(values[i]).encode("utf-8") for i in idx])
                    self._check("fmi2SetString", function(self._cp, vrs, len(vrs), strings))
                    continue
                chunk = [values[i] for i in idx]
                if t == "Integer":  # ctypes would wrap an int beyond 32 bits silently
                    for i, v in zip(idx, chunk):
                        why = isinstance(v, int) and integer_range_problem(v)
                        if why:
                            raise FmiCallError("fmi2SetInteger", ERROR, f"{names[i]}: {why}")  # not called
                try:
                    buf[:] = chunk
                except Exception as exc:
                    raise self._fail(f"fmi2Set{t}", exc) from None
                status = function(*addresses)
                if status > WARNING:
                    raise self._failed(f"fmi2Set{t}", status)
        return set_
