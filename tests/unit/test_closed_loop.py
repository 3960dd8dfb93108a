"""The one in-process loop (dmservo.studies.closed_loop): the catalogue's systems with overrides by FMU
variable name, the two couplings, the divergence stop, and the FMUs' own reading of the values."""
from __future__ import annotations

import math

import numpy as np
import pytest

from dmservo.studies import closed_loop
from fmus.controller.law import AcacParameters
from fmus.plant import reference
from fmus.plant.integrator import DEFAULT_TOLERANCES, PlantSetup
from fmus.plant.model import PlantParameters, StartState, preloaded_state
from fmus.scenario.signals import ScenarioParameters, Sine
from ssp import catalogue

#: rad in theta_m: the loop's plant (rtol 1e-8) against the solve_ivp reference (rtol 1e-10) on
#: the same held commands over 1 s (measured 1e-9 to 5e-9)
LOOP_VS_REFERENCE = 1e-7


def test_the_loop_runs_a_catalogue_system_by_name_or_as_a_system():
    s = catalogue.system("sine_facac")
    a, b = closed_loop.run("sine_facac", stop_time=0.5), closed_loop.run(s, stop_time=0.5)
    assert a.system is s and not a.diverged
    assert np.array_equal(a["theta_m"], b["theta_m"])
    assert a["time"][-1] == pytest.approx(0.5) and len(a["time"]) == 501  # the system's base step, 1 ms


def test_overrides_are_fmu_variable_values():
    r = closed_loop.run("sine_facac", stop_time=6.0, scenario={"sine_1_amplitude": 0.5, "disturbance": 3.0})
    t = r["time"]
    assert np.allclose(r["theta_ref"], 0.5 * np.sin(2 * np.pi * t) + np.sin(0.5 * np.pi * t), rtol=0, atol=1e-12)
    assert np.all(r["T_d"][t < 5.0 - 1e-9] == 0.0) and np.all(r["T_d"][t >= 5.0] == 3.0)
    assert r.parameters["scenario"]["disturbance"] == 3.0 and r.parameters["controller"]["feedforward"] is True
    # the saturation limit by its FMU name; the command never leaves it
    u = closed_loop.run("step_acac", stop_time=1.0, controller={"u_max": 20.0})["u"]
    assert np.abs(u).max() == 20.0


@pytest.mark.parametrize("element, name", [("scenario", "sines"), ("controller", "T_s"), ("plant", "rtoll")])
def test_an_unknown_override_is_refused_by_name(element, name):
    with pytest.raises(ValueError, match=f"unknown .* parameter.*'{name}'"):
        closed_loop.run("step_acac", stop_time=0.1, **{element: {name: 1.0}})


def test_bad_systems_couplings_and_grids_are_refused():
    with pytest.raises(ValueError, match="unknown system 'sine_pid'"):
        closed_loop.run("sine_pid")
    with pytest.raises(ValueError, match="coupling = 'parallel'"):
        closed_loop.run("sine_acac", coupling="parallel")
    with pytest.raises(ValueError, match="must divide the sample period"):
        closed_loop.run("sine_acac", base_step=0.003)
    with pytest.raises(ValueError, match="whole number of base steps"):
        closed_loop.run("sine_acac", stop_time=0.0105)
    with pytest.raises(ValueError, match="F_s = 0.5 must be >= F_c"):
        closed_loop.run("sine_acac", plant={"F_s": 0.5})


@pytest.mark.parametrize("coupling, delay", [("gauss-seidel", 0), ("jacobi", 1)])
def test_the_plant_integrates_with_the_command_of_its_coupling(coupling, delay):
    """Replayed open loop into the independent reference simulator, the plant's trajectory is the
    one of the controller's commands as recorded (Gauss-Seidel) or one base step late (Jacobi)."""
    h, T = 0.01, 1.0  # one plant step per sample: the Jacobi delay is a whole sample
    r = closed_loop.run("sine_facac", stop_time=T, base_step=h, coupling=coupling)
    p = PlantParameters()
    u = np.concatenate([np.zeros(delay), r["u"]])[: len(r["u"]) - 1]
    x_ref = reference.simulate(p, preloaded_state(0.0, p), r["time"], u, r["T_d"][:-1])
    err = np.abs(r["theta_m"] - x_ref[:, 4]).max()
    wrong = np.concatenate([np.zeros(1 - delay), r["u"]])[: len(r["u"]) - 1]
    err_wrong = np.abs(r["theta_m"] - reference.simulate(p, preloaded_state(0.0, p), r["time"], wrong,
                                                         r["T_d"][:-1])[:, 4]).max()
    print(f"{coupling}: max |theta_m - reference| = {err:.1e} rad; with the other coupling's commands {err_wrong:.1e}")
    assert err < LOOP_VS_REFERENCE < err_wrong


def test_a_run_that_leaves_the_bound_is_stopped_and_marked():
    r = closed_loop.run("step_acac", divergence=0.5)
    y = r["theta_m"]
    assert r.diverged and abs(y[-1]) > 0.5 and np.all(np.abs(y[:-1]) <= 0.5)
    assert all(len(v) == len(y) for v in r.values()) and r["time"][-1] < 1.0
    assert not closed_loop.run("step_acac", stop_time=1.0, divergence=100.0).diverged


def test_a_plant_that_cannot_be_integrated_stops_a_run_with_a_divergence_bound(monkeypatch):
    from fmus.plant import integrator

    advance = integrator.PlantIntegrator.advance

    def failing(self, t_end, u, T_d):  # as the kernel reports chattering from 0.05 s on
        if t_end > 0.05:
            raise integrator.IntegrationError("more than 10000 mode switches near t = 0.05 (chattering)")
        advance(self, t_end, u, T_d)

    monkeypatch.setattr(integrator.PlantIntegrator, "advance", failing)
    with pytest.raises(integrator.IntegrationError, match="chattering"):
        closed_loop.run("step_acac", stop_time=0.1)
    r = closed_loop.run("step_acac", stop_time=0.1, divergence=100.0)
    assert r.diverged and r["time"][-1] == pytest.approx(0.05)


def test_the_fmus_start_values_are_the_pure_defaults():
    """One set of defaults: each FMU's parameter start values, read by the function the loop
    uses, are the pure modules' defaults (the plant's start state and tolerances included)."""
    pytest.importorskip("pythonfmu")
    from fmus.controller.AcacController import VARIABLES as CONTROLLER
    from fmus.plant.DualMotorPlant import PLANT_VARIABLES
    from fmus.scenario.ServoScenario import SCENARIO_VARIABLES

    def starts(variables):
        return {v.name: v.start for v in variables if v.causality == "parameter"}

    assert ScenarioParameters.from_variables(starts(SCENARIO_VARIABLES)) == ScenarioParameters()
    assert AcacParameters.from_variables(starts(CONTROLLER)) == AcacParameters()
    plant = PlantSetup.from_variables(starts(PLANT_VARIABLES))
    assert plant == PlantSetup() and plant.tolerances == DEFAULT_TOLERANCES and plant.start == StartState()
    assert (DEFAULT_TOLERANCES.rtol, DEFAULT_TOLERANCES.atol) == (1e-8, 1e-10)


def test_the_scenario_reads_the_sines_by_their_fmu_names():
    p = ScenarioParameters.from_variables({"sine_2_omega": 3.0, "sine_1_phase": 0.5, "reference": 0})
    assert p.sines == (Sine(1.0, 2.0 * math.pi, 0.5), Sine(1.0, 3.0)) and p.reference == 0


