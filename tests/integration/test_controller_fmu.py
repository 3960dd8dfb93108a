"""Integration tests of AcacController.fmu: built into a temporary folder, run with fmpy."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import zipfile
from dataclasses import replace
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2Error
from fmpy.validation import validate_fmu

from fmu_harness import HAVE_NATIVE_WRAPPER, LoggedSlave, unpack
from fmus.controller.law import AcacLaw, AcacParameters

pytestmark = pytest.mark.integration

TS = AcacParameters().Ts
OUTPUTS = ("u", "e", "f1_hat", "f2_hat", "g0_hat", "g1_hat", "u_gs", "u_i", "u_f")
needs_native = pytest.mark.skipif(not HAVE_NATIVE_WRAPPER, reason="fmi2Error needs the project's native FMI wrapper")


@pytest.fixture(scope="module")
def fmu_path(tmp_path_factory):
    from dmservo.build import build_all

    return build_all(tmp_path_factory.mktemp("build"), stock_binary=not HAVE_NATIVE_WRAPPER,
                     only=["AcacController"])[0]


@pytest.fixture(scope="module")
def fmu_dir(fmu_path, tmp_path_factory):
    return unpack(fmu_path, tmp_path_factory.mktemp("controller"))


def signals(k: int) -> tuple[float, float]:
    """(theta_ref, theta_m) at sample k: the paper's sine and a lagging, attenuated copy."""
    t = k * TS
    r = math.sin(2 * math.pi * t) + math.sin(0.5 * math.pi * t)
    return r, 0.9 * (math.sin(2 * math.pi * (t - 0.03)) + math.sin(0.5 * math.pi * (t - 0.03)))


def drive(s, k0: int, k1: int, n: int = 1) -> list[list[float]]:
    """Samples k0..k1-1 with n communication steps per sample; outputs after each step."""
    h = TS / n
    out = []
    for k in range(k0, k1):
        r, y = signals(k)
        for j in range(n):
            s.set("theta_ref", r)
            s.set("theta_m", y)
            s.doStep((k * n + j) * h, h)  # time from integer counting, as a good master does
            out.append(s.get(*OUTPUTS) + s.getInteger([s.vr["n_samples"]]))
    return out


def close(*slaves):
    for s in slaves:
        s.terminate()
        s.freeInstance()


# ---------------------------------------------------------------------------------------------
# The archive
# ---------------------------------------------------------------------------------------------
def test_fmu_validates(fmu_path):
    assert validate_fmu(str(fmu_path)) == []


def _model_description(path):
    with zipfile.ZipFile(path) as zf:
        return ET.fromstring(zf.read("modelDescription.xml"))


def test_interface_units_causality_and_variability(fmu_path):
    md = _model_description(fmu_path)
    units = {u.get("name") for u in md.find("UnitDefinitions")}
    table = {}
    for sv in md.find("ModelVariables"):
        assert sv.get("causality") and sv.get("variability"), sv.get("name")
        if sv[0].tag == "Real":
            assert sv[0].get("unit") in units, sv.get("name")
        table[sv.get("name")] = (sv.get("causality"), sv.get("variability"), sv[0].get("unit"))
    assert table["theta_ref"] == ("input", "continuous", "rad")
    assert table["theta_m"] == ("input", "continuous", "rad")
    assert table["u"] == ("output", "discrete", "V")
    for name in ("e", "f1_hat", "f2_hat", "g0_hat", "g1_hat", "u_gs", "u_i", "u_f"):
        assert table[name][0] == "output", name
    assert table["Ts"][:2] == ("parameter", "fixed")
    for name in ("eta", "k_i_plus", "k_i_minus", "c_i", "k_f", "feedforward", "ui_reset", "ui_literal", "lambda_rls",
                 "rls_guard", "excitation_dy", "excitation_du", "u_max"):
        assert table[name][:2] == ("parameter", "tunable"), name
    for name in ("f1_min", "f1_max", "f2_min", "f2_max", "g0_min", "g0_max", "g1_min", "g1_max",
                 "f1_0", "f2_0", "g0_0", "g1_0", "P0_f", "P0_g"):
        assert table[name][:2] == ("parameter", "fixed"), name
    # every law parameter is an FMU parameter with the law's default as start value
    starts = {sv.get("name"): sv[0].get("start") for sv in md.find("ModelVariables")}
    for name, value in AcacParameters().__dict__.items():
        if isinstance(value, bool):
            assert starts[name] == str(value).lower(), name
        else:
            assert float(starts[name]) == value, name


def test_the_same_sources_build_the_same_fmu_and_guid(fmu_path, tmp_path):
    """A second build, through the `dmservo build` command line, gives the same bytes."""
    extra = [] if HAVE_NATIVE_WRAPPER else ["--stock-binary"]
    # the console script of this Python (another `dmservo` on PATH may be another install)
    exe = Path(sys.executable).with_name("dmservo")
    cmd = [str(exe)] if exe.is_file() else [sys.executable, "-m", "dmservo.cli"]
    r = subprocess.run(cmd + ["build", "--out-dir", str(tmp_path / "b"), "--fmu", "AcacController", *extra],
                       capture_output=True, text=True, env=os.environ.copy())
    assert r.returncode == 0, r.stderr
    again = tmp_path / "b" / "fmus" / "AcacController.fmu"
    assert _model_description(again).get("guid") == _model_description(fmu_path).get("guid")
    assert again.read_bytes() == fmu_path.read_bytes()


# ---------------------------------------------------------------------------------------------
# Running it
# ---------------------------------------------------------------------------------------------
def test_fmu_computes_what_the_pure_law_computes(fmu_dir):
    """At a step that starts on a sample instant the FMU outputs u(k) from that step's inputs."""
    s = LoggedSlave(fmu_dir, "c").start(parameters={"feedforward": True})
    got = drive(s, 0, 200)
    close(s)
    law = AcacLaw(replace(AcacParameters(), feedforward=True))
    for k, row in enumerate(got):
        u = law.sample(*signals(k))
        assert row[:2] == [u, law.e]
        assert row[2:6] == law.theta
        assert row[6:9] == [law.u_gs, law.u_i, law.u_f]
        assert row[9] == k + 1


def test_sub_sample_steps_hold_the_output(fmu_dir):
    """Steps of Ts/4: the same u at the sample instants, held in between."""
    a = LoggedSlave(fmu_dir, "whole").start()
    b = LoggedSlave(fmu_dir, "quarter").start()
    whole = drive(a, 0, 50, 1)
    quarter = drive(b, 0, 50, 4)
    close(a, b)
    for k in range(50):
        assert quarter[4 * k:4 * k + 4] == [whole[k]] * 4


def test_mixed_step_sizes_that_end_on_sample_instants(fmu_dir):
    s = LoggedSlave(fmu_dir, "mixed").start()
    ref = LoggedSlave(fmu_dir, "ref").start()
    expected = drive(ref, 0, 3)
    got = []
    for k, parts in enumerate(((2, 4, 4), (3, 3, 3), (1,))):  # Ts/2 + Ts/4 + Ts/4, 3 x Ts/3, Ts
        r, y = signals(k)
        s.set("theta_ref", r)
        s.set("theta_m", y)
        for j, n in enumerate(parts):
            s.doStep(k * TS + sum(TS / m for m in parts[:j]), TS / n)
        got.append(s.get(*OUTPUTS) + s.getInteger([s.vr["n_samples"]]))
    close(s, ref)
    assert got == expected


def test_fmpy_simulate_runs_the_fmu(fmu_path):
    from fmpy import simulate_fmu

    result = simulate_fmu(str(fmu_path), stop_time=1.0, step_size=TS / 2, output_interval=TS / 2,
                          start_values={"theta_ref": 0.0}, output=["u", "n_samples"])
    assert result["n_samples"][-1] in (100, 101)
    assert all(u == 0.0 for u in result["u"])  # zero error: nothing to do


def test_tunable_parameter_changes_apply_from_the_next_sample(fmu_dir):
    s = LoggedSlave(fmu_dir, "tune").start()
    drive(s, 0, 10)
    assert s.get("u_f") == [0.0]
    s.set("feedforward", True)
    s.set("k_f", 50.0)
    row = drive(s, 10, 11)[0]
    r_now, r_prev = signals(10)[0], signals(9)[0]
    assert row[OUTPUTS.index("u_f")] == pytest.approx(50.0 * (r_now - r_prev), rel=1e-14)
    close(s)


# ---------------------------------------------------------------------------------------------
# State, instances
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [1, 4])
def test_state_round_trip_continues_bit_identically(fmu_dir, n):
    """Get/set and serialize/deserialize, also in the middle of a sample period (n = 4)."""
    s = LoggedSlave(fmu_dir, "a").start(parameters={"feedforward": True})
    drive(s, 0, 60, n)
    if n > 1:  # stop after 1 of the 4 steps of sample 60, then continue from 1/4 of Ts
        r, y = signals(60)
        s.set("theta_ref", r)
        s.set("theta_m", y)
        s.doStep(60 * TS, TS / n)
    state = s.getFMUstate()

    def rest(slave):
        if n == 1:
            return drive(slave, 60, 150, n)
        out = []
        for j in range(1, n):
            slave.doStep((60 * n + j) * TS / n, TS / n)
            out.append(slave.get(*OUTPUTS))
        return out + drive(slave, 61, 150, n)

    first = rest(s)
    s.setFMUstate(state)
    assert rest(s) == first
    s.setFMUstate(state)
    blob = s.serializeFMUstate(state)
    s.freeFMUstate(state)
    fresh = LoggedSlave(fmu_dir, "b").start()
    fresh.setFMUstate(fresh.deSerializeFMUstate(blob))
    assert rest(fresh) == first
    close(s, fresh)


def test_serialized_state_holds_the_covariance_and_counters(fmu_dir):
    s = LoggedSlave(fmu_dir, "inspect").start()
    drive(s, 0, 30)
    state = s.getFMUstate()
    blob = bytes(s.serializeFMUstate(state))
    s.freeFMUstate(state)
    close(s)
    start = blob.index(b"{")
    saved = json.loads(blob[start:].decode())
    law = saved["internal"]["law"]
    assert len(law["rls"]["P"]) == 16 and law["k"] == 30 and saved["variables"]["n_samples"] == 30


def test_two_instances_with_different_parameters_do_not_disturb_each_other(fmu_dir):
    def solo(params):
        s = LoggedSlave(fmu_dir, "solo").start(parameters=params)
        out = drive(s, 0, 80)
        close(s)
        return out

    a_params, b_params = {"feedforward": False}, {"feedforward": True, "lambda_rls": 0.99, "u_max": 20.0}
    a_solo, b_solo = solo(a_params), solo(b_params)
    a = LoggedSlave(fmu_dir, "A").start(parameters=a_params)
    b = LoggedSlave(fmu_dir, "B").start(parameters=b_params)
    a_out, b_out = [], []
    for k in range(80):
        a_out += drive(a, k, k + 1)
        b_out += drive(b, k, k + 1)
    close(a, b)
    assert a_out == a_solo and b_out == b_solo and a_out != b_out


# ---------------------------------------------------------------------------------------------
# Bad input: fmi2Error with a message naming the variable, the value and the range
# ---------------------------------------------------------------------------------------------
BAD_VALUES = [
    ("theta_m", math.nan), ("theta_ref", math.inf), ("theta_m", -math.inf),
    ("lambda_rls", 0.0), ("lambda_rls", 1.5), ("lambda_rls", -0.5),
    ("Ts", 0.0), ("Ts", -0.01), ("eta", -1e-4), ("u_max", 0.0), ("c_i", 1.5), ("P0_f", 0.0),
    ("g0_min", math.nan), ("rls_guard", 3), ("rls_guard", -1), ("excitation_dy", -1e-5),
]


@needs_native
@pytest.mark.parametrize("name, value", BAD_VALUES)
def test_a_bad_value_gives_fmi2Error_naming_it(fmu_dir, name, value):
    s = LoggedSlave(fmu_dir, "bad")
    s.instantiate(callbacks=s._callbacks, loggingOn=False)
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    with pytest.raises(FMICallException) as info:
        s.set(name, value)
    assert info.value.status == fmi2Error
    text = s.log_text()
    assert name in text and repr(value) in text and ("range" in text or "finite" in text), text
    s.exitInitializationMode()  # the refused value was not taken: the instance still runs
    drive(s, 0, 2)
    s.freeInstance()


@needs_native
@pytest.mark.parametrize("params, names", [
    ({"f1_min": 1.9, "f1_max": 1.8}, ("f1_min", "f1_max")),
    ({"g0_min": 2e-3}, ("g0_min", "g0_max")),
    ({"g1_0": 5e-3}, ("g1_0", "g1_max")),
    ({"f2_0": -1.5}, ("f2_0", "f2_min")),
])
def test_an_inconsistent_box_gives_fmi2Error_at_initialization(fmu_dir, params, names):
    s = LoggedSlave(fmu_dir, "box")
    with pytest.raises(FMICallException) as info:
        s.start(parameters=params, logging=False)
    assert info.value.status == fmi2Error
    text = s.log_text()
    for name in names:
        assert name in text, text
    for value in params.values():
        assert repr(value) in text, text
    s.freeInstance()


@needs_native
@pytest.mark.parametrize("h", [0.003, 2 * TS, 0.75 * TS])
def test_a_step_that_does_not_fit_Ts_gives_fmi2Error(fmu_dir, h):
    s = LoggedSlave(fmu_dir, "step").start(logging=False)
    with pytest.raises(FMICallException) as info:
        s.doStep(0.0, h)
    assert info.value.status == fmi2Error
    assert "Ts" in s.log_text() and repr(h) in s.log_text()
    s.freeInstance()


@needs_native
def test_a_step_across_a_sample_instant_gives_fmi2Error(fmu_dir):
    s = LoggedSlave(fmu_dir, "cross").start(logging=False)
    s.doStep(0.0, TS / 4)
    s.doStep(TS / 4, TS / 2)
    with pytest.raises(FMICallException) as info:
        s.doStep(0.75 * TS, TS / 2)  # would end at 1.25 Ts
    assert info.value.status == fmi2Error and "crosses the sample instant" in s.log_text()
    s.freeInstance()


@needs_native
def test_a_wrong_communication_point_gives_fmi2Error(fmu_dir):
    s = LoggedSlave(fmu_dir, "time").start(logging=False)
    s.doStep(0.0, TS)
    with pytest.raises(FMICallException) as info:
        s.doStep(3 * TS, TS)  # skipped two samples
    assert info.value.status == fmi2Error and "currentCommunicationPoint" in s.log_text()
    s.freeInstance()


@needs_native
def test_a_fixed_parameter_cannot_change_during_the_run(fmu_dir):
    s = LoggedSlave(fmu_dir, "fixed").start(logging=False)
    drive(s, 0, 3)
    with pytest.raises(FMICallException) as info:
        s.set("Ts", 0.005)
    assert info.value.status == fmi2Error and "Ts" in s.log_text()
    drive(s, 3, 5)  # Ts unchanged, the run goes on
    close(s)


@needs_native
def test_a_step_far_too_small_for_Ts_is_a_clear_error(fmu_dir):
    """h = 5e-324: Ts/h overflows; before, a raw OverflowError (from round(inf)) came out."""
    s = LoggedSlave(fmu_dir, "tiny").start(logging=False)
    with pytest.raises(FMICallException) as info:
        s.doStep(0.0, 5e-324)
    assert info.value.status == fmi2Error
    assert s.log_text() == (f"FmuInputError: communicationStepSize = 5e-324 s is too small for the sample period "
                            f"Ts = {TS!r} s: Ts/h = inf, expected Ts/N for an integer N >= 1")
    s.freeInstance()


@needs_native
@pytest.mark.parametrize("theta_ref, theta_m, name", [(1e308, -1e308, "e = -inf"), (-1e308, 1e308, "e = inf")])
def test_finite_inputs_whose_result_overflows_give_fmi2Error(fmu_dir, theta_ref, theta_m, name):
    """Before, the step returned fmi2OK with e = -inf and u_gs = +inf."""
    s = LoggedSlave(fmu_dir, "overflow").start(logging=False)
    s.set("theta_ref", theta_ref)
    s.set("theta_m", theta_m)
    with pytest.raises(FMICallException) as info:
        s.doStep(0.0, TS)
    assert info.value.status == fmi2Error
    assert s.log_text() == (f"FmuInputError: the step from t = 0.0 s by {TS!r} s gave {name}: a non-finite result "
                            "(the inputs or parameters are outside what the model can compute with)")
    s.freeInstance()
