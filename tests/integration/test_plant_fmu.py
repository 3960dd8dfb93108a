"""Integration tests of DualMotorPlant.fmu: built into a temporary folder, run with fmpy."""
from __future__ import annotations

import math
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2Error
from fmpy.validation import validate_fmu
from test_plant_model import accuracy_scenario

from fmu_harness import HAVE_NATIVE_WRAPPER, LoggedSlave, unpack
from fmus.plant import reference
from fmus.plant.model import PlantParameters, preloaded_state

pytestmark = pytest.mark.integration

ACCURACY_VS_REFERENCE = 1e-6  # rad in theta_m, the plant's accuracy requirement
COMM_STEP_AGREEMENT = 1e-6  # rad between runs with different communication steps
needs_native = pytest.mark.skipif(not HAVE_NATIVE_WRAPPER, reason="fmi2Error needs the project's native FMI wrapper")
OUTPUTS = ("theta_m", "omega_m", "theta_1", "theta_2", "omega_1", "omega_2", "i_1", "i_2", "tau_1", "tau_2")


@pytest.fixture(scope="module")
def plant_dir(built_fmus, tmp_path_factory):
    return unpack(built_fmus["DualMotorPlant"], tmp_path_factory.mktemp("plant"))


def run_fmu(plant_dir, h, T, u, T_d, H=0.01, parameters=None, name="plant"):
    """theta_m at the instants k*H, inputs u[k], T_d[k] held on [kH, (k+1)H), comm step h."""
    s = LoggedSlave(plant_dir, name).start(parameters=parameters)
    m = int(round(H / h))
    vr_u, vr_td, vr_th = s.vr["u"], s.vr["T_d"], s.vr["theta_m"]
    out = [s.getReal([vr_th])[0]]
    n = int(round(T / H))
    for k in range(n):
        s.setReal([vr_u, vr_td], [u[k], T_d[k]])
        for j in range(m):
            s.doStep((k * m + j) * h, h)  # time from integer counting, as a good master does
        out.append(s.getReal([vr_th])[0])
    s.terminate()
    s.freeInstance()
    return np.array(out)


def test_fmu_validates(built_fmus):
    assert validate_fmu(str(built_fmus["DualMotorPlant"])) == []


def test_every_real_has_a_defined_unit(built_fmus):
    from xml.etree import ElementTree as ET

    with zipfile.ZipFile(built_fmus["DualMotorPlant"]) as zf:
        md = ET.fromstring(zf.read("modelDescription.xml"))
    units = {u.get("name") for u in md.find("UnitDefinitions")}
    for sv in md.find("ModelVariables"):
        assert sv.get("causality") and sv.get("variability"), sv.get("name")
        if sv[0].tag == "Real":
            assert sv[0].get("unit") in units, sv.get("name")


def test_accuracy_independent_of_the_communication_step(plant_dir):
    p = PlantParameters()
    times, u, T_d = accuracy_scenario(T=10.0)
    X_ref = reference.simulate(p, preloaded_state(0.0, p), times, u, T_d)
    runs = {h: run_fmu(plant_dir, h, 10.0, u, T_d) for h in (1e-2, 1e-3, 1e-4)}
    for h, theta in runs.items():
        err = np.abs(theta - X_ref[:, 4]).max()
        print(f"communication step {h:g} s: max |theta_m - reference| = {err:.3e} rad")
        assert err < ACCURACY_VS_REFERENCE, h
    assert np.abs(runs[1e-2] - runs[1e-3]).max() < COMM_STEP_AGREEMENT
    assert np.abs(runs[1e-2] - runs[1e-4]).max() < COMM_STEP_AGREEMENT


def _drive(s, k0, k1, H=0.01):
    out = []
    for k in range(k0, k1):
        s.set("u", 250.0 * math.sin(2 * math.pi * k * H))
        s.doStep(k * H, H)
        out.append(s.get(*OUTPUTS))
    return out


def test_state_round_trip_continues_bit_identically(plant_dir):
    s = LoggedSlave(plant_dir, "a").start()
    _drive(s, 0, 60)
    state = s.getFMUstate()
    first = _drive(s, 60, 120)
    s.setFMUstate(state)
    again = _drive(s, 60, 120)
    assert again == first
    # ... and after serialising into a fresh instance
    s.setFMUstate(state)
    blob = s.serializeFMUstate(state)
    s.freeFMUstate(state)
    fresh = LoggedSlave(plant_dir, "b").start()
    fresh.setFMUstate(fresh.deSerializeFMUstate(blob))
    assert _drive(fresh, 60, 120) == first
    for slave in (s, fresh):
        slave.terminate()
        slave.freeInstance()


def test_two_instances_with_different_parameters_do_not_disturb_each_other(plant_dir):
    def solo(params):
        s = LoggedSlave(plant_dir, "solo").start(parameters=params)
        out = _drive(s, 0, 80)
        s.terminate()
        s.freeInstance()
        return out

    a_params, b_params = {"J_m": 0.028}, {"J_m": 0.05, "alpha": 0.2}
    a_solo, b_solo = solo(a_params), solo(b_params)
    a = LoggedSlave(plant_dir, "A").start(parameters=a_params)
    b = LoggedSlave(plant_dir, "B").start(parameters=b_params)
    a_out, b_out = [], []
    for k in range(80):
        a_out += _drive(a, k, k + 1)
        b_out += _drive(b, k, k + 1)
    assert a_out == a_solo and b_out == b_solo and a_out != b_out


def test_the_same_sources_build_the_same_model_description(built_fmus, tmp_path):
    from dmservo.build import build_all

    again = build_all(tmp_path, stock_binary=not HAVE_NATIVE_WRAPPER, only=["DualMotorPlant"])[0]
    read = lambda p: zipfile.ZipFile(p).read("modelDescription.xml")  # noqa: E731
    assert read(again) == read(built_fmus["DualMotorPlant"])


def test_fmpy_simulate_command_runs_the_fmu(built_fmus, tmp_path):
    out = tmp_path / "plant.csv"
    subprocess.run([sys.executable, "-m", "fmpy", "simulate", str(built_fmus["DualMotorPlant"]),
                    "--stop-time", "1", "--output-file", str(out)], check=True, capture_output=True)
    assert out.read_text().count("\n") > 10


BAD_PARAMETERS = [
    ("J_1", 0.0), ("J_m", -1.0), ("L", 0.0), ("R", -2.0), ("alpha", -0.1), ("k_0", math.nan),
    ("b_m", math.inf),
]


@pytest.mark.skipif(not HAVE_NATIVE_WRAPPER, reason="fmi2Error needs the project's native FMI wrapper")
@pytest.mark.parametrize("name, value", BAD_PARAMETERS)
def test_a_parameter_out_of_range_gives_fmi2Error_naming_it(plant_dir, name, value):
    s = LoggedSlave(plant_dir, "bad")
    s.instantiate(callbacks=s._callbacks, loggingOn=False)
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    with pytest.raises(FMICallException) as info:
        s.set(name, value)
    assert info.value.status == fmi2Error
    assert name in s.log_text() and "range" in s.log_text()
    s.set(name, PlantParameters().__dict__.get(name, 1.0))  # the instance is still usable
    s.exitInitializationMode()
    s.doStep(0.0, 0.01)
    s.freeInstance()


@pytest.mark.skipif(not HAVE_NATIVE_WRAPPER, reason="fmi2Error needs the project's native FMI wrapper")
@pytest.mark.parametrize("what", ["u=nan", "T_d=inf", "theta_m=1", "step=nan", "step=0", "step=-1", "F_s<F_c"])
def test_bad_inputs_and_steps_give_fmi2Error(plant_dir, what):
    s = LoggedSlave(plant_dir, "bad")
    params = {"F_s": 0.5} if what == "F_s<F_c" else {}
    if what == "F_s<F_c":
        with pytest.raises(FMICallException) as info:
            s.start(parameters=params, logging=False)
        assert info.value.status == fmi2Error and "F_s" in s.log_text()
        s.freeInstance()
        return
    s.start(logging=False)
    with pytest.raises(FMICallException) as info:
        if not what.startswith("step"):
            name, value = what.split("=")
            s.set(name, float(value))
        else:
            s.doStep(0.0, float(what.split("=")[1]))
    assert info.value.status == fmi2Error
    assert s.log_text(), "the error must be logged"
    s.freeInstance()


# -- a state that is refused changes nothing ------------------------------------------------------
def _crafted(s, state, change):
    """The serialized ``state`` with its JSON changed by ``change(dict)``, deserialized in ``s``."""
    import json

    blob = bytes(s.serializeFMUstate(state))
    head, saved = blob[:8], json.loads(blob[8:].decode())
    change(saved)
    return s.deSerializeFMUstate(head + json.dumps(saved).encode())


@needs_native
@pytest.mark.parametrize("what, change, says", [
    ("J_m = -1", lambda d: d["variables"].update(J_m=-1.0), "FMU state: J_m = -1.0 is outside the allowed range"),
    ("a valid J_m and a broken integrator", lambda d: (d["variables"].update(J_m=0.5),
                                                       d["internal"]["integrator"].update(x=[0.0] * 3)),
     "not a state of the plant integrator: x = [0.0, 0.0, 0.0] (expected 8 finite numbers)"),
    ("a valid J_m and t = NaN", lambda d: (d["variables"].update(J_m=0.5),
                                           d["internal"]["integrator"].update(t=float("nan"))),
     "not a state of the plant integrator: t = nan"),
    ("a string for theta_m", lambda d: d["variables"].update(theta_m="1"), "FMU state: theta_m = '1' is not a Real"),
])
def test_a_refused_fmu_state_changes_nothing(plant_dir, what, change, says):
    """Before, J_m = -1 was accepted and stepped, and a state whose model part failed to load had
    already changed J_m and the time."""
    s = LoggedSlave(plant_dir, "crafted").start()
    reference = LoggedSlave(plant_dir, "untouched").start()
    _drive(s, 0, 30)
    _drive(reference, 0, 30)
    good = s.getFMUstate()
    _drive(s, 30, 40)
    _drive(reference, 30, 40)
    bad = _crafted(s, good, change)
    with pytest.raises(FMICallException) as info:
        s.setFMUstate(bad)
    assert info.value.status == fmi2Error and says in s.log_text()
    assert s.get("J_m") == reference.get("J_m")
    assert _drive(s, 40, 60) == _drive(reference, 40, 60)  # same time, same state: bit-identical
    for slave in (s, reference):
        slave.terminate()
        slave.freeInstance()
