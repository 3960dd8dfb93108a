"""The scenarios of section 4 of the paper as pure functions of time (no FMI in here).

Reference ``theta_ref(t)`` (rad), one of:

* a step: ``theta_0`` before ``step_time``, ``theta_0 + step_amplitude`` from ``step_time`` on
  (Fig. 4: a unit step at t = 0); with ``step_rate`` > 0 the step is smoothed into a ramp of
  that slope (rad/s) to the same height;
* a sum of sines: ``theta_0 + sum_j A_j sin(omega_j t + phi_j)`` (Figs. 5-8:
  ``sin(2 pi t) + sin(0.5 pi t)``).

Disturbance ``T_d(t)`` (N.m): 0 before ``disturbance_time``, ``disturbance`` from then on
(5 N.m at 5 s with the step, 8 N.m at 5 s with the sines).

Step times are compared with a tolerance of :data:`TIME_TOL` (relative to 1 s, absolute below):
a master that accumulates its time in floating point (fmpy's SSP runner adds the step size
10 000 times to reach 10 s) arrives a few ulps before 5.0, and must still see the step at the
same communication point as a master that counts steps in integers.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Mapping

#: reference kinds (the FMU's ``reference`` parameter)
STEP = 0
SINES = 1
REFERENCE_KINDS = {STEP: "step", SINES: "sum of sines"}

#: an event at t_e has happened at time t when t >= t_e - TIME_TOL * max(1, |t_e|)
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
    if p.reference == STEP:
        if p.step_rate > 0.0:  # the smoothed (rate-limited) step: a ramp to the same height
            travel = p.step_rate * max(0.0, t - p.step_time)
            return p.theta_0 + math.copysign(min(abs(p.step_amplitude), travel), p.step_amplitude)
        return p.theta_0 + (p.step_amplitude if reached(t, p.step_time) else 0.0)
    value = p.theta_0
    for s in p.sines:
        value += s.amplitude * math.sin(s.omega * t + s.phase)
    return value


def disturbance(t: float, p: ScenarioParameters) -> float:
    """Load disturbance torque T_d(t) in N.m (positive opposes positive motion)."""
    return p.disturbance if reached(t, p.disturbance_time) else 0.0
