"""The plant's integrator: adaptive Dormand-Prince 5(4) with located mode-switching events.

It runs inside the FMU's do_step, so that the outputs do not depend on the master's
communication step: steps are chosen by the local error estimate (rtol, atol), not by the
communication step; a step that would pass a communication point is shortened to end on it,
and the step size the error control proposed is kept for the next communication step.

Events (gear contact and separation, stick and slip, see :mod:`fmus.plant.model`) are
detected at the end of each accepted step, located on the step's 4th-order continuous
extension by the Illinois method to ``event_tol`` in time, and the integration restarts at the
event in the new mode.  The Dormand-Prince tableau is the standard one (Hairer, Norsett,
Wanner, Solving ODE I, 2nd ed., II.5), the dense output the one of scipy's RK45.

The stepping loop itself is :func:`fmus.plant.kernel.advance`, on the state of a
:class:`fmus.plant.kernel.Plant`: compiled ahead of time where the compiled module is valid
(:mod:`fmus.common.compiled`), else the source.  This class holds that state and turns the
kernel's status codes into :class:`IntegrationError`.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, Mapping

from fmus.common.compiled import load as _load

from . import kernel as _source  # the layout and the limits, the same in the compiled module
from .model import PlantParameters, StartState

MAX_STEPS_PER_CALL = _source.MAX_STEPS_PER_CALL
MAX_EVENTS_PER_CALL = _source.MAX_EVENTS_PER_CALL
SAFETY, MIN_FACTOR, MAX_FACTOR = _source.SAFETY, _source.MIN_FACTOR, _source.MAX_FACTOR


def default_kernel():
    """The kernel module the integrators run by default: the compiled one when it is valid."""
    return _load("fmus.plant.kernel").module


@dataclass(frozen=True)
class Tolerances:
    """The integrator's error control; the first three are the FMU's parameters of that name.

    One set for every user (the FMU's start values, :class:`PlantIntegrator`'s defaults, the
    in-process loop), so that a plant integrated in-process is the FMU's to the last bit."""

    rtol: float = 1e-8  # 1, relative tolerance of the local error estimate
    atol: float = 1e-10  # absolute tolerance, in the states' units (rad, rad/s, A)
    h_max: float = 0.01  # s, largest step
    event_tol: float = 1e-12  # s, width to which an event is located in time


DEFAULT_TOLERANCES = Tolerances()
#: the tolerances that are FMU parameters (``event_tol`` is not)
TOLERANCE_VARIABLES = ("rtol", "atol", "h_max")


class IntegrationError(RuntimeError):
    """The plant could not be integrated over a communication step (the message says why)."""


#: the largest |state| a saved state may hold, in the states' units (rad, rad/s, A): far beyond any
#: state of a run (theta_m_0 is limited to 1e6 rad, the drives' speed by U_max), so that a crafted
#: or corrupted state (x = 1e300, whose products overflow in the kernel) is refused when it is set
STATE_BOUND = 1e12
#: an event function below -this at a restored state holds a mode its state has left (advance()
#: ends every step with each of them >= 0: a negative one would have been located and switched)
MODE_TOLERANCE = 1e-12


def _state_problem(s, n_states: int, n_modes: int) -> str | None:
    import math

    def number(v) -> bool:
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

    try:
        if not number(s["t"]):
            return f"t = {s['t']!r}"
        if not number(s["h"]) or s["h"] <= 0:
            return f"h = {s['h']!r} (expected a finite step > 0)"
        if len(s["x"]) != n_states or not all(number(v) for v in s["x"]):
            return f"x = {s['x']!r} (expected {n_states} finite numbers)"
        if not all(abs(v) <= STATE_BOUND for v in s["x"]):
            return f"x = {s['x']!r} (a state beyond +-{STATE_BOUND:g}, which no run of the plant reaches)"
        if len(s["modes"]) != n_modes or not all(type(m) is int and m in (-1, 0, 1) for m in s["modes"]):
            return f"modes = {s['modes']!r} (expected {n_modes} modes, each -1, 0 or 1)"
        for k in ("n_steps", "n_rejected", "n_events"):
            if not isinstance(s[k], int) or s[k] < 0:
                return f"{k} = {s[k]!r} (expected an integer >= 0)"
    except (KeyError, TypeError) as exc:
        return f"missing or malformed {exc}"
    return None


class PlantIntegrator:
    """Integrates the plant state from ``t`` to a communication point with inputs held.

    Its state (``t``, ``x``, ``modes``, ``h`` and the counters) lives in a ``kernel.Plant`` and is
    saved and restored as plain floats and ints by :meth:`save`/:meth:`load` for the FMU state.
    ``kernel`` selects the kernel module (default :func:`default_kernel`: compiled when it can be used; the
    tests pass the source, ``fmus.plant.kernel``, to compare).  The tolerances default to
    :data:`DEFAULT_TOLERANCES`, the FMU's.  The initial mode depends on the state only, not on the
    inputs.
    """

    def __init__(self, p: PlantParameters, x0, t0: float, rtol: float = DEFAULT_TOLERANCES.rtol,
                 atol: float = DEFAULT_TOLERANCES.atol, h_max: float = DEFAULT_TOLERANCES.h_max,
                 event_tol: float = DEFAULT_TOLERANCES.event_tol, kernel=None):
        K = self.kernel = kernel or default_kernel()
        s = self._s = K.Plant()
        s.rtol, s.atol, s.h_max, s.event_tol = float(rtol), float(atol), float(h_max), float(event_tol)
        self.p = p
        x = [float(v) for v in x0]
        if len(x) != _source.N_STATES:
            raise ValueError(f"x0 must have {_source.N_STATES} states, got {len(x)}")
        self.x = x
        t0 = float(t0)
        for i, v in enumerate((t0, min(h_max, 1e-4), t0, 0.0)):  # t, h, t and h of a failure
            s.set_scalar(i, v)
        s.init_modes()

    @property
    def plant(self):
        """The ``kernel.Plant`` holding the state (the FMU binds it to its values)."""
        return self._s

    # -- state --------------------------------------------------------------------------------
    @property
    def p(self) -> PlantParameters:
        return self._p

    @p.setter
    def p(self, p: PlantParameters) -> None:
        self._p = p
        self._s.set_parameters(p.packed())

    rtol = property(lambda self: self._s.rtol)
    atol = property(lambda self: self._s.atol)
    h_max = property(lambda self: self._s.h_max)
    event_tol = property(lambda self: self._s.event_tol)

    @property
    def t(self) -> float:
        return self._s.scalar(0)

    @t.setter
    def t(self, value: float) -> None:
        self._s.set_scalar(0, float(value))

    @property
    def h(self) -> float:
        return self._s.scalar(1)

    @h.setter
    def h(self, value: float) -> None:
        self._s.set_scalar(1, float(value))

    @property
    def x(self) -> list[float]:
        """The state, a fresh list (see ``model.py`` for the order)."""
        s = self._s
        return [s.state(i) for i in range(_source.N_STATES)]

    @x.setter
    def x(self, values) -> None:
        for i, v in enumerate(values):
            self._s.set_state(i, float(v))

    def state(self, i: int) -> float:
        """One state, x[i] (for loops that read a few states per step)."""
        return self._s.state(i)

    @property
    def modes(self) -> tuple[int, int, int, int]:
        s = self._s
        return (s.mode(0), s.mode(1), s.mode(2), s.mode(3))

    @modes.setter
    def modes(self, values) -> None:
        for j, m in enumerate(values):
            self._s.set_mode(j, int(m))

    n_steps = property(lambda self: self._s.counter(0), lambda self, v: self._s.set_counter(0, int(v)))
    n_rejected = property(lambda self: self._s.counter(1), lambda self, v: self._s.set_counter(1, int(v)))
    n_events = property(lambda self: self._s.counter(2), lambda self, v: self._s.set_counter(2, int(v)))

    def save(self) -> dict:
        return {"t": self.t, "x": self.x, "modes": list(self.modes), "h": self.h,
                "n_steps": self.n_steps, "n_rejected": self.n_rejected, "n_events": self.n_events}

    def load(self, s: dict) -> None:
        """Inverse of :meth:`save`; a state that is not one (missing or non-finite values, a
        wrong number of states, h <= 0) is refused with ValueError before anything is changed."""
        problem = _state_problem(s, _source.N_STATES, 4)
        if problem:
            raise ValueError(f"not a state of the plant integrator: {problem}")
        self.t = s["t"]
        self.x = s["x"]
        self.modes = s["modes"]
        self.h = s["h"]
        self.n_steps = s["n_steps"]
        self.n_rejected = s["n_rejected"]
        self.n_events = s["n_events"]

    def mode_problem(self) -> str | None:
        """Why the modes are not those of the state (an event function of a mode below
        -:data:`MODE_TOLERANCE`: a gear held in contact with its gap open, a motor held stuck with
        more torque on it than friction holds), or None.  Every state advance() ends in passes."""
        names = ("contact of gear 1", "contact of gear 2", "stick/slip of motor 1", "stick/slip of motor 2")
        bad = [f"{name} (mode {m}: {g!r})" for name, m, g in zip(names, self.modes, self.event_indicators())
                if not g >= -MODE_TOLERANCE]
        return ("the modes do not hold at the state: " + ", ".join(bad)) if bad else None

    def contact_torques(self) -> tuple[float, float]:
        """tau_1, tau_2 (N.m) at the current state."""
        return tuple(self._s.torques())

    # -- Model Exchange: the host integrates, with the kernel functions advance() uses ---------
    def derivatives(self, u: float, T_d: float) -> list[float]:
        """dx/dt at (t, x) in the current modes with u (V) and T_d (N.m): ``kernel.rhs``."""
        return self._s.derivatives(float(u), float(T_d))

    def event_indicators(self) -> list[float]:
        """The event functions of the current modes at (t, x): ``kernel.event_values`` (> 0 while
        the mode holds; the mode must switch where one reaches zero)."""
        return self._s.event_indicators()

    def switch(self, which: int) -> None:
        """Switch the mode of event function ``which`` at (t, x): ``kernel.switch_mode`` (it may
        set a motor speed to exactly 0); counted in ``n_events`` as advance() counts its own."""
        if which not in (0, 1, 2, 3):
            raise ValueError(f"event index {which!r} is not one of 0..3")
        self._s.switch(int(which))

    # -- integration --------------------------------------------------------------------------
    def advance(self, t_end: float, u: float, T_d: float) -> None:
        """Integrate from ``self.t`` to ``t_end`` with u (V) and T_d (N.m) held constant."""
        s = self._s
        t_start = s.scalar(0)
        status = s.advance_to(float(t_end), float(u), float(T_d))
        if status:
            raise self.error(status, t_start, float(t_end))

    def error(self, status: int, t_start: float, t_end: float) -> IntegrationError:
        """The IntegrationError of the kernel's status code ``status`` of an advance from t_start to
        t_end (s), as the state after it holds the time and the step size of the failure."""
        t_fail, h_fail = self._s.scalar(2), self._s.scalar(3)
        k = _source
        if status == k.ERR_TOO_MANY_STEPS:
            return IntegrationError(f"more than {MAX_STEPS_PER_CALL} steps between t = {t_start} and {t_end}")
        if status == k.ERR_NOT_FINITE:
            return IntegrationError(f"the plant state became non-finite at t = {t_fail} (step {h_fail})")
        if status == k.ERR_STEP_UNDERFLOW:
            return IntegrationError(f"step size underflow at t = {t_fail}: the plant is too stiff for rtol = {self.rtol}")
        if status == k.ERR_TOO_MANY_EVENTS:
            return IntegrationError(f"more than {MAX_EVENTS_PER_CALL} mode switches near t = {t_fail} (chattering)")
        if status == k.ERR_STATE_NOT_FINITE:
            return IntegrationError(f"the plant state is not finite at t = {self.t}: {self.x}")
        return IntegrationError(f"the plant kernel returned the unknown status {status} at t = {t_fail}")


@dataclass(frozen=True)
class PlantSetup:
    """Everything the plant FMU's parameters decide: the physics, the start state and the
    tolerances.  :meth:`from_variables` is the one reading of the FMU's parameter values by
    variable name, used by the FMU (``DualMotorPlant``) and by the in-process loop alike."""

    parameters: PlantParameters = field(default_factory=PlantParameters)
    start: StartState = StartState()
    tolerances: Tolerances = DEFAULT_TOLERANCES

    @staticmethod
    def variable_names() -> tuple[str, ...]:
        """The plant FMU's parameters, by variable name."""
        return PlantParameters.names() + tuple(f.name for f in fields(StartState)) + TOLERANCE_VARIABLES

    @classmethod
    def from_variables(cls, values: Mapping[str, Any]) -> "PlantSetup":
        """The setup from values by the plant FMU's variable names (any subset: the others keep
        the defaults).  An unknown name is a ValueError naming it and the known ones."""
        known = cls.variable_names()
        unknown = [name for name in values if name not in known]
        if unknown:
            raise ValueError(f"unknown DualMotorPlant parameter(s) {', '.join(map(repr, unknown))}; "
                             f"expected some of {', '.join(known)}")
        physical = set(PlantParameters.names())
        start = {f.name for f in fields(StartState)}
        return cls(PlantParameters(**{k: v for k, v in values.items() if k in physical}),
                   StartState(**{k: v for k, v in values.items() if k in start}),
                   Tolerances(**{k: float(v) for k, v in values.items() if k in TOLERANCE_VARIABLES}))

    def integrator(self, t0: float = 0.0, kernel=None) -> PlantIntegrator:
        """A :class:`PlantIntegrator` at the start state at time t0 (s)."""
        tol = self.tolerances
        return PlantIntegrator(self.parameters, self.start.state(self.parameters, t0), t0, rtol=tol.rtol,
                               atol=tol.atol, h_max=tol.h_max, event_tol=tol.event_tol, kernel=kernel)
