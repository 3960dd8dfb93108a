"""The FMU adapter: :class:`FmuComponent`, the :class:`~orchestrator.components.Component`
of one FMI 2.0 co-simulation FMU instance.

It extracts the FMU (safely) into a temporary folder of its own, loads its binary with ctypes as
fmpy's ``FMU2Slave`` does (with FMI 2.0's callback types declared here, as fmpy declares them, so
that a run need not import fmpy; the variables come from
:mod:`~orchestrator.modeldescription`), and calls it: instantiate, set and get values,
do_step, terminate, free.  It raises :class:`~orchestrator.errors.FmiCallError`
for a status worse than Warning; the master turns that into a
:class:`~orchestrator.errors.SimulationError` with the time.

Reading and writing values goes through pre-built accessors (:meth:`FmuComponent.getter`,
:meth:`FmuComponent.setter`): ctypes prototypes of the adapter's own with ready-made arguments
and the status checked inline (fmpy's checked wrapper and ctypes' typed-pointer conversion cost
more than the call itself: ``docs/benchmarks.md``).  The steps of a run do not go through them
where the master's compiled loop can take the FMU (:meth:`FmuComponent.compiled_slot`: the
addresses of its functions, the value references by type, what a failed call raises).  For an
FMU that hosts Python (a pythonfmu-style FMU: it ships ``resources/slavemodule.txt``) these
calls keep the GIL, which the FMU takes at once anyway; other FMUs are called with the GIL
released, as fmpy does.

The status boundary.  Every status the FMU's functions return is judged in this module, by one
rule (:data:`~orchestrator.errors.WORST_SUCCESS`: OK and Warning are success), and every
failure is raised by :meth:`FmuComponent._failed` as an ``FmiCallError`` (fmi2DoStep's Discard
from an FMU that reports fmi2Terminated as a ``SimulationEnded``: the legal end), which also keeps the
worst status (FMI 2.0 forbids fmi2Terminate after Error and fmi2FreeInstance after Fatal).  The
calls of the steps compare inline (``status > WORST_SUCCESS``: a checking function would add a
Python frame, about as costly as the call); the compiled loop is given the same threshold and
reports through :meth:`FmuComponent._raiser`; every other call goes through
:meth:`FmuComponent._check`.
"""
from __future__ import annotations

import collections
import ctypes
import functools
import itertools
import logging
import math
import operator
import os
import shutil
import sys
import tempfile
import weakref
from pathlib import Path
from typing import Callable, Sequence

from . import compiled
from .archive import safe_extract
from .errors import DISCARD, ERROR, FATAL, WARNING, WORST_SUCCESS, FmiCallError, SimulationEnded
from .modeldescription import INTEGER_RANGES as _INTEGER_RANGES
from .modeldescription import ModelInfo, Value, integer_range_problem, read_model_info

LOG = logging.getLogger("orchestrator.fmu")


# One logger for the process (the compiled loop's C function, which formats the printf-style
# messages, or fmpy's proxy, which keeps the last Python logger registered): each instance's
# componentEnvironment is a key that routes its messages back to its adapter.
_INSTANCES: "weakref.WeakValueDictionary[int, FmuComponent]" = weakref.WeakValueDictionary()
_KEYS = itertools.count(1)
_DISPATCH: list = []  # [(the fmi2CallbackLogger, whether it formats the messages itself)]

# FMI 2.0's callback types (fmi2FunctionTypes.h) as fmpy.fmi2 declares them: declared here, since
# importing fmpy (numpy, attrs, its simulation module) costs the start of a run 30-40 ms
_LOGGER_TYPE = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                                ctypes.c_char_p)
_ALLOCATE_TYPE = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_size_t, ctypes.c_size_t)
_FREE_TYPE = ctypes.CFUNCTYPE(None, ctypes.c_void_p)
_STEP_FINISHED_TYPE = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int)
_CO_SIMULATION = 1  # fmi2Type
_VALUE_TYPES = {"Real": ctypes.c_double, "Integer": ctypes.c_int, "Boolean": ctypes.c_int}  # fmi2Real, ...


class _CallbackFunctions(ctypes.Structure):
    _fields_ = [("logger", _LOGGER_TYPE), ("allocateMemory", _ALLOCATE_TYPE), ("freeMemory", _FREE_TYPE),
                ("stepFinished", _STEP_FINISHED_TYPE), ("componentEnvironment", ctypes.c_void_p)]


@functools.lru_cache(maxsize=None)
def _platform() -> tuple[str, str]:
    """(the folder of ``binaries/``, the library suffix) of FMI 2.0 on this machine, as fmpy names
    them."""
    for prefix, system, suffix in (("win", "win", ".dll"), ("linux", "linux", ".so"), ("darwin", "darwin", ".dylib")):
        if sys.platform.startswith(prefix):
            return system + ("64" if sys.maxsize > 2 ** 32 else "32"), suffix
    raise FmiCallError("loading the binary", FATAL, f"no FMI 2.0 platform for {sys.platform}")


@functools.lru_cache(maxsize=None)
def _c_library():
    """(calloc, free, dlclose) of this process's C library, for the FMUs' memory callbacks and
    for unloading; fmpy's on Windows."""
    if sys.platform.startswith("win"):
        import fmpy

        return fmpy.calloc, fmpy.free, fmpy.freeLibrary
    libc = ctypes.CDLL(None)
    dlclose = libc.dlclose
    dlclose.argtypes = [ctypes.c_void_p]
    return ctypes.cast(libc.calloc, _ALLOCATE_TYPE), ctypes.cast(libc.free, _FREE_TYPE), dlclose


def _dispatch(env, instance_name, status, category, message) -> None:
    comp = _INSTANCES.get(env or 0)
    if comp is not None:
        comp._on_log(env, instance_name, status, category, message)
    elif status >= WARNING:  # a logged status, not a returned one
        LOG.warning("%s [%s]: %s", (instance_name or b"?").decode("utf-8", "replace"), status,
                    (message or b"").decode("utf-8", "replace"))


def _logger() -> tuple:
    """(the fmi2CallbackLogger of every instance, whether it formats the messages): the compiled
    loop's C function where it is built, else a ctypes callback that fmpy's proxy formats for."""
    if not _DISPATCH:
        module = compiled.load()
        if module is not None:
            module.set_logger(_dispatch)
            _DISPATCH.append((_LOGGER_TYPE(module.logger_address()), True))
        else:
            _DISPATCH.append((_LOGGER_TYPE(_dispatch), False))
    return _DISPATCH[0]


# The hot-path calls.  fmi2DoStep is typed (ctypes converts the two floats); the value accessors
# are untyped and get ready-made ctypes objects (instance pointer, arrays, size), which ctypes
# passes without any conversion: cheaper than checking typed pointer arguments on every call.
_SIG_DO_STEP = (ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)
_SIG_VALUES = (ctypes.c_int,)
_FMI2_TRUE = ctypes.c_int(1)  # noSetFMUStatePriorToCurrentPoint
_FMI2_LAST_SUCCESSFUL_TIME, _FMI2_TERMINATED = 2, 3  # fmi2StatusKind


class FmuComponent:
    """A :class:`~orchestrator.components.Component` for an FMI 2.0 co-simulation FMU: one instance of the FMU at ``fmu_path``.

    The FMU is extracted (safely) into a temporary folder of its own, removed by :meth:`free`; its
    binary is loaded and called through ctypes, the steps by the master's compiled loop where it
    runs (see the module doc).
    Logging is switched on so that the FMU's error messages reach :meth:`last_log_message`
    (pythonfmu sends them only then); messages at Warning and above also go to the Python
    logger ``orchestrator.fmu``.
    """

    _platform = staticmethod(_platform)

    def __new__(cls, name: str, fmu_path: Path | str, info: ModelInfo | None = None, log_size: int = 20):
        """An :class:`Fmi3Component` for an FMI 3.0 FMU, whichever class is asked for by name."""
        if cls is FmuComponent:
            if info is None:
                info = read_model_info(fmu_path)
            if info.fmi_version == "3.0":
                cls = Fmi3Component
        return super().__new__(cls)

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
        LOG.log(logging.WARNING if status == WARNING else logging.INFO if status > WARNING else logging.DEBUG,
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

    # -- the status boundary (see the module doc) -----------------------------------------------
    def _failed(self, function: str, status: int) -> FmiCallError:
        """The FmiCallError of ``function`` having returned ``status`` (worse than WORST_SUCCESS);
        for fmi2DoStep's Discard from an FMU that reports fmi2Terminated, a SimulationEnded."""
        self._worst_status = max(self._worst_status, status)
        if function == "fmi2DoStep" and status == DISCARD:
            ended = self._ended()
            if ended is not None:
                return ended
        return FmiCallError(function, status)

    def _ended(self) -> SimulationEnded | None:
        """After fmi2DoStep returned Discard: a SimulationEnded if the FMU reports that it ended the
        simulation (fmi2GetBooleanStatus(fmi2Terminated), FMI 2.0 4.2.3), at its
        fmi2LastSuccessfulTime if it gives one; None if it does not say so (then the Discard is
        a failure: the step was not completed, and this master does not retry a step)."""
        c_int, c_double = ctypes.c_int, ctypes.c_double
        try:
            get_boolean = self._bind("fmi2GetBooleanStatus", (c_int, ctypes.c_void_p, c_int, ctypes.POINTER(c_int)))
            get_real = self._bind("fmi2GetRealStatus", (c_int, ctypes.c_void_p, c_int, ctypes.POINTER(c_double)))
        except FmiCallError:
            return None
        terminated, last = c_int(0), c_double(math.nan)
        if get_boolean(self._cp, _FMI2_TERMINATED, ctypes.byref(terminated)) > WORST_SUCCESS or not terminated.value:
            return None
        status = get_real(self._cp, _FMI2_LAST_SUCCESSFUL_TIME, ctypes.byref(last))
        return SimulationEnded(last.value if status <= WORST_SUCCESS and math.isfinite(last.value) else None)

    def _not_passed(self, function: str) -> FmiCallError:
        """Values that cannot be passed to ``function`` (no numbers, or too few or many): reported
        as Fatal, the status fmpy's conversion gave them, by both paths."""
        return self._failed(function, FATAL)

    def _check(self, function: str, status: int) -> None:
        """The status of a call outside the steps."""
        if status > WORST_SUCCESS:
            raise self._failed(function, status)

    def _raiser(self) -> Callable[[str, int], None]:
        """What the compiled loop calls on a failed call (the function's name and its status):
        raises the FmiCallError (a SimulationEnded for fmi2DoStep's end).  A weak reference: the
        loop does not take part in garbage collection, so it must not close a cycle back to this
        component."""
        me = weakref.ref(self)

        def fail(function: str, status: int) -> None:
            raise me()._failed(function, status)
        return fail

    # -- the binary ------------------------------------------------------------------------------
    def _address(self, function: str) -> int:
        try:
            return ctypes.cast(getattr(self._dll, function), ctypes.c_void_p).value
        except AttributeError:
            raise FmiCallError("loading the binary", FATAL,
                               f"the shared library of {self.info.model_identifier} has no function {function}") from None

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
        platform, suffix = self._platform()
        path = self._unzipdir / "binaries" / platform / (self.info.model_identifier + suffix)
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

    def _unload_binary(self) -> None:
        _c_library()[2](self._dll._handle)  # as fmpy's freeInstance does

    # -- life cycle --------------------------------------------------------------------------------
    def instantiate(self, start_time: float, stop_time: float | None) -> None:
        self._unzipdir = Path(tempfile.mkdtemp(prefix=f"dmservo_fmu_{self.name}_"))
        safe_extract(self.fmu_path, self._unzipdir)
        self._load_binary()
        c_int, c_void_p, c_double, c_char_p = ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_char_p
        fmi2_instantiate = self._bind("fmi2Instantiate", (c_void_p, c_char_p, c_int, c_char_p, c_char_p,
                                                          ctypes.POINTER(_CallbackFunctions), c_int, c_int))
        self._free_instance = self._bind("fmi2FreeInstance", (None, c_void_p))
        setup = self._bind("fmi2SetupExperiment", (c_int, c_void_p, c_int, c_double, c_double, c_int, c_double))
        self._mode_calls = {name: self._bind(name, (c_int, c_void_p)) for name in (
            "fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2Terminate")}
        self._do_step = self._bind("fmi2DoStep", _SIG_DO_STEP)
        callbacks = _CallbackFunctions()
        callbacks.logger, formats = _logger()
        callbacks.componentEnvironment = self._key
        callbacks.allocateMemory, callbacks.freeMemory, _ = _c_library()
        if not formats:
            try:
                from fmpy.logging import addLoggerProxy  # formats the printf-style varargs for us

                addLoggerProxy(ctypes.byref(callbacks))
            except Exception:  # noqa: BLE001 - without the proxy messages are unformatted, not lost
                pass
        self._callbacks = callbacks  # keep the ctypes callbacks alive as long as the instance
        resources = Path(self._unzipdir, "resources").as_uri()  # as fmpy passes it
        self._c = fmi2_instantiate(self.name.encode("utf-8"), _CO_SIMULATION, self.info.guid.encode("utf-8"),
                                   resources.encode("utf-8"), ctypes.byref(callbacks), 0, 1)
        if not self._c:
            raise FmiCallError("fmi2Instantiate", FATAL, "Failed to instantiate model")
        self._instantiated = True
        self._cp = ctypes.c_void_p(self._c)  # ready-made arguments: ctypes passes them as they are
        self._check("fmi2SetupExperiment", setup(self._cp, 0, 0.0, float(start_time), int(stop_time is not None),
                                                 0.0 if stop_time is None else float(stop_time)))

    def enter_initialization_mode(self) -> None:
        self._check("fmi2EnterInitializationMode", self._mode_calls["fmi2EnterInitializationMode"](self._cp))

    def exit_initialization_mode(self) -> None:
        self._check("fmi2ExitInitializationMode", self._mode_calls["fmi2ExitInitializationMode"](self._cp))

    def do_step(self, t: float, h: float) -> None:
        status = self._do_step(self._cp, t, h, _FMI2_TRUE)
        if status > WORST_SUCCESS:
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
                self._unload_binary()
        finally:
            self._instantiated = False
            if self._unzipdir is not None:
                shutil.rmtree(self._unzipdir, ignore_errors=True)
                self._unzipdir = None

    # -- values -----------------------------------------------------------------------------------
    def _string_function(self, name: str) -> Callable:
        return self._bind(name, (ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint), ctypes.c_size_t,
                                 ctypes.POINTER(ctypes.c_char_p)))

    #: the functions' prefix, the value type of their calls per variable, the ctypes type of a
    #: value per call type (FMI 2.0 here, FMI 3.0 in :class:`Fmi3Component`)
    _PREFIX = "fmi2"
    _CTYPES = _VALUE_TYPES
    _REAL = "Real"

    def _call_type(self, v) -> str:
        return "Integer" if v.type == "Enumeration" else v.type

    def _value_args(self, vrs, size, buf) -> tuple:
        """The ready-made arguments of a value call (FMI 3.0 adds the number of values)."""
        return (ctypes.c_void_p(self._c), vrs, size, buf)

    def _groups(self, names: Sequence[str]):
        groups: dict[str, list[tuple[int, int]]] = {}
        for i, n in enumerate(names):
            try:
                v = self.variables[n]
            except KeyError:
                raise ValueError(f"component {self.name!r} has no variable {n!r}") from None
            groups.setdefault(self._call_type(v), []).append((i, v.value_reference))
        return groups

    def _plans(self, names: Sequence[str], direction: str) -> list[tuple]:
        """Per FMI type of ``names`` (``direction`` "Get" or "Set"): (type, positions in
        ``names``, value references, buffer, bound function, its ready-made arguments); Strings
        have no buffer nor arguments (their calls convert each time)."""
        plans = []
        for t, items in self._groups(names).items():
            idx = [i for i, _ in items]
            vrs = (ctypes.c_uint * len(items))(*[vr for _, vr in items])  # fmi2ValueReference, fmi3ValueReference
            ctype = self._CTYPES.get(t)
            if ctype is None:
                if t != "String":
                    raise ValueError(f"component {self.name!r}: the master does not exchange {t} values")
                plans.append((t, idx, vrs, None, self._string_function(f"{self._PREFIX}{direction}String"), None))
                continue
            buf = (ctype * len(items))()
            plans.append((t, idx, vrs, buf, self._bind(f"{self._PREFIX}{direction}{t}", _SIG_VALUES),
                          self._value_args(vrs, ctypes.c_size_t(len(items)), buf)))
        return plans

    def getter(self, names: Sequence[str]) -> Callable[[], list[Value]]:
        n = len(names)
        plans = self._plans(names, "Get")
        if all(plan[0] != "String" for plan in plans):
            return self._mixed_getter(plans, n)

        def get() -> list[Value]:
            out: list[Value] = [None] * n  # type: ignore[list-item]
            for t, idx, vrs, buf, function, addresses in plans:
                if t == "String":
                    buf = (ctypes.c_char_p * len(vrs))()
                    self._check(f"{self._PREFIX}GetString", function(*self._string_args(vrs, buf)))
                    values = [v.decode("utf-8") if isinstance(v, bytes) else v for v in buf]
                else:
                    self._check(f"{self._PREFIX}Get{t}", function(*addresses))
                    values = [bool(v) for v in buf] if t == "Boolean" else buf[:]
                for i, v in zip(idx, values):
                    out[i] = v
            return out
        return get

    def _mixed_getter(self, plans, n: int) -> Callable[[], list[Value]]:
        """A getter of Reals, Integers and Booleans (the controller's outputs hold n_samples and
        saturated among its Reals): one bound call per type, merged into the outputs' order by one
        precomputed permutation; a getter of one type in order is that call alone."""
        if n == 0:
            return list
        readers, order = [], []
        for t, idx, vrs, buf, function, addresses in plans:
            readers.append(self._typed_reader(f"{self._PREFIX}Get{t}", function, addresses, buf, t == "Boolean"))
            order += idx
        if len(readers) == 1 and order == list(range(n)):  # one type in order: the hot path of all Reals
            return readers[0]
        position = {out_index: k for k, out_index in enumerate(order)}
        arrange = operator.itemgetter(*(position[i] for i in range(n)))
        readers = tuple(readers)

        if n == 1:
            return lambda: [arrange(readers[0]())]

        def get_mixed() -> list[Value]:
            values: list[Value] = []
            for read in readers:
                values += read()
            return list(arrange(values))
        return get_mixed

    def _typed_reader(self, name: str, function, addresses, buf, boolean: bool) -> Callable[[], list[Value]]:
        """One bound fmi2Get<Type> call into ``buf``, its status checked inline (a hot call), its
        values as a list."""
        failed = self._failed
        if boolean:
            def read() -> list[Value]:
                status = function(*addresses)
                if status > WORST_SUCCESS:
                    raise failed(name, status)
                return [v != 0 for v in buf]
        else:
            def read() -> list[Value]:
                status = function(*addresses)
                if status > WORST_SUCCESS:
                    raise failed(name, status)
                return buf[:]
        return read

    def setter(self, names: Sequence[str]) -> Callable[[Sequence[Value]], None]:
        plans = self._plans(names, "Set")

        if len(plans) == 1 and plans[0][0] == self._REAL:  # the hot path: all Reals (Float64)
            _, _, vrs, buf, set_real, addresses = plans[0]
            name = f"{self._PREFIX}Set{self._REAL}"

            def set_reals(values: Sequence[Value]) -> None:
                try:
                    buf[:] = values  # the FMU copies the values during the call: one buffer will do
                except Exception:  # noqa: BLE001 - a value that is no number, or a wrong count
                    raise self._not_passed(name) from None
                status = set_real(*addresses)
                if status > WORST_SUCCESS:
                    raise self._failed(name, status)
            return set_reals

        prefix = self._PREFIX
        fmi3 = prefix == "fmi3"

        def set_(values: Sequence[Value]) -> None:
            for t, idx, vrs, buf, function, addresses in plans:
                if t == "String":
                    strings = (ctypes.c_char_p * len(vrs))(*[str(values[i]).encode("utf-8") for i in idx])
                    self._check(f"{prefix}SetString", function(*self._string_args(vrs, strings)))
                    continue
                chunk = [values[i] for i in idx]
                if t == "Integer" or t in _INTEGER_RANGES:  # ctypes would wrap an int beyond its type silently
                    for i, v in zip(idx, chunk):
                        why = isinstance(v, int) and integer_range_problem(v, t if fmi3 else None)
                        if why:
                            raise FmiCallError(f"{prefix}Set{t}", ERROR, f"{names[i]}: {why}")  # not called
                try:
                    buf[:] = chunk
                except Exception:  # noqa: BLE001 - as for Reals
                    raise self._not_passed(f"{prefix}Set{t}") from None
                self._check(f"{prefix}Set{t}", function(*addresses))
        return set_

    def _string_args(self, vrs, strings) -> tuple:
        return (self._cp, vrs, len(vrs), strings)

    # -- the master's compiled loop ---------------------------------------------------------------
    def compiled_slot(self, in_names: Sequence[str], out_names: Sequence[str], through: Sequence[int]) -> dict | None:
        """What the compiled loop (``steploop.c``) needs to step this instance with ``in_names``
        set and ``out_names`` read (``through``: positions in ``out_names`` read before the step):
        the instance and fmi2DoStep addresses, whether the GIL is released, per FMI type the
        function address, value references and positions, the kind of each output, and
        ``on_failure(function, status)``, which raises what the adapter's own calls raise.  None
        where the loop cannot take it: not instantiated, a String among the values, or a
        ``do_step`` that is not the FMU's (replaced on the instance or in a subclass)."""
        if (not self._instantiated or "do_step" in self.__dict__
                or type(self).do_step not in (FmuComponent.do_step, Fmi3Component.do_step)):
            return None
        sets = self._compiled_calls(in_names, "Set")
        gets = self._compiled_calls(out_names, "Get")
        throughs = self._compiled_calls([out_names[p] for p in through], "Get")
        if sets is None or gets is None or throughs is None:
            return None
        throughs = [(kind, fn, name, vrs, [through[p] for p in pos]) for kind, fn, name, vrs, pos in throughs]
        kinds = [0] * len(out_names)
        for kind, _, _, _, pos in gets:
            for p in pos:
                kinds[p] = kind
        return {"instance": self._c, "do_step": self._address(f"{self._PREFIX}DoStep"),
                "release_gil": not self._hosts_python, "sets": sets, "gets": gets, "throughs": throughs,
                "kinds": kinds, "on_failure": self._raiser(), "fmi_version": 3 if self._PREFIX == "fmi3" else 2}

    def _compiled_calls(self, names: Sequence[str], direction: str) -> list[tuple] | None:
        """Per FMI type of ``names``: (kind, address of fmi2<direction><Type>, its name, value
        references, positions in ``names``) for the compiled loop; None if a String is among them."""
        out = []
        kinds = COMPILED_KINDS if self._PREFIX == "fmi2" else COMPILED_KINDS_FMI3
        for t, items in self._groups(names).items():
            kind = kinds.get(t)
            if kind is None:
                return None
            function = f"{self._PREFIX}{direction}{t}"
            out.append((kind, self._address(function), function, [vr for _, vr in items], [i for i, _ in items]))
        return out


#: the value kinds of the compiled loop (steploop.c): a Real, an fmi2Integer (also an
#: Enumeration), an fmi2Boolean; FMI 3.0's by their types
COMPILED_KINDS = {"Real": 0, "Integer": 1, "Boolean": 2}
COMPILED_KINDS_FMI3 = {"Float64": 3, "Float32": 4, "Int8": 5, "UInt8": 6, "Int16": 7, "UInt16": 8, "Int32": 9,
                       "UInt32": 10, "Boolean": 11}


@functools.lru_cache(maxsize=None)
def _platform3() -> tuple[str, str]:
    """(the folder of ``binaries/``, the library suffix) of FMI 3.0 on this machine: its platform
    tuple ``<architecture>-<system>`` (FMI 3.0, 2.5.1.1), as fmpy names it."""
    import platform

    machine = platform.machine().lower()
    arch = ("x86_64" if machine in ("x86_64", "amd64") else "aarch64" if machine in ("aarch64", "arm64")
            else "x86" if machine in ("i386", "i686", "x86", "x86pc") else machine)
    for prefix, system, suffix in (("win", "windows", ".dll"), ("linux", "linux", ".so"), ("darwin", "darwin", ".dylib")):
        if sys.platform.startswith(prefix):
            return f"{arch}-{system}", suffix
    raise FmiCallError("loading the binary", FATAL, f"no FMI 3.0 platform for {sys.platform}")


# FMI 3.0's logMessage callback (fmi3FunctionTypes.h): not variadic, the message is formatted
_LOG_MESSAGE_TYPE = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p)


def _dispatch3(env, status, category, message) -> None:
    comp = _INSTANCES.get(env or 0)
    if comp is not None:
        comp._on_log(env, None, status, category, message)
    elif status >= WARNING:
        LOG.warning("FMI 3.0 FMU [%s]: %s", status, (message or b"").decode("utf-8", "replace"))


_LOG_MESSAGE = _LOG_MESSAGE_TYPE(_dispatch3)
_FMI3_VALUE_TYPES = {"Float64": ctypes.c_double, "Float32": ctypes.c_float, "Int8": ctypes.c_int8,
                     "UInt8": ctypes.c_uint8, "Int16": ctypes.c_int16, "UInt16": ctypes.c_uint16,
                     "Int32": ctypes.c_int32, "UInt32": ctypes.c_uint32, "Boolean": ctypes.c_bool}
_SIG_DO_STEP3 = (ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_bool,
                 ctypes.POINTER(ctypes.c_bool), ctypes.POINTER(ctypes.c_bool), ctypes.POINTER(ctypes.c_bool),
                 ctypes.POINTER(ctypes.c_double))


class Fmi3Component(FmuComponent):
    """The adapter of an FMI 3.0 Co-Simulation FMU (``FmuComponent(...)`` of an FMI 3.0 FMU makes
    one): the FMI 2.0 adapter's life cycle, accessors and status boundary over the FMI 3.0 calls.

    It instantiates with ``fmi3InstantiateCoSimulation`` (the instantiation token; the resources
    folder as a native path ending in a separator; eventModeUsed = false, earlyReturnAllowed =
    false, no intermediate variables and no intermediateUpdate callback), so the FMU goes from
    Initialization Mode straight to Step Mode and handles its events inside ``fmi3DoStep``; start
    and stop time are given to ``fmi3EnterInitializationMode`` (FMI 3.0 has no SetupExperiment).
    ``fmi3DoStep``'s outputs are judged with its status (:meth:`_step_outcome`): terminateSimulation
    ends the run at lastSuccessfulTime (a :class:`SimulationEnded`, with OK, Warning or Discard);
    eventHandlingNeeded or earlyReturn, which the FMU may not set when instantiated so, fail the
    step naming them; a Discard without terminateSimulation fails as in FMI 2.0.  Values are read
    and written by their FMI 3.0 types (Float64, Float32, Int8 to UInt32, Boolean, String)."""

    _PREFIX = "fmi3"
    END_REASON = "fmi3DoStep returned terminateSimulation = true"
    _CTYPES = _FMI3_VALUE_TYPES
    _REAL = "Float64"
    _platform = staticmethod(_platform3)

    def _call_type(self, v) -> str:
        return v.fmi_type

    def _value_args(self, vrs, size, buf) -> tuple:
        return (ctypes.c_void_p(self._c), vrs, size, buf, size)  # nValues: scalars, one value each

    def _string_args(self, vrs, strings) -> tuple:
        return (self._cp, vrs, len(vrs), strings, len(vrs))

    def _string_function(self, name: str) -> Callable:
        return self._bind(name, (ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint), ctypes.c_size_t,
                                 ctypes.POINTER(ctypes.c_char_p), ctypes.c_size_t))

    def instantiate(self, start_time: float, stop_time: float | None) -> None:
        self._unzipdir = Path(tempfile.mkdtemp(prefix=f"dmservo_fmu_{self.name}_"))
        safe_extract(self.fmu_path, self._unzipdir)
        self._load_binary()
        c_int, c_void_p, c_double, c_char_p, c_bool = (ctypes.c_int, ctypes.c_void_p, ctypes.c_double,
                                                       ctypes.c_char_p, ctypes.c_bool)
        instantiate = self._bind("fmi3InstantiateCoSimulation", (
            c_void_p, c_char_p, c_char_p, c_char_p, c_bool, c_bool, c_bool, c_bool, ctypes.POINTER(ctypes.c_uint),
            ctypes.c_size_t, c_void_p, _LOG_MESSAGE_TYPE, c_void_p))
        self._free_instance = self._bind("fmi3FreeInstance", (None, c_void_p))
        self._enter_init = self._bind("fmi3EnterInitializationMode",
                                      (c_int, c_void_p, c_bool, c_double, c_double, c_bool, c_double))
        self._mode_calls = {name: self._bind(name, (c_int, c_void_p))
                            for name in ("fmi3ExitInitializationMode", "fmi3Terminate")}
        self._do_step = self._bind("fmi3DoStep", _SIG_DO_STEP3)
        self._step_outputs = (ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool(), ctypes.c_double())
        self._step_refs = tuple(ctypes.byref(x) for x in self._step_outputs)
        self._start_stop = (float(start_time), stop_time)
        resources = str(self._unzipdir / "resources") + os.sep  # FMI 3.0: a native path, its separator last
        self._c = instantiate(self.name.encode("utf-8"), self.info.guid.encode("utf-8"), resources.encode("utf-8"),
                              False, True, False, False, None, 0, self._key, _LOG_MESSAGE, None)
        if not self._c:
            raise FmiCallError("fmi3InstantiateCoSimulation", FATAL, "Failed to instantiate model")
        self._instantiated = True
        self._cp = ctypes.c_void_p(self._c)

    def enter_initialization_mode(self) -> None:
        start, stop = self._start_stop
        self._check("fmi3EnterInitializationMode", self._enter_init(
            self._cp, False, 0.0, start, stop is not None, 0.0 if stop is None else float(stop)))

    def exit_initialization_mode(self) -> None:
        self._check("fmi3ExitInitializationMode", self._mode_calls["fmi3ExitInitializationMode"](self._cp))

    def do_step(self, t: float, h: float) -> None:
        event, terminate, early, last = self._step_outputs
        status = self._do_step(self._cp, t, h, True, *self._step_refs)
        if status > WORST_SUCCESS or terminate.value or early.value or event.value:
            raise self._step_outcome(status, event.value, terminate.value, early.value, last.value)

    def _step_outcome(self, status: int, event: bool, terminate: bool, early: bool, last: float) -> FmiCallError:
        """What ``fmi3DoStep`` returning ``status`` with these outputs means (called only when the
        status is worse than success or an output is set): the FMU ending the simulation
        (terminateSimulation, FMI 3.0 4.2.3: a SimulationEnded at lastSuccessfulTime, whatever
        the status up to Discard), else a failure naming what it did."""
        if status <= DISCARD and terminate:
            if status > WORST_SUCCESS:
                self._worst_status = max(self._worst_status, status)
            return SimulationEnded(last if math.isfinite(last) else None, "fmi3DoStep")
        if status > WORST_SUCCESS:
            return self._failed("fmi3DoStep", status)
        at = f"lastSuccessfulTime = {last!r} s"
        if early:
            return FmiCallError("fmi3DoStep", status, f"earlyReturn = true ({at}), but the master instantiated it "
                                                      "with earlyReturnAllowed = false: the step was not completed")
        return FmiCallError("fmi3DoStep", status, f"eventHandlingNeeded = true ({at}), but the master instantiated "
                                                  "it with eventModeUsed = false, where FMI 3.0 forbids that")

    def _failed(self, function: str, status: int) -> FmiCallError:
        self._worst_status = max(self._worst_status, status)
        return FmiCallError(function, status)

    def _raiser(self) -> Callable:
        """What the compiled loop calls on a failed call, and after an ``fmi3DoStep`` whose status or
        outputs need judging (with those outputs): raises what :meth:`do_step` raises."""
        me = weakref.ref(self)

        def fail(function: str, status: int, *outputs) -> None:
            raise (me()._step_outcome(status, *outputs) if outputs else me()._failed(function, status))
        return fail

    def terminate(self) -> None:
        if not self._instantiated or self._terminated or self._worst_status >= ERROR:
            return  # FMI 3.0 too: after Error or Fatal, only fmi3FreeInstance (after Error) is allowed
        self._terminated = True
        self._check("fmi3Terminate", self._mode_calls["fmi3Terminate"](self._cp))
