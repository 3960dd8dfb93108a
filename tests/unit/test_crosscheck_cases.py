"""The FMI cross-check cases (``dmservo/build/crosscheck.py``) run what their descriptions say.

In-process, from the pure modules (no FMU is built): the plant's case opens the backlash of the
default plant, the controller's case is fed the paper's reference, and the scenario's case (the
FMU's defaults) is the paper's tracking scenario as the systems set it.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from dmservo.build.crosscheck import CASES
from dmservo.studies.metrics import contact_metrics
from fmus.scenario.signals import ScenarioParameters, reference
from ssp.catalogue import SCENARIOS

from_variables = ScenarioParameters.from_variables


def test_the_plant_case_opens_the_backlash_of_the_default_plant():
    from fmus.plant.integrator import PlantIntegrator
    from fmus.plant.model import W1, W2, PlantParameters, contact_torques, preloaded_state

    case = CASES["DualMotorPlant"]
    inputs = case.inputs(case)
    p = PlantParameters()
    assert f"w = {p.w:g} N.m" in case.description
    plant = PlantIntegrator(p, preloaded_state(0.0, p), case.start_time)
    sub = 10  # samples per communication step: a gear can leave and re-engage within one
    h = case.step_size / sub
    rows = []
    for k, row in enumerate(inputs[:-1]):
        for j in range(sub):
            t = case.start_time + (k * sub + j) * h
            rows.append((t, *contact_torques(t, plant.x, p, plant.modes), plant.x[W1], plant.x[W2]))
            plant.advance(t + h, float(row["u"]), float(row["T_d"]))
    t, tau_1, tau_2, omega_1, omega_2 = np.array(rows).T
    m = contact_metrics(t, tau_1, tau_2, omega_1, omega_2)
    for gear in (1, 2):
        # leaves its flank and re-engages (2 changes a time), and once at least on the other flank
        assert m[f"contact_changes_{gear}"] >= 4 and m[f"flank_crossings_{gear}"] >= 1, m
    # "exceeds the bias many times over"
    assert max(np.abs(tau_1).max(), np.abs(tau_2).max()) > 10 * p.w


def test_the_controller_case_is_fed_the_papers_reference():
    case = CASES["AcacController"]
    inputs = case.inputs(case)
    t = inputs["time"]
    paper = np.sin(2 * math.pi * t) + np.sin(0.5 * math.pi * t)  # Figs. 5-8
    np.testing.assert_allclose(inputs["theta_ref"], paper, rtol=0, atol=1e-14)
    lagged = 0.95 * (np.sin(2 * math.pi * (t - 0.03)) + np.sin(0.5 * math.pi * (t - 0.03)))
    np.testing.assert_allclose(inputs["theta_m"], lagged, rtol=0, atol=1e-14)


def test_the_scenario_fmus_defaults_are_the_sine_scenario_of_the_systems():
    from fmus.scenario.ServoScenario import SCENARIO_VARIABLES

    starts = {v.name: v.start for v in SCENARIO_VARIABLES if v.causality == "parameter"}
    assert from_variables(starts) == from_variables(SCENARIOS["sine"]) == ScenarioParameters()
    sine = from_variables(SCENARIOS["sine"])
    assert (sine.disturbance, sine.disturbance_time) == (8.0, 5.0)  # "an 8 N.m load step at 5 s"
    assert "8 N.m load step at 5 s" in CASES["ServoScenario"].description
    assert reference(0.25, sine) == pytest.approx(math.sin(0.5 * math.pi) + math.sin(0.125 * math.pi), abs=1e-15)


def test_unknown_scenario_variables_are_named():
    with pytest.raises(ValueError, match=r"unknown ServoScenario parameter\(s\) 'sine_3_omega', 'thet_0'; expected some of"):
        from_variables({"sine_3_omega": 1.0, "thet_0": 0.0, "theta_0": 0.1})


def test_the_model_exchange_inputs_hold_each_value_over_its_step():
    """What an interpolating Model Exchange importer (fmusim) reads between the rows of the plant's
    held table: exactly the value given at the step's start, at any time inside the step."""
    from dmservo.build.crosscheck import held

    case = CASES["DualMotorPlant"]
    inputs = case.inputs(case)
    table = held(inputs)
    assert len(table) == 2 * len(inputs) - 1 and np.all(np.diff(table["time"]) >= 0)
    t = inputs["time"]
    inside = t[:-1] + np.array([0.0, 0.25, 0.5, 0.999])[:, None] * np.diff(t)
    for name in ("u", "T_d"):
        for when in inside:
            # np.interp at a time given twice takes the later row: the value from there on
            np.testing.assert_array_equal(np.interp(when, table["time"], table[name]), inputs[name][:-1])
    # and the one-row table an importer would ramp between two steps' values
    mid = t[:-1] + 0.5 * np.diff(t)
    assert np.abs(np.interp(mid, inputs["time"], inputs["u"]) - inputs["u"][:-1]).max() > 1.0
