"""What the master needs of a component: the :class:`Component` protocol and the FMU adapter.

The stepping algorithms see only :class:`Component`; :class:`FmuComponent` implements it on
fmpy's ``FMU2Slave`` (one FMU instance, extracted safely into its own temporary folder), and
the tests implement it with in-process fakes.  An adapter raises
:class:`~dmservo_orchestrator.errors.FmiCallError` for a status worse than Warning; the master
turns that into a :class:`~dmservo_orchestrator.errors.SimulationError` with the time.

Reading and writing values goes through pre-built accessors (:meth:`Component.getter`,
:meth:`Component.setter`) because they run every step: the FMU adapter builds the ctypes
arrays once instead of on every call as fmpy's convenience methods do.
"""
from __future__ import annotations

import collections
import ctypes
import itertools
import logging
import shutil
import tempfile
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Protocol, Sequence, runtime_checkable

from .archive import safe_extract
from .errors import ERROR, FATAL, FmiCallError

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


def read_model_info(fmu_path: Path | str) -> ModelInfo:
    """The model description of an FMU (file or extracted folder); raises ValueError if unusable."""
    from fmpy import read_model_description

    try:
        md = read_model_description(str(fmu_path), validate=False)
    except Exception as exc:  # fmpy raises bare Exceptions for unreadable descriptions
        raise ValueError(f"cannot read the modelDescription of {Path(fmu_path).name}: {exc}") from None
    if md.fmiVersion != "2.0":
        raise ValueError(f"{Path(fmu_path).name} is FMI {md.fmiVersion}; only FMI 2.0 is supported")
    if md.coSimulation is None:
        raise ValueError(f"{Path(fmu_path).name} does not support co-simulation")
    variables = {
        v.name: VariableInfo(v.name, int(v.valueReference), v.type, v.causality or "local",
                             v.variability or "continuous", _convert_start(v.type, v.start),
                             v.unit or (v.declaredType.unit if v.declaredType is not None else None), v.initial)
        for v in md.modelVariables
    }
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


class FmuComponent:
    """A :class:`Component` on fmpy's FMU2Slave: one instance of the FMU at ``fmu_path``.

    The FMU is extracted (safely) into a temporary folder of its own, removed by :meth:`free`.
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
        self._fmu = None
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
        status = _status_from(exc)
        self._worst_status = max(self._worst_status, status)
        return FmiCallError(function, status)

    # -- life cycle --------------------------------------------------------------------------------
    def instantiate(self, start_time: float, stop_time: float | None) -> None:
        from fmpy.fmi2 import (
            FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
        )
        from fmpy.fmi1 import calloc, free

        self._unzipdir = Path(tempfile.mkdtemp(prefix=f"dmservo_fmu_{self.name}_"))
        safe_extract(self.fmu_path, self._unzipdir)
        try:
            self._fmu = FMU2Slave(guid=self.info.guid, unzipDirectory=str(self._unzipdir),
                                  modelIdentifier=self.info.model_identifier, instanceName=self.name)
        except Exception as exc:  # fmpy: bare Exception when the binary is missing or cannot load
            raise FmiCallError("loading the binary", FATAL, str(exc)) from None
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
        try:
            self._fmu.instantiate(callbacks=callbacks, loggingOn=True)
        except Exception as exc:
            raise FmiCallError("fmi2Instantiate", FATAL, str(exc)) from None
        self._instantiated = True
        try:
            self._fmu.setupExperiment(startTime=start_time, stopTime=stop_time)
        except Exception as exc:
            raise self._fail("fmi2SetupExperiment", exc) from None

    def enter_initialization_mode(self) -> None:
        try:
            self._fmu.enterInitializationMode()
        except Exception as exc:
            raise self._fail("fmi2EnterInitializationMode", exc) from None

    def exit_initialization_mode(self) -> None:
        try:
            self._fmu.exitInitializationMode()
        except Exception as exc:
            raise self._fail("fmi2ExitInitializationMode", exc) from None

    def do_step(self, t: float, h: float) -> None:
        try:
            self._fmu.fmi2DoStep(self._fmu.component, t, h, 1)
        except Exception as exc:
            raise self._fail("fmi2DoStep", exc) from None

    def terminate(self) -> None:
        if not self._instantiated or self._terminated or self._worst_status >= ERROR:
            return  # FMI 2.0: after Error or Fatal, fmi2Terminate is not allowed
        self._terminated = True
        try:
            self._fmu.terminate()
        except Exception as exc:
            raise self._fail("fmi2Terminate", exc) from None

    def free(self) -> None:
        try:
            if self._instantiated and self._worst_status < FATAL:
                self._instantiated = False
                self._fmu.freeInstance()  # frees the instance and unloads the library
        finally:
            self._instantiated = False
            if self._unzipdir is not None:
                shutil.rmtree(self._unzipdir, ignore_errors=True)
                self._unzipdir = None

    # -- values -----------------------------------------------------------------------------------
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

        fmu, n = self._fmu, len(names)
        plans = []
        for t, items in self._groups(names).items():
            idx = [i for i, _ in items]
            vrs = (fmi2ValueReference * len(items))(*[vr for _, vr in items])
            if t == "String":
                plans.append((t, idx, [vr for _, vr in items], None))
                continue
            buf = ({"Real": fmi2Real, "Integer": fmi2Integer, "Boolean": fmi2Boolean}[t] * len(items))()
            plans.append((t, idx, vrs, buf))
        functions = {"Real": fmu.fmi2GetReal, "Integer": fmu.fmi2GetInteger, "Boolean": fmu.fmi2GetBoolean}

        if len(plans) == 1 and plans[0][0] == "Real":  # the hot path: all Reals
            _, _, vrs, buf = plans[0]
            get_real, comp = fmu.fmi2GetReal, fmu.component

            def get_reals() -> list[Value]:
                try:
                    get_real(comp, vrs, n, buf)
                except Exception as exc:
                    raise self._fail("fmi2GetReal", exc) from None
                return buf[:]
            return get_reals

        def get() -> list[Value]:
            out: list[Value] = [None] * n  # type: ignore[list-item]
            for t, idx, vrs, buf in plans:
                try:
                    if t == "String":
                        values = fmu.getString(vrs)
                        values = [v.decode("utf-8") if isinstance(v, bytes) else v for v in values]
                    else:
                        functions[t](fmu.component, vrs, len(idx), buf)
                        values = [bool(v) for v in buf] if t == "Boolean" else buf[:]
                except Exception as exc:
                    raise self._fail(f"fmi2Get{t}", exc) from None
                for i, v in zip(idx, values):
                    out[i] = v
            return out
        return get

    def setter(self, names: Sequence[str]) -> Callable[[Sequence[Value]], None]:
        from fmpy.fmi2 import fmi2Boolean, fmi2Integer, fmi2Real, fmi2ValueReference

        fmu = self._fmu
        plans = []
        for t, items in self._groups(names).items():
            idx = [i for i, _ in items]
            vrs = (fmi2ValueReference * len(items))(*[vr for _, vr in items])
            ctype = {"Real": fmi2Real, "Integer": fmi2Integer, "Boolean": fmi2Boolean}.get(t)
            plans.append((t, idx, vrs, None if ctype is None else ctype * len(items), [vr for _, vr in items]))
        functions = {"Real": fmu.fmi2SetReal, "Integer": fmu.fmi2SetInteger, "Boolean": fmu.fmi2SetBoolean}

        def set_(values: Sequence[Value]) -> None:
            for t, idx, vrs, array_type, vr_list in plans:
                try:
                    if t == "String":
                        fmu.setString(vr_list, [str(values[i]) for i in idx])
                    else:
                        functions[t](fmu.component, vrs, len(idx), array_type(*[values[i] for i in idx]))
                except Exception as exc:
                    raise self._fail(f"fmi2Set{t}", exc) from None
        return set_
