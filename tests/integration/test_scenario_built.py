"""The scenario: pure signals (fast) and ServoScenario.fmu (integration, run with fmpy).

On the built FMUs; the tests that build nothing are in ``tests/unit/test_scenario.py``.
"""
from __future__ import annotations

import math
import zipfile
from xml.etree import ElementTree as ET

import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2Error
from fmpy.validation import validate_fmu

from fmu_harness import HAVE_NATIVE_WRAPPER, LoggedSlave, unpack
from fmus.scenario.signals import ScenarioParameters, disturbance, reference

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
