"""The catalogue's closed loops run in-process from the pure modules, without FMI: the one loop.

The sampled semantics of the co-simulation master (scenario, then controller, then plant, on an
integer-counted grid of base step h): at each grid point t_n = n*h the scenario gives
theta_ref(t_n) and T_d(t_n); at sample instants (n a multiple of Ts/h) the controller computes
u(k) from theta_ref(t_n) and theta_m(t_n) and holds it; the plant integrates [t_n, t_n + h] with
T_d(t_n) and, by the coupling,

* ``"gauss-seidel"`` (the master's default): the controller's output at t_n, so the loop has no
  delay beyond the zero-order hold;
* ``"jacobi"`` (fmpy's simulate_ssp, libcosim, Ecos): the controller's output at the previous
  communication point t_(n-1) (0 at the start, the FMU's start value): one base step of delay.

The components are set up from the catalogue system's parameter values and the overrides, all by
FMU variable name, through the same functions the FMUs use (``ScenarioParameters.from_variables``,
``AcacParameters.from_variables``, ``PlantSetup.from_variables``), so a value cannot be read here
differently from the FMU.  The models run compiled ahead of time, the modules the FMUs ship
(``fmus.common.compiled``), or, with ``pure=True``, as their pure-Python sources (the
reference).  Used to show that the FMU layer adds nothing (``dmservo paper``) and by the studies
with many quick runs (``dmservo.studies.ts_study``).
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Union

import numpy as np

from fmus.common.compiled import load
from fmus.controller.law import AcacParameters
from fmus.plant.integrator import IntegrationError, PlantSetup
from fmus.plant.model import THM, W1, W2
from fmus.scenario.signals import ScenarioParameters
from ssp.catalogue import System
from ssp.catalogue import system as catalogue_system

COUPLINGS = ("gauss-seidel", "jacobi")

Values = Mapping[str, Any]


class Trajectories(dict):
    """The signals of one run by name (1-d arrays on the grid t_n), with the run's ``system``
    (:class:`System`), its component ``parameters`` (element -> values by FMU variable name:
    the system's with the overrides), ``diverged`` (the run was stopped, see :func:`run`) and
    ``estimator``: the controller's RLS counters at the end (``updates``, ``unexcited``: updates
    in which the excitation guard held the forgetting off, ``trace_limits``: in which the
    constant-trace bound scaled P, ``resets``)."""

    def __init__(self, arrays, system: System, parameters: dict[str, dict[str, Any]], diverged: bool,
                 estimator: dict[str, int] | None = None):
        super().__init__(arrays)
        self.system = system
        self.parameters = parameters
        self.diverged = diverged
        self.estimator = dict(estimator or {})


def _grid(Ts: float, base_step: float, stop_time: float) -> tuple[int, int]:
    """(base steps per sample, base steps in the run); a clear error where they are not whole."""
    if not (base_step > 0.0 and math.isfinite(base_step)):
        raise ValueError(f"base_step = {base_step!r} s: expected a finite step > 0")
    ratio = Ts / base_step
    per_sample = int(round(ratio))
    if per_sample < 1 or abs(ratio - per_sample) > 1e-9 * ratio:
        raise ValueError(f"base_step = {base_step!r} s must divide the sample period Ts = {Ts!r} s")
    n_steps = int(round(stop_time / base_step))
    if n_steps < 1 or abs(n_steps * base_step - stop_time) > 1e-9 * max(1.0, stop_time):
        raise ValueError(f"stop_time = {stop_time!r} s is not a whole number of base steps {base_step!r} s")
    return per_sample, n_steps


def run(system: Union[str, System], *, scenario: Values | None = None, controller: Values | None = None,
        plant: Values | None = None, stop_time: float | None = None, base_step: float | None = None,
        coupling: str = "gauss-seidel", divergence: float | None = None, pure: bool = False) -> Trajectories:
    """Run a catalogue system (its name or the :class:`System`) with overrides per component by
    FMU variable name (``scenario={"disturbance": 3.0}``, ``controller={"u_max": 40.0}``,
    ``plant={"w": 4.0, "rtol": 1e-10}``).

    ``stop_time`` defaults to the system's (s); ``base_step`` to the system's number of base
    steps per sample period (Ts/10), at the controller's Ts.  ``coupling``: see the module.
    ``divergence`` (rad): when given, a run whose |theta_m| exceeds it, becomes non-finite or
    cannot be integrated is stopped there and returned with ``diverged`` set and its signals up
    to that point; without it an :class:`IntegrationError` propagates.  ``pure``: run the models'
    pure-Python sources instead of their compiled modules (the same numbers, slower).

    Returns :class:`Trajectories` with ``time`` (s), ``theta_ref``, ``theta_m``, ``e`` =
    theta_m - theta_ref (rad), the controller's ``u`` (V), ``e_sampled`` (rad) and ``saturated``
    as it holds them, ``T_d`` (N.m), the gear contact torques ``tau_1``, ``tau_2`` (N.m) and the
    motor speeds ``omega_1``, ``omega_2`` (rad/s), at the grid points t_n (u is the command held
    on [t_n, t_n + h)).
    """
    s = system if isinstance(system, System) else catalogue_system(system)
    if coupling not in COUPLINGS:
        raise ValueError(f"coupling = {coupling!r}: expected one of {', '.join(COUPLINGS)}")
    values = {element: {**s.parameters.get(element, {}), **(over or {})}
              for element, over in (("scenario", scenario), ("controller", controller), ("plant", plant))}
    sp = ScenarioParameters.from_variables(values["scenario"])
    cp = AcacParameters.from_variables(values["controller"])
    setup = PlantSetup.from_variables(values["plant"])
    problems = sp.problems() + cp.problems() + setup.parameters.problems()
    if problems:
        raise ValueError(f"{s.name}: " + "; ".join(problems))

    stop = s.stop_time if stop_time is None else float(stop_time)
    h = s.base_step * (cp.Ts / s.Ts) if base_step is None else float(base_step)
    per_sample, n_steps = _grid(cp.Ts, h, stop)
    jacobi = coupling == "jacobi"
    limit = math.inf if divergence is None else float(divergence)

    plant_int = setup.integrator(0.0, kernel=load("fmus.plant.kernel", pure).module)
    law = load("fmus.controller.law", pure).module.AcacLaw(cp)
    signals = load("fmus.scenario.signals", pure).module.Signals(sp)
    reference, disturbance, state = signals.reference, signals.disturbance, plant_int.state
    n_points = n_steps + 1
    time = np.arange(n_points) * h
    out = np.empty((n_points, 10))  # theta_ref, theta_m, u, e_sampled, T_d, tau_1, tau_2, omega_1, omega_2, sat
    u = e = 0.0
    saturated = False
    diverged = False
    n = 0
    for n in range(n_points):
        t = n * h
        r = reference(t)
        td = disturbance(t)
        y = state(THM)
        u_held = u  # the controller's output at the previous communication point
        if n % per_sample == 0:
            u = law.sample(r, y)
            e = y - r
            saturated = law.saturated
        tau_1, tau_2 = plant_int.contact_torques()
        out[n] = (r, y, u, e, td, tau_1, tau_2, state(W1), state(W2), saturated)
        if not abs(y) <= limit:  # also a non-finite y
            diverged = True
            break
        if n < n_steps:
            try:
                plant_int.advance((n + 1) * h, u_held if jacobi else u, td)
            except IntegrationError:
                if divergence is None:
                    raise
                diverged = True
                break
    m = n + 1
    cols = out[:m]
    arrays = {"time": time[:m], "theta_ref": cols[:, 0], "theta_m": cols[:, 1], "e": cols[:, 1] - cols[:, 0],
              "e_sampled": cols[:, 3], "u": cols[:, 2], "saturated": cols[:, 9] != 0.0, "T_d": cols[:, 4],
              "tau_1": cols[:, 5], "tau_2": cols[:, 6], "omega_1": cols[:, 7], "omega_2": cols[:, 8]}
    rls = law.rls
    estimator = {"updates": rls.n_updates, "unexcited": rls.n_unexcited, "trace_limits": rls.n_trace_limits,
                 "resets": rls.n_resets}
    return Trajectories(arrays, s, values, diverged, estimator)
