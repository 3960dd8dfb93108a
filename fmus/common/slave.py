"""The FMI glue shared by this project's pythonfmu slaves: registration, checking, state.

A slave class declares ``VARIABLES`` (a tuple of :class:`~fmus.common.spec.Var`) and
implements three hooks: :meth:`SpecSlave.initialize` (after initialization mode, parameters
final), :meth:`SpecSlave.step` (one communication step) and
:meth:`SpecSlave.save_internal`/:meth:`SpecSlave.load_internal` (everything that is not an FMI
variable: solver state, counters, covariance).  Everything else, the FMI state machine
checks, value checks and FMU state, is done here once.

Every variable with a stored value lives in a :class:`~fmus.common.values.Values` store
by value reference (the attributes of those names are properties on it): compiled, the native
wrapper gets, sets and steps on it without the interpreter (``README.md``, "The hot path").

Errors are raised as :class:`FmuInputError`; the project's native FMI wrapper
(``native/fmi2_python.c``) turns any Python exception into ``fmi2Error`` with the message
logged, and keeps the instance alive.
"""
from __future__ import annotations

import math
import operator
import sys
from typing import Any, ClassVar

from pythonfmu import Boolean, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real

from . import metadata
from . import values as _pure_values
from .spec import Var, by_name


class FmuInputError(ValueError):
    """A value, step or call the FMU refuses; the message names the thing and what is allowed."""


_PY_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean}


def _open_range(var: Var) -> tuple[float, float]:
    """(lo, hi): every value with lo < value < hi passes ``var.range_problem`` (not conversely)."""
    return (-math.inf if var.min is None else float(var.min), math.inf if var.max is None else float(var.max))


_KINDS = {"Real": _pure_values.REAL, "Integer": _pure_values.INTEGER, "Boolean": _pure_values.BOOLEAN}


def _stored(var: Var) -> bool:
    """Whether ``var`` has a stored value (a calculated one is the subclass's to compute when read)."""
    return var.initial != "calculated"


def _value_property(vr: int, var: Var) -> property:
    """The attribute ``var.name``: the value in the slave's store at value reference ``vr``."""
    if var.type == "Real":
        def get(self):
            return self._values.real_value(vr)

        def set_(self, value):
            self._values.set_real_value(vr, value)
    elif var.type == "Integer":
        def get(self):
            return self._values.integer_value(vr)

        def set_(self, value):
            self._values.set_integer_value(vr, int(value))
    else:
        def get(self):
            return self._values.integer_value(vr) != 0

        def set_(self, value):
            self._values.set_integer_value(vr, 1 if value else 0)
    return property(get, set_, doc=f"{var.name} [{var.unit or '-'}]: {var.description}")


class SpecSlave(Fmi2Slave):
    """Base class of the project's slaves (not itself an FMU)."""

    # the modelDescription's attributes (pythonfmu reads the class's first): the project's one
    # version, licence and copyright (metadata.py)
    author = metadata.AUTHOR
    version = metadata.VERSION
    license = metadata.LICENSE
    copyright = metadata.COPYRIGHT

    VARIABLES: ClassVar[tuple[Var, ...]] = ()
    #: the modules the slave runs (``compiled.fmu_modules``): its model and the value store, compiled
    #: together or both their sources; None: the sources
    MODULES: ClassVar[Any] = None

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        # every stored variable is an attribute on the store; pythonfmu numbers the variables from 0
        # in the order they are registered (asserted in __init__)
        for vr, var in enumerate(cls.VARIABLES):
            if _stored(var):
                taken = getattr(cls, var.name, None)
                if taken is not None and not isinstance(taken, property):
                    raise TypeError(f"{cls.__name__}: the variable {var.name!r} would hide the attribute of that name")
                setattr(cls, var.name, _value_property(vr, var))

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._spec = by_name(self.VARIABLES)
        self._phase = "instantiated"
        self.start_time = 0.0
        first = len(self.vars)
        if first != 0:
            raise TypeError(f"{type(self).__name__}: {first} variables were registered before the spec's")
        values = self.MODULES["fmus.common.values"] if self.MODULES is not None else _pure_values
        self._values = values.Values(
            [_KINDS[v.type] if _stored(v) else _pure_values.NONE for v in self.VARIABLES],
            [_open_range(v)[0] if v.type == "Real" and v.causality == "input" else math.nan for v in self.VARIABLES],
            [_open_range(v)[1] if v.type == "Real" and v.causality == "input" else math.nan for v in self.VARIABLES])
        # the native wrapper's C entry: gets, sets and (once the model is bound) steps without Python
        self._fmi2_fast = self._values if self._values.capsule is not None else None
        for var in self.VARIABLES:
            if var.initial != "calculated":  # a calculated value is the subclass's to provide
                setattr(self, var.name, var.start)
            self.register_variable(self._make_variable(var), nested=False)
        # The fast paths of get_real/set_real (they run every communication step): value
        # reference -> attribute, for the Reals registered above (pythonfmu numbers them in order).
        # Anything else takes pythonfmu's general path, with its checks and messages.
        self._real_attr = {first + i: sys.intern(v.name) for i, v in enumerate(self.VARIABLES) if v.type == "Real"}
        self._real_inputs = {first + i: (sys.intern(v.name), *_open_range(v)) for i, v in enumerate(self.VARIABLES)
                             if v.type == "Real" and v.causality == "input"}
        # and of get_integer/get_boolean: a master that records every output reads the
        # controller's n_samples and saturated every step too
        self._integer_attr = {first + i: sys.intern(v.name) for i, v in enumerate(self.VARIABLES) if v.type == "Integer"}
        self._boolean_attr = {first + i: sys.intern(v.name) for i, v in enumerate(self.VARIABLES) if v.type == "Boolean"}
        # The same tables for the project's native FMI wrapper, which then reads and stores these
        # values without calling get_real/set_real (see FastInput in native/fmi2_python.c).
        size = first + len(self.VARIABLES)
        self._fmi2_real_attributes = tuple(self._real_attr.get(vr) for vr in range(size))
        self._fmi2_integer_attributes = tuple(self._integer_attr.get(vr) for vr in range(size))
        self._fmi2_boolean_attributes = tuple(self._boolean_attr.get(vr) for vr in range(size))
        self._fmi2_real_inputs = tuple(self._real_inputs.get(vr) for vr in range(size))
        # The Real outputs, checked finite after every step (one attrgetter and one sum: a NaN or
        # an infinity anywhere makes the sum non-finite; only then each value is looked at).
        self._real_outputs = tuple(sys.intern(v.name) for v in self.VARIABLES
                                   if v.type == "Real" and v.causality == "output")
        self._read_outputs = operator.attrgetter(*self._real_outputs, "start_time", "start_time")  # a tuple

    # -- registration ---------------------------------------------------------------------------
    def _make_variable(self, var: Var):
        kwargs = dict(
            causality=getattr(Fmi2Causality, var.causality),
            variability=getattr(Fmi2Variability, var.variability),
            description=var.description,
            getter=(lambda name=var.name: getattr(self, name)),
        )
        if var.initial is not None:
            kwargs["initial"] = getattr(Fmi2Initial, var.initial)
        if var.causality in ("parameter", "input"):
            kwargs["setter"] = lambda value, v=var: self._set_checked(v, value)
        else:
            # pythonfmu would attach a plain setter to outputs too: refuse instead
            kwargs["setter"] = lambda value, v=var: self._refuse_set(v, value)
        return _PY_TYPES[var.type](var.name, **kwargs)

    def _refuse_set(self, var: Var, value: Any) -> None:
        raise FmuInputError(f"{var.name} is an {var.causality}: it cannot be set (got {value!r})")

    def _set_checked(self, var: Var, value: Any) -> None:
        if var.variability == "fixed" and self._phase == "step":
            raise FmuInputError(
                f"{var.name} is a fixed parameter: it can only be set before "
                f"fmi2ExitInitializationMode (got {value!r} during the simulation)"
            )
        if var.type == "Real":
            value = float(value)
        elif var.type == "Integer":
            value = int(value)
        else:
            value = bool(value)
        problem = var.range_problem(value)
        if problem:
            raise FmuInputError(problem)
        setattr(self, var.name, value)
        if var.causality == "parameter" and self._phase == "step":
            self.parameters_changed()

    # -- values: fast paths of pythonfmu's get_real/set_real -------------------------------------
    def _from_table(self, table: dict, convert, vrs, general: str):
        try:
            return [convert(getattr(self, table[vr])) for vr in vrs]
        except KeyError:  # not one of our variables of that type: pythonfmu's path raises its own error
            return getattr(super(), general)(vrs)

    def get_real(self, vrs):
        return self._from_table(self._real_attr, float, vrs, "get_real")

    def get_integer(self, vrs):
        return self._from_table(self._integer_attr, int, vrs, "get_integer")

    def get_boolean(self, vrs):
        return self._from_table(self._boolean_attr, bool, vrs, "get_boolean")

    def set_real(self, vrs, values):
        inputs = self._real_inputs
        for vr, value in zip(vrs, values):
            entry = inputs.get(vr)
            if entry is not None and type(value) is float:
                name, lo, hi = entry
                if lo < value < hi:  # inside the open range (so finite): nothing to refuse
                    setattr(self, name, value)
                    continue
            super().set_real([vr], [value])  # checks, refuses with the message, or sets

    # -- FMI calls --------------------------------------------------------------------------------
    def setup_experiment(self, start_time: float, stop_time=None, tolerance=None) -> None:
        if not math.isfinite(start_time):
            raise FmuInputError(f"startTime = {start_time!r} is not a finite number")
        self.start_time = float(start_time)

    def enter_initialization_mode(self) -> None:
        self._phase = "initialization"

    def exit_initialization_mode(self) -> None:
        problems = self.check_parameters()
        if problems:
            raise FmuInputError("; ".join(problems))
        self.initialize(self.start_time)
        self._check_outputs("fmi2ExitInitializationMode")
        self._phase = "step"

    def do_step(self, current_time: float, step_size: float) -> bool:
        # the usual case in one test (NaN fails every comparison); anything else is checked below
        if not (0.0 < step_size < math.inf and -math.inf < current_time < math.inf and self._phase == "step"):
            if self._phase != "step":
                raise FmuInputError(f"fmi2DoStep called before fmi2ExitInitializationMode (phase: {self._phase})")
            if not math.isfinite(step_size) or step_size <= 0.0:
                raise FmuInputError(f"communicationStepSize = {step_size!r}: expected a finite number > 0")
            if not math.isfinite(current_time):
                raise FmuInputError(f"currentCommunicationPoint = {current_time!r} is not a finite number")
        ok = self.step(current_time, step_size)
        try:
            if math.isfinite(sum(self._read_outputs(self))):
                return ok
        except TypeError:  # an output that is no number: named below
            pass
        self._check_outputs(f"the step from t = {current_time!r} s by {step_size!r} s")
        return ok

    def _check_outputs(self, when: str) -> None:
        """Every Real output must be a finite number: a result such as e = -inf (finite inputs
        whose difference overflows) is an error at the step that made it, never returned as OK."""
        for name in self._real_outputs:
            value = getattr(self, name)
            try:
                finite = math.isfinite(value)
            except TypeError:
                raise FmuInputError(f"{when} gave {name} = {value!r}, which is not a number") from None
            if not finite:
                raise FmuInputError(f"{when} gave {name} = {value!r}: a non-finite result (the inputs or "
                                    "parameters are outside what the model can compute with)")

    def _fmi2_fast_error(self, code: int, current_time: float, step_size: float) -> None:
        """The native wrapper's call after the compiled step failed with ``code``: raise its message."""
        self.step_error(code, current_time, step_size)
        raise FmuInputError(f"the step from t = {current_time!r} s by {step_size!r} s failed (code {code})")

    # -- hooks for subclasses ---------------------------------------------------------------------
    def step_error(self, code: int, current_time: float, step_size: float) -> None:
        """Raise the error the model's step reported as ``code`` (its compiled step and its Python
        ``step`` report the same codes)."""
    def check_parameters(self) -> list[str]:
        """Cross-parameter problems (each value alone is checked when it is set)."""
        return []

    def initialize(self, start_time: float) -> None:
        """Compute initial internal state and outputs from the parameters."""

    def parameters_changed(self) -> None:
        """A tunable parameter changed during the simulation."""

    def step(self, current_time: float, step_size: float) -> bool:
        raise NotImplementedError

    def save_internal(self) -> dict[str, Any]:
        """Everything that is not an FMI variable, as JSON-compatible values.

        Return fresh objects (copies of lists), never references to live internals: the host
        may keep the state and set it again later."""
        return {}

    def load_internal(self, internal: dict[str, Any]) -> None:
        """Inverse of :meth:`save_internal`; copy what you keep (the state may be set again)."""

    # -- FMU state (complete: variables, phase, and the subclass's internal state) ---------------
    def _get_fmu_state(self) -> dict[str, Any]:
        return {
            # calculated locals (state derivatives) are computed from the rest, not stored
            "variables": {var.name: getattr(self, var.name) for var in self.VARIABLES if var.initial != "calculated"},
            "phase": self._phase,
            "start_time": self.start_time,
            "internal": self.save_internal(),
        }

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        """All or nothing: a state that is refused (unknown or out-of-range values, a model state
        that does not load, parameters that do not fit together) leaves the instance as it was."""
        variables, phase, start_time, internal = self._checked_state(state)
        backup = self._get_fmu_state()
        try:
            self._apply_state(variables, phase, start_time, internal)
            if phase == "step":
                problems = self.check_parameters()
                if problems:
                    raise FmuInputError("the FMU state's parameters: " + "; ".join(problems))
        except BaseException:
            self._apply_state(*self._checked_state(backup))
            raise

    _PHASES = ("instantiated", "initialization", "step")

    def _checked_state(self, state: Any) -> tuple[dict[str, Any], str, float, Any]:
        name = type(self).__name__
        try:
            variables, phase, internal = state["variables"], state["phase"], state["internal"]
            start_time = state.get("start_time", 0.0)
        except (KeyError, TypeError, AttributeError) as exc:
            raise FmuInputError(f"not an FMU state of {name}: missing {exc}") from None
        if not isinstance(variables, dict):
            raise FmuInputError(f"not an FMU state of {name}: its variables are {type(variables).__name__}")
        unknown = set(variables) - set(self._spec)
        if unknown:
            raise FmuInputError(f"FMU state holds unknown variables {sorted(unknown)}")
        if phase not in self._PHASES:
            raise FmuInputError(f"FMU state: phase {phase!r} is not one of {self._PHASES}")
        if type(start_time) not in (int, float) or not math.isfinite(start_time):
            raise FmuInputError(f"FMU state: start_time = {start_time!r} is not a finite number")
        checked = {}
        for var_name, value in variables.items():
            var = self._spec[var_name]
            if var.type == "Boolean":
                ok = type(value) is bool or (type(value) is int and value in (0, 1))
                value = bool(value) if ok else value
            elif var.type == "Integer":
                ok = isinstance(value, int) and not isinstance(value, bool)
            else:
                ok = isinstance(value, (int, float)) and not isinstance(value, bool)
                value = float(value) if ok else value
            if not ok:
                raise FmuInputError(f"FMU state: {var_name} = {value!r} is not a {var.type}")
            problem = var.range_problem(value)
            if problem:
                raise FmuInputError(f"FMU state: {problem}")
            checked[var_name] = value
        return checked, phase, float(start_time), internal

    def _apply_state(self, variables: dict[str, Any], phase: str, start_time: float, internal: Any) -> None:
        for name, value in variables.items():
            setattr(self, name, value)
        self._phase = phase
        self.start_time = start_time
        self.load_internal(internal)
