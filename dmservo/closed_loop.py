"""The paper's closed loops run in-process from the pure modules, without FMI.

The same sampled semantics as the co-simulation master's default algorithm (Gauss-Seidel,
scenario, then controller, then plant, on an integer-counted grid of base step h): at each
grid point t_n = n*h the scenario gives theta_ref(t_n) and T_d(t_n); at sample instants
(n a multiple of Ts/h) the controller computes u(k) from theta_ref(t_n) and theta_m(t_n); the
plant integrates [t_n, t_n + h] with the held u and T_d(t_n).  Used to show that the FMU
layer adds nothing (``dmservo paper``) and for the studies that need many quick runs.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import numpy as np

from dmservo_controller.law import AcacLaw, AcacParameters
from dmservo_plant.integrator import PlantIntegrator
from dmservo_plant.model import REGIMES, THM, W1, W2, PlantParameters, contact_torques, preloaded_state
from dmservo_scenario.signals import SINES, STEP, ScenarioParameters, disturbance, reference

#: the paper's four systems (section 4): reference, disturbance and controller variant
SYSTEMS: dict[str, dict[str, Any]] = {
    "step_acac": {"scenario": {"reference": STEP, "disturbance": 5.0}, "controller": {"feedforward": False}},
    "step_facac": {"scenario": {"reference": STEP, "disturbance": 5.0}, "controller": {"feedforward": True}},
    "sine_acac": {"scenario": {"reference": SINES, "disturbance": 8.0}, "controller": {"feedforward": False}},
    "sine_facac": {"scenario": {"reference": SINES, "disturbance": 8.0}, "controller": {"feedforward": True}},
}
# the same four in the preloaded regime (ssp/generate.py: the plant parameter set PRELOADED)
SYSTEMS.update({f"{name}_preloaded": {**spec, "plant": dict(REGIMES["preloaded"])} for name, spec in list(SYSTEMS.items())})

_PLANT_SETTINGS = ("rtol", "atol", "h_max", "theta_m_0", "preload_at_start")
_PLANT_DEFAULT_SETTINGS = {"rtol": 1e-8, "atol": 1e-10, "h_max": 0.01, "theta_m_0": 0.0, "preload_at_start": True}


def _split(values: Mapping[str, Any], cls, extra=()) -> tuple[dict, dict]:
    names = {f.name for f in dataclasses.fields(cls)}
    known, rest = {}, {}
    for k, v in values.items():
        (known if k in names else rest)[k] = v
    unknown = sorted(set(rest) - set(extra))
    if unknown:
        raise ValueError(f"unknown {cls.__name__} parameter(s) {unknown}")
    return known, rest


def run(system: str, *, plant: Mapping[str, Any] | None = None, controller: Mapping[str, Any] | None = None,
        scenario: Mapping[str, Any] | None = None, stop_time: float = 10.0, base_step: float | None = None
        ) -> dict[str, np.ndarray]:
    """Run one of :data:`SYSTEMS` with parameter overrides per component; returns arrays
    ``time`` (s), ``theta_ref``, ``theta_m``, ``e`` (rad), ``u`` (V), ``T_d`` (N.m), the gear
    contact torques ``tau_1``, ``tau_2`` (N.m) and the motor speeds ``omega_1``, ``omega_2``
    (rad/s) at the grid points t_n (u is the command held on [t_n, t_n + h))."""
    if system not in SYSTEMS:
        raise ValueError(f"unknown system {system!r}; expected one of {', '.join(SYSTEMS)}")
    spec = SYSTEMS[system]
    s_values = {**spec["scenario"], **(scenario or {})}
    sp = ScenarioParameters(**s_values)
    c_values, _ = _split({**spec["controller"], **(controller or {})}, AcacParameters)
    cp = AcacParameters(**c_values)
    cp.check()
    p_values, settings = _split({**spec.get("plant", {}), **(plant or {})}, PlantParameters, _PLANT_SETTINGS)
    pp = PlantParameters(**p_values)
    problems = pp.problems()
    if problems:
        raise ValueError("; ".join(problems))
    st = {**_PLANT_DEFAULT_SETTINGS, **settings}

    h = cp.Ts / 10.0 if base_step is None else float(base_step)
    ratio = cp.Ts / h
    per_sample = int(round(ratio))
    if per_sample < 1 or abs(ratio - per_sample) > 1e-9 * ratio:
        raise ValueError(f"base_step = {h!r} s must divide the sample period Ts = {cp.Ts!r} s")
    n_steps = int(round(stop_time / h))
    if n_steps < 1 or abs(n_steps * h - stop_time) > 1e-9 * max(1.0, stop_time):
        raise ValueError(f"stop_time = {stop_time!r} s is not a whole number of base steps {h!r} s")

    x0 = (preloaded_state(st["theta_m_0"], pp) if st["preload_at_start"]
          else [st["theta_m_0"], 0.0, st["theta_m_0"], 0.0, st["theta_m_0"], 0.0, 0.0, 0.0])
    plant_int = PlantIntegrator(pp, x0, 0.0, rtol=st["rtol"], atol=st["atol"], h_max=st["h_max"])
    law = AcacLaw(cp)

    time = np.arange(n_steps + 1) * h
    theta_ref = np.empty(n_steps + 1)
    theta_m = np.empty(n_steps + 1)
    u_out = np.empty(n_steps + 1)
    e_out = np.empty(n_steps + 1)
    td_out = np.empty(n_steps + 1)
    gears = np.empty((n_steps + 1, 4))  # tau_1, tau_2 (N.m), omega_1, omega_2 (rad/s)
    u = 0.0
    e = 0.0
    for n in range(n_steps + 1):
        t = n * h
        r = reference(t, sp)
        td = disturbance(t, sp)
        y = plant_int.x[THM]
        if n % per_sample == 0:
            u = law.sample(r, y)
            e = y - r
        theta_ref[n], theta_m[n], u_out[n], e_out[n], td_out[n] = r, y, u, e, td
        x = plant_int.x
        gears[n, :2] = contact_torques(t, x, pp, plant_int.modes)
        gears[n, 2], gears[n, 3] = x[W1], x[W2]
        if n < n_steps:
            plant_int.advance((n + 1) * h, u, td)
    return {"time": time, "theta_ref": theta_ref, "theta_m": theta_m, "e": theta_m - theta_ref,
            "e_sampled": e_out, "u": u_out, "T_d": td_out,
            "tau_1": gears[:, 0], "tau_2": gears[:, 1], "omega_1": gears[:, 2], "omega_2": gears[:, 3]}
