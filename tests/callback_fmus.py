"""FMI 2.0 co-simulation binaries made of ctypes callbacks around small Python models.

An :class:`FmuComponent` whose "binary" is a :class:`CallbackBinary` is called exactly as a
real FMU is, through function addresses: by its ctypes accessors (the Python loop) and by the
master's compiled loop (``steploop.c``), so that both loops can be compared call for call on
systems with every feature (decimation, held and feedthrough outputs, Integer and Boolean values,
failures, ends) without building anything.  Every call is logged to a shared list as
``(component, function, arguments)``.
"""
from __future__ import annotations

import ctypes
import math
import zipfile
from ctypes import POINTER, c_char_p, c_double, c_int, c_size_t, c_uint, c_void_p
from pathlib import Path
from typing import Callable

from orchestrator.errors import DISCARD, OK
from orchestrator.fmu import FmuComponent
from orchestrator.modeldescription import ModelInfo, VariableInfo

_CTYPES = {"Real": c_double, "Integer": c_int, "Boolean": c_int, "String": c_char_p}
_LAST_SUCCESSFUL_TIME, _TERMINATED = 2, 3


class CallbackBinary:
    """The FMI functions of one model instance.

    ``variables``: ``(name, type, causality, variability, start)`` or with a sixth item, the
    inputs an output depends on (its ``depends_on``).  ``step(values, t, h)`` updates the values
    (a dict by name); ``through[output](values)`` gives an output of direct feedthrough when it is
    read.  ``fail``: ``{(function, n): status}``, the n-th call of ``function`` (from 1) returns
    ``status``; ``ends_at``: the step that reaches this time returns Discard and reports
    fmi2Terminated with that time as fmi2LastSuccessfulTime.  ``on_step(t)`` runs before each step.
    ``instance``: what fmi2Instantiate returns.
    """

    def __init__(self, name: str, variables, step: Callable | None = None, through: dict | None = None,
                 log: list | None = None, fail: dict | None = None, ends_at: float | None = None,
                 on_step: Callable | None = None, instance: int = 0x5EED):
        self.name = name
        self.instance = instance
        self.log = log if log is not None else []
        self.fail = dict(fail or {})
        self.ends_at = ends_at
        self.counts: dict[str, int] = {}
        self.terminated = False
        self.on_step = on_step
        self._step = step or (lambda values, t, h: None)
        self._through = dict(through or {})
        self.infos: dict[str, VariableInfo] = {}
        self.values: dict[str, object] = {}
        self.by_vr: dict[int, str] = {}
        for vr, spec in enumerate(variables):
            name_, type_, causality, variability, start = spec[:5]
            depends = tuple(spec[5]) if len(spec) > 5 else ()
            self.infos[name_] = VariableInfo(name_, vr, type_, causality, variability, start, depends_on=depends)
            self.values[name_] = start
            self.by_vr[vr] = name_
        self._keep = []
        self._define()

    # -- the functions ------------------------------------------------------------------------------
    def _status(self, function: str) -> int:
        n = self.counts[function] = self.counts.get(function, 0) + 1
        return self.fail.get((function, n), OK)

    def _fn(self, name, restype, argtypes, body):
        cb = ctypes.CFUNCTYPE(restype, *argtypes)(body)
        self._keep.append(cb)
        setattr(self, name, cb)

    def _define(self) -> None:
        self._fn("fmi2Instantiate", c_void_p, (c_char_p, c_int, c_char_p, c_char_p, c_void_p, c_int, c_int),
                 lambda *a: self.instance)
        self._fn("fmi2FreeInstance", None, (c_void_p,), lambda c: None)
        self._fn("fmi2SetupExperiment", c_int, (c_void_p, c_int, c_double, c_double, c_int, c_double),
                 lambda *a: OK)
        for name in ("fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2Terminate"):
            self._fn(name, c_int, (c_void_p,), lambda c, name=name: self._status(name))

        def do_step(c, t, h, no_prior):
            self.log.append((self.name, "fmi2DoStep", (t, h)))
            if self.on_step is not None:
                self.on_step(t)
            status = self._status("fmi2DoStep")
            if status != OK:
                return status
            if self.ends_at is not None and t + h >= self.ends_at - 1e-12:
                self._step(self.values, t, self.ends_at - t)
                self.terminated = True
                return DISCARD
            self._step(self.values, t, h)
            return OK
        self._fn("fmi2DoStep", c_int, (c_void_p, c_double, c_double, c_int), do_step)
        for t, ctype in _CTYPES.items():
            def get(c, vrs, n, out, t=t):
                names = [self.by_vr[vrs[i]] for i in range(n)]
                self.log.append((self.name, f"fmi2Get{t}", tuple(names)))
                status = self._status(f"fmi2Get{t}")
                for i, name in enumerate(names):
                    value = self._through[name](self.values) if name in self._through else self.values[name]
                    out[i] = value if t == "Real" else str(value).encode() if t == "String" else int(value)
                return status

            def set_(c, vrs, n, values, t=t):
                pairs = tuple((self.by_vr[vrs[i]], values[i]) for i in range(n))
                self.log.append((self.name, f"fmi2Set{t}", pairs))
                for name, value in pairs:
                    self.values[name] = value
                return self._status(f"fmi2Set{t}")
            self._fn(f"fmi2Get{t}", c_int, (c_void_p, POINTER(c_uint), c_size_t, POINTER(ctype)), get)
            self._fn(f"fmi2Set{t}", c_int, (c_void_p, POINTER(c_uint), c_size_t, POINTER(ctype)), set_)

        def boolean_status(c, kind, out):
            out[0] = int(self.terminated) if kind == _TERMINATED else 0
            return OK

        def real_status(c, kind, out):
            out[0] = self.ends_at if kind == _LAST_SUCCESSFUL_TIME and self.ends_at is not None else math.nan
            return OK
        self._fn("fmi2GetBooleanStatus", c_int, (c_void_p, c_int, POINTER(c_int)), boolean_status)
        self._fn("fmi2GetRealStatus", c_int, (c_void_p, c_int, POINTER(c_double)), real_status)


class CallbackFmu(FmuComponent):
    """An FmuComponent whose binary is a :class:`CallbackBinary` (its archive holds only a
    description); ``hosts_python`` as the FMU would say: whether its calls keep the GIL."""

    def __init__(self, binary: CallbackBinary, folder: Path, hosts_python: bool = False):
        fmu = Path(folder) / f"{binary.name}.fmu"
        with zipfile.ZipFile(fmu, "w") as zf:
            zf.writestr("modelDescription.xml", "<fmiModelDescription/>")
        super().__init__(binary.name, fmu, ModelInfo(binary.name, "{callback}", binary.infos, {}))
        self.binary = binary
        self._hosts = hosts_python

    def _load_binary(self) -> None:
        self._dll, self._hosts_python = self.binary, self._hosts

    def _unload_binary(self) -> None:
        pass


def c_speed_binary(name: str = "spin") -> CallbackBinary:
    """A binary whose calls of the steps (fmi2DoStep, fmi2GetReal) are C code that runs no Python:
    libc's ``ffs`` of the instance pointer's low 32 bits, which are 0, so it returns 0 (fmi2OK) in
    a few nanoseconds.  One Real output, never changed: a run of millions of steps in a second."""
    binary = CallbackBinary(name, [("y", "Real", "output", "continuous", 0.0)], instance=1 << 32)
    libc = ctypes.CDLL(None)
    binary.fmi2DoStep = binary.fmi2GetReal = libc.ffs
    return binary
