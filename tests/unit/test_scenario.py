"""The scenario: pure signals (fast) and ServoScenario.fmu (integration, run with fmpy)."""
from __future__ import annotations

import math
import zipfile
from xml.etree import ElementTree as ET

import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2Error
from fmpy.validation import validate_fmu

from dmservo_scenario.signals import SINES, STEP, ScenarioParameters, Sine, disturbance, reached, reference
from fmu_harness import HAVE_NATIVE_WRAPPER, LoggedSlave, unpack


# -- signals ------------------------------------------------------------------------------------------
def test_default_is_the_papers_tracking_scenario():
    p = ScenarioParameters()
    for t in (0.0, 0.1, 0.37, 2.5, 7.9):
        assert reference(t, p) == pytest.approx(math.sin(2 * math.pi * t) + math.sin(0.5 * math.pi * t), abs=1e-15)
    assert disturbance(4.999, p) == 0.0 and disturbance(5.0, p) == 8.0 and disturbance(9.0, p) == 8.0


def test_step_scenario():
    p = ScenarioParameters(reference=STEP, step_amplitude=1.0, step_time=0.0, disturbance=5.0)
    assert [reference(t, p) for t in (0.0, 1.0, 10.0)] == [1.0, 1.0, 1.0]
    p = ScenarioParameters(reference=STEP, theta_0=0.5, step_amplitude=2.0, step_time=1.0)
    assert [reference(t, p) for t in (0.999, 1.0, 3.0)] == [0.5, 2.5, 2.5]
    assert disturbance(5.0, ScenarioParameters(disturbance=5.0)) == 5.0


def test_a_smoothed_step_is_a_ramp_to_the_same_height():
    p = ScenarioParameters(reference=STEP, theta_0=0.5, step_amplitude=-2.0, step_time=1.0, step_rate=4.0)
    assert [reference(t, p) for t in (0.5, 1.0, 1.25, 1.5, 3.0)] == pytest.approx([0.5, 0.5, -0.5, -1.5, -1.5])
    assert ScenarioParameters(step_rate=-1.0).problems() and not ScenarioParameters(step_rate=0.0).problems()


def test_an_accumulated_float_time_reaches_the_step_at_the_same_communication_point():
    t = 0.0
    for _ in range(5000):
        t += 0.001  # what fmpy's SSP runner does
    assert t != 5.0 and reached(t, 5.0)
    assert not reached(5.0 - 1e-6, 5.0)


def test_sum_of_sines_and_problems():
    p = ScenarioParameters(reference=SINES, theta_0=1.0, sines=(Sine(2.0, 1.0, math.pi / 2),))
    assert reference(0.0, p) == pytest.approx(3.0)
    assert ScenarioParameters(reference=7).problems() == ["reference = 7: expected one of 0 (step), 1 (sum of sines)"]


# -- the FMU --------------------------------------------------------------------------------------------
integration = pytest.mark.integration


@pytest.fixture(scope="module")
def scenario_dir(built_fmus, tmp_path_factory):
    return unpack(built_fmus["ServoScenario"], tmp_path_factory.mktemp("scenario"))


@integration
def test_fmu_validates_and_every_real_has_a_unit(built_fmus):
    assert validate_fmu(str(built_fmus["ServoScenario"])) == []
    with zipfile.ZipFile(built_fmus["ServoScenario"]) as zf:
        md = ET.fromstring(zf.read("modelDescription.xml"))
    units = {u.get("name") for u in md.find("UnitDefinitions")}
    variables = {sv.get("name"): sv for sv in md.find("ModelVariables")}
    assert variables["theta_ref"][0].get("unit") == "rad" and variables["T_d"][0].get("unit") == "N.m"
    for sv in variables.values():
        assert sv.get("causality") and sv.get("variability"), sv.get("name")
        if sv[0].tag == "Real":
            assert sv[0].get("unit") in units, sv.get("name")


@integration
def test_fmu_outputs_are_the_signals_at_the_end_of_each_step(scenario_dir):
    s = LoggedSlave(scenario_dir, "scenario").start(parameters={"disturbance": 5.0})
    p = ScenarioParameters(disturbance=5.0)
    assert s.get("theta_ref", "T_d") == [reference(0.0, p), 0.0]
    h = 0.001
    for n in range(6000):
        s.doStep(n * h, h)
        if (n + 1) % 500 == 0:
            t = n * h + h  # the FMU evaluates at currentCommunicationPoint + communicationStepSize
            assert s.get("theta_ref", "T_d") == [reference(t, p), disturbance(t, p)]
    s.terminate()
    s.freeInstance()


@integration
def test_fmu_state_round_trip(scenario_dir):
    s = LoggedSlave(scenario_dir, "scenario_state").start(parameters={"reference": 0, "step_time": 0.5})
    s.doStep(0.0, 0.25)
    state = s.getFMUstate()
    s.set("step_amplitude", 3.0)
    s.doStep(0.25, 0.5)
    assert s.get("theta_ref") == [3.0]
    s.setFMUstate(state)
    s.doStep(0.25, 0.5)
    assert s.get("theta_ref") == [1.0]
    s.freeFMUstate(state)
    s.freeInstance()


@pytest.mark.skipif(not HAVE_NATIVE_WRAPPER, reason="fmi2Error needs the project's native FMI wrapper")
@integration
@pytest.mark.parametrize("name, value", [("reference", 2), ("sine_1_omega", -1.0), ("disturbance_time", math.nan)])
def test_a_parameter_out_of_range_gives_fmi2Error_naming_it(scenario_dir, name, value):
    s = LoggedSlave(scenario_dir, "bad_scenario")
    s.instantiate(callbacks=s._callbacks, loggingOn=True)
    s.setupExperiment(startTime=0.0)
    with pytest.raises(FMICallException) as info:
        s.set(name, value)
    assert info.value.status == fmi2Error and name in s.log_text()
    s.freeInstance()
