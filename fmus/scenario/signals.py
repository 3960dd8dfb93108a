"""The scenarios of section 4 of the paper as pure functions of time (no FMI in here).

Reference ``theta_ref(t)`` (rad): a step (Fig. 4; with ``step_rate`` > 0 a ramp of that slope to
the same height) or a sum of sines (Figs. 5-8: ``sin(2 pi t) + sin(0.5 pi t)``); disturbance
``T_d(t)`` (N.m): a step at ``disturbance_time``. Compiled ahead of time like the other models
(``signals.pxd``, ``docs/plant-kernel.md``); compiled, :meth:`Signals.fmu_step` is ``fmi2DoStep``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Mapping

try:  # True only in the module compiled from this file (signals.pxd)
    import cython
except ImportError:  # plain Python without Cython: the reference
    from types import SimpleNamespace

    cython = SimpleNamespace(compiled=False)

#: True in the compiled module; "python" or the build's record (dmservo/build/aot.py appends BACKEND)
COMPILED = bool(cython.compiled)
BACKEND = "aot" if COMPILED else "python"
_INF = float("inf")

#: reference kinds (the FMU's ``reference`` parameter)
STEP = 0
SINES = 1
REFERENCE_KINDS = {STEP: "step", SINES: "sum of sines"}

#: an event at t_e has happened at time t when t >= t_e - TIME_TOL * max(1, |t_e|)
#: (a master that adds up its time in floats, as fmpy's SSP runner does 10 000 times to reach 10 s,
#: arrives a few ulps before 5.0 and must see the step at the same point as one that counts steps)
TIME_TOL = 1e-9


def reached(t: float, t_event: float) -> bool:
    """True when time ``t`` (s) is at or after ``t_event`` (s), within :data:`TIME_TOL`."""
    return t >= t_event - TIME_TOL * max(1.0, abs(t_event))


#: the sum of sines has this many terms as FMU parameters (``sine_1_...``, ``sine_2_...``)
N_SINES = 2
_SINE_PARTS = ("amplitude", "omega", "phase")


@dataclass(frozen=True)
class Sine:
    """One term ``amplitude * sin(omega * t + phase)``: rad, rad/s, rad."""

    amplitude: float
    omega: float
    phase: float = 0.0


@dataclass(frozen=True)
class ScenarioParameters:
    """Defaults: the paper's tracking scenario (Figs. 5-8) with its 8 N.m disturbance at 5 s."""

    reference: int = SINES
    theta_0: float = 0.0  # rad, offset of the reference
    step_amplitude: float = 1.0  # rad
    step_time: float = 0.0  # s
    step_rate: float = 0.0  # rad/s, 0: an ideal step; > 0: the step as a ramp of this slope
    sines: tuple[Sine, ...] = field(
        default_factory=lambda: (Sine(1.0, 2.0 * math.pi), Sine(1.0, 0.5 * math.pi))
    )
    disturbance: float = 8.0  # N.m
    disturbance_time: float = 5.0  # s

    @classmethod
    def variable_names(cls) -> tuple[str, ...]:
        """ServoScenario's parameters, by FMU variable name: the fields, with ``sines`` as the
        variables ``sine_<j>_amplitude``, ``sine_<j>_omega``, ``sine_<j>_phase`` (j = 1, 2)."""
        out: list[str] = []
        for f in fields(cls):
            if f.name == "sines":
                out += [f"sine_{j}_{part}" for j in range(1, N_SINES + 1) for part in _SINE_PARTS]
            else:
                out.append(f.name)
        return tuple(out)

    @classmethod
    def from_variables(cls, values: Mapping[str, Any]) -> "ScenarioParameters":
        """The parameters from values by ServoScenario's variable names (any subset: the others
        keep the defaults).  The one reading of those names: the FMU and the in-process loop
        both call it.  An unknown name is a ValueError naming it and the known ones."""
        known = cls.variable_names()
        unknown = [name for name in values if name not in known]
        if unknown:
            raise ValueError(f"unknown ServoScenario parameter(s) {', '.join(map(repr, unknown))}; "
                             f"expected some of {', '.join(known)}")
        p = cls()
        plain = {name: v for name, v in values.items() if not name.startswith("sine_")}
        sines = tuple(
            Sine(*(values.get(f"sine_{j}_{part}", getattr(s, part)) for part in _SINE_PARTS))
            for j, s in enumerate(p.sines, 1))
        return replace(p, **plain, sines=sines)

    def problems(self) -> list[str]:
        """Every inconsistency, as messages naming the parameter (empty when fine)."""
        out = []
        if not (self.step_rate >= 0.0):
            out.append(f"step_rate = {self.step_rate!r}: expected >= 0 rad/s (0: an ideal step)")
        if self.reference not in REFERENCE_KINDS:
            kinds = ", ".join(f"{k} ({v})" for k, v in REFERENCE_KINDS.items())
            out.append(f"reference = {self.reference!r}: expected one of {kinds}")
        return out


def reference(t: float, p: ScenarioParameters) -> float:
    """Reference angle theta_ref(t) in rad."""
    return Signals(p).reference(t)


def disturbance(t: float, p: ScenarioParameters) -> float:
    """Load disturbance torque T_d(t) in N.m (positive opposes positive motion)."""
    return Signals(p).disturbance(t)


#: Signals.fmu_step's codes
OK, ERR_OUTPUT_NOT_FINITE = 0, 1


def floats(n):
    """``n`` zeros: a C array (owned by the caller) in the compiled module, a list as Python."""
    if cython.compiled:
        return _new_doubles(n)
    return [0.0] * n


class Signals:
    """theta_ref(t) and T_d(t) of a :class:`ScenarioParameters`, held as scalars; bound to the
    scenario FMU's values (:meth:`bind`), :meth:`fmu_step` is its ``fmi2DoStep``."""

    def __init__(self, p):
        self.n_sines = 0
        self.amplitude = floats(0)
        self.omega = floats(0)
        self.phase = floats(0)
        if not cython.compiled:
            self.V = None
        self.vr_theta_ref = -1
        self.vr_T_d = -1
        self.set_parameters(p)

    def __dealloc__(self):  # the compiled Signals only
        _free(self.amplitude)
        _free(self.omega)
        _free(self.phase)

    def set_parameters(self, p):
        """Take the values of ``p`` (a :class:`ScenarioParameters`) for the next times asked."""
        self.kind = int(p.reference)
        self.theta_0 = p.theta_0
        self.step_amplitude = p.step_amplitude
        self.step_time = p.step_time
        self.step_rate = p.step_rate
        self.level = p.disturbance
        self.disturbance_time = p.disturbance_time
        n = len(p.sines)
        if n != self.n_sines:
            amplitude, omega, phase = floats(n), floats(n), floats(n)
            if cython.compiled:
                _free(self.amplitude)
                _free(self.omega)
                _free(self.phase)
            self.amplitude, self.omega, self.phase = amplitude, omega, phase
            self.n_sines = n
        for j in range(n):
            s = p.sines[j]
            self.amplitude[j] = s.amplitude
            self.omega[j] = s.omega
            self.phase[j] = s.phase

    def reference(self, t):
        """Reference angle theta_ref(t) in rad."""
        if self.kind == STEP:
            if self.step_rate > 0.0:  # the smoothed (rate-limited) step: a ramp to the same height
                travel = self.step_rate * max(0.0, t - self.step_time)
                return self.theta_0 + math.copysign(min(abs(self.step_amplitude), travel), self.step_amplitude)
            return self.theta_0 + (self.step_amplitude if reached(t, self.step_time) else 0.0)
        value = self.theta_0
        for j in range(self.n_sines):
            value += self.amplitude[j] * math.sin(self.omega[j] * t + self.phase[j])
        return value

    def disturbance(self, t):
        """Load disturbance torque T_d(t) in N.m (positive opposes positive motion)."""
        return self.level if reached(t, self.disturbance_time) else 0.0

    def bind(self, values, outputs):
        """Publish into an FMU's values (``fmus.common.values.Values``): theta_ref and T_d at the
        value references ``outputs``."""
        if len(outputs) != 2:
            raise ValueError(f"Signals.bind: expected 2 outputs, got {len(outputs)}")
        for vr in outputs:
            values.real_value(vr)  # IndexError unless it holds a Real
        self.vr_theta_ref = outputs[0]
        self.vr_T_d = outputs[1]
        if cython.compiled:
            fast = cython.cast(cython.pointer(dmservo_fast),
                               PyCapsule_GetPointer(values.capsule, DMSERVO_FAST_CAPSULE))
            if fast.version != DMSERVO_FAST_VERSION:
                raise ValueError(f"Signals.bind: the values are of version {fast.version}, these signals step on "
                                 f"version {DMSERVO_FAST_VERSION}")
            self.V = fast.real
            fast.model = cython.cast(cython.p_void, self)
            fast.do_step = _signals_step
        else:
            self.V = values.real
        values.model = self

    def publish(self, t):
        """theta_ref(t), T_d(t) into the bound values: 0, or ERR_OUTPUT_NOT_FINITE (written)."""
        r = self.reference(t)
        d = self.disturbance(t)
        self.V[self.vr_theta_ref] = r
        self.V[self.vr_T_d] = d
        if not (math.isfinite(r) and math.isfinite(d)):
            return ERR_OUTPUT_NOT_FINITE
        return OK

    def fmu_step(self, t, h):
        """The FMU's step from t by h (s): the outputs at t + h."""
        return self.publish(t + h)


def _signals_step(model, t, h):
    # the wrapper's fmi2DoStep (compiled only): what SpecSlave.do_step refuses goes to Python
    if not (0.0 < h < _INF and -_INF < t < _INF):
        return DMSERVO_DECLINED
    return cython.cast(Signals, model).fmu_step(t, h)
