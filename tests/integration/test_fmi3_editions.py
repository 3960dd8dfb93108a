"""The FMI 3.0 editions (``dmservo/build/fmi3.py``, ``fmus/common/native/fmi3_python.c``): valid for fmpy,
the FMI 2.0 edition's interface, the FMI 2.0 edition's numbers on every cross-check case (co-simulation,
and the plant's Model Exchange), and an error, never a crash, on hostile calls."""
from __future__ import annotations

import ctypes
import math
import shutil
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from dmservo.build.crosscheck import CASES, simulate_case

pytestmark = pytest.mark.integration

#: |FMI 3.0 - FMI 2.0| allowed on a cross-check case (the same compiled model: expected 0)
TOLERANCE = 1e-9
MODELS = ("DualMotorPlant", "AcacController", "ServoScenario")


def _variables(path: Path) -> dict[str, dict]:
    from fmpy import read_model_description

    md = read_model_description(str(path))
    keep = ("valueReference", "causality", "variability", "unit", "min", "max", "start", "initial")
    return {v.name: {k: getattr(v, k, None) for k in keep} | {"type": v.type} for v in md.modelVariables}


@pytest.mark.parametrize("model", MODELS)
def test_fmpy_validates_both_editions(built_fmus, built_fmi3_fmus, model):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(built_fmus[model])) == []
    assert validate_fmu(str(built_fmi3_fmus[model])) == []


@pytest.mark.parametrize("model", MODELS)
def test_the_fmi3_edition_declares_the_fmi2_interface(built_fmus, built_fmi3_fmus, model):
    two, three = _variables(built_fmus[model]), _variables(built_fmi3_fmus[model])
    types = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}
    for name, v2 in two.items():
        v3 = dict(three[name])
        assert types[v2.pop("type")] == v3.pop("type"), name
        assert v2 == v3, name
    extra = sorted(set(three) - set(two))
    first = len(two)
    if model == "DualMotorPlant":  # FMI 3.0 makes each event indicator a variable
        assert extra == ["event_indicator_1", "event_indicator_2", "event_indicator_3", "event_indicator_4", "time"]
    else:
        assert extra == ["time"]
    assert sorted(three[n]["valueReference"] for n in extra) == list(range(first, first + len(extra)))
    assert three["time"]["causality"] == "independent"

    with zipfile.ZipFile(built_fmi3_fmus[model]) as z3, zipfile.ZipFile(built_fmus[model]) as z2:
        md = ET.fromstring(z3.read("modelDescription.xml"))
        md2 = ET.fromstring(z2.read("modelDescription.xml"))
        assert md.get("fmiVersion") == "3.0"
        token = md.get("instantiationToken")
        assert token and token != md2.get("guid")
        assert z3.read("resources/fmu_guid.txt").decode().strip() == token
        # the same code and compiled modules: resources/ differs only in the token's copy
        res = lambda z: {n: z.read(n) for n in z.namelist() if n.startswith("resources/") and not n.endswith("fmu_guid.txt")}  # noqa: E731
        assert res(z3) == res(z2)
        assert any(n.endswith("_aot.abi3.so") for n in res(z3))
        assert f"binaries/x86_64-linux/{model}.so" in z3.namelist()
        assert (md2.find("UnitDefinitions") is None) == (md.find("UnitDefinitions") is None)
        for tag in ("CoSimulation", "ModelExchange"):
            if md2.find(tag) is not None:
                assert md.find(tag).get("canGetAndSetFMUState") == md2.find(tag).get("canGetAndSetFMUstate") == "true"
                assert md.find(tag).get("canSerializeFMUState") == md2.find(tag).get("canSerializeFMUstate") == "true"
            else:
                assert md.find(tag) is None
        assert (md.find("DefaultExperiment") is None) == (md2.find("DefaultExperiment") is None)
        if md2.find("DefaultExperiment") is not None:
            assert md.find("DefaultExperiment").attrib == md2.find("DefaultExperiment").attrib
        structure = md.find("ModelStructure")
        outputs = [int(o.get("valueReference")) for o in structure.findall("Output")]
        assert outputs == sorted(v["valueReference"] for v in two.values() if v["causality"] == "output")
        if model == "DualMotorPlant":
            states = [int(d.get("valueReference")) for d in structure.findall("ContinuousStateDerivative")]
            assert len(states) == 8 and all(two_name.startswith("der(") for two_name in
                                            [n for n, v in two.items() if v["valueReference"] in states])
            assert len(structure.findall("EventIndicator")) == 4


def _compare(a: np.ndarray, b: np.ndarray, names) -> float:
    assert np.array_equal(a["time"], b["time"])
    return max(float(np.max(np.abs(a[n].astype(float) - b[n].astype(float)))) for n in names)


@pytest.mark.parametrize("model", MODELS)
def test_each_cross_check_case_gives_the_fmi2_result_in_co_simulation(built_fmus, built_fmi3_fmus, model):
    case = CASES[model]
    inputs = case.inputs(case) if case.inputs else None
    two = simulate_case(built_fmus[model], case, inputs)
    three = simulate_case(built_fmi3_fmus[model], case, inputs)
    assert _compare(two, three, case.outputs) <= TOLERANCE


def held(inputs: np.ndarray) -> np.ndarray:
    """Each row's values at both ends of its communication step: fmpy takes a repeated time as an
    input event, so a Model Exchange run sees the held input a co-simulation step sees (interpolated,
    the command's 300 V sine made CVode take more than mxstep steps at t = 0.7 ms)."""
    rows = [r for a, b in zip(inputs[:-1], inputs[1:]) for r in ((a["time"], *list(a)[1:]), (b["time"], *list(a)[1:]))]
    return np.array(rows, dtype=inputs.dtype)


def test_the_plants_case_gives_the_fmi2_result_in_model_exchange(built_fmus, built_fmi3_fmus):
    from fmpy import simulate_fmu

    case = CASES["DualMotorPlant"]
    inputs = held(case.inputs(case))
    run = lambda fmu: simulate_fmu(str(fmu), fmi_type="ModelExchange", start_time=0.0, stop_time=case.stop_time,  # noqa: E731
                                   output_interval=case.step_size, relative_tolerance=case.rel_tol,
                                   input=inputs, output=list(case.outputs))
    two, three = run(built_fmus["DualMotorPlant"]), run(built_fmi3_fmus["DualMotorPlant"])
    assert len(two) > 201  # the grid, and a row before and after each event
    assert _compare(two, three, case.outputs) <= TOLERANCE


# -- hostile calls: an error with a message, never a crash ----------------------------------------
class Logged:
    """An fmpy FMI 3.0 instance of an unpacked FMU whose log messages are kept."""

    def __init__(self, folder: Path, model: str, token: str | None = None, me: bool = False):
        from fmpy import read_model_description
        from fmpy.fmi3 import FMU3Model, FMU3Slave

        self.md = read_model_description(str(folder))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.messages: list[tuple[int, str]] = []
        cls = FMU3Model if me else FMU3Slave
        self.fmu = cls(guid=token or self.md.guid, unzipDirectory=str(folder), modelIdentifier=model,
                       instanceName="hostile")

    def log(self, env, status, category, message):
        self.messages.append((status, message.decode()))

    def instantiate(self, **kw):
        self.fmu.instantiate(logMessage=self.log, **kw)
        return self

    def error(self, call, *args) -> str:
        """Run ``call``; it must fail with fmi3Error: the last message logged."""
        from fmpy.fmi1 import FMICallException

        before = len(self.messages)
        with pytest.raises(FMICallException) as info:
            call(*args)
        assert info.value.status == 3, info.value
        assert len(self.messages) > before
        assert self.messages[-1][0] == 3
        return self.messages[-1][1]


@pytest.fixture(scope="module")
def unpacked(built_fmi3_fmus, tmp_path_factory) -> dict[str, Path]:
    from fmpy import extract

    root = tmp_path_factory.mktemp("fmi3")
    return {m: Path(extract(str(p), str(root / m))) for m, p in built_fmi3_fmus.items()}


def test_a_wrong_instantiation_token_is_refused_with_the_reason(unpacked):
    s = Logged(unpacked["AcacController"], "AcacController", token="{00000000-0000-0000-0000-000000000000}")
    with pytest.raises(Exception, match="Failed to instantiate"):
        s.instantiate()
    assert "is not the GUID of this FMU" in s.messages[-1][1]
    # also where only resources/ and binaries/ were extracted (the token's copy in resources/)
    bare = unpacked["AcacController"].parent / "bare"
    shutil.copytree(unpacked["AcacController"], bare)
    (bare / "modelDescription.xml").rename(bare.parent / "bare_md.xml")
    s = Logged.__new__(Logged)
    s.messages = []
    from fmpy.fmi3 import FMU3Slave

    s.fmu = FMU3Slave(guid="{wrong}", unzipDirectory=str(bare), modelIdentifier="AcacController", instanceName="x")
    with pytest.raises(Exception, match="Failed to instantiate"):
        s.instantiate()
    assert "is not the GUID of this FMU" in s.messages[-1][1]


def test_calls_out_of_order_are_errors_and_python_is_not_called(unpacked):
    s = Logged(unpacked["DualMotorPlant"], "DualMotorPlant").instantiate()
    f = s.fmu
    assert "fmi3DoStep must not be called in state Instantiated" in s.error(f.doStep, 0.0, 0.01)
    assert "fmi3GetFloat64 must not be called in state Instantiated" in s.error(f.getFloat64, [s.vr["theta_m"]])
    assert "fmi3ExitInitializationMode must not be called in state Instantiated" in s.error(f.exitInitializationMode)
    assert "Model Exchange function" in s.error(f.fmi3SetTime, f.component, 0.0)
    assert "no event mode" in s.error(f.fmi3EnterEventMode, f.component)
    f.enterInitializationMode(startTime=0.0)
    assert "must not be called in state InitializationMode" in s.error(f.doStep, 0.0, 0.01)
    f.exitInitializationMode()
    f.doStep(0.0, 0.01)
    assert f.getFloat64([s.vr["time"]]) == [0.01]
    f.terminate()
    assert "fmi3DoStep must not be called in state Terminated" in s.error(f.doStep, 0.01, 0.01)
    f.getFloat64([s.vr["theta_m"]])  # getters stay allowed after fmi3Terminate
    f.freeInstance()


def test_bad_values_are_errors_and_the_instance_stays_usable(unpacked):
    s = Logged(unpacked["DualMotorPlant"], "DualMotorPlant").instantiate()
    f = s.fmu
    assert "outside the allowed range" in s.error(f.setFloat64, [s.vr["J_m"]], [-1.0])
    f.enterInitializationMode(startTime=0.0)
    f.exitInitializationMode()
    u = s.vr["u"]
    assert "not a finite number" in s.error(f.setFloat64, [u], [math.nan])
    assert "not a finite number" in s.error(f.setFloat64, [u], [math.inf])
    assert "independent variable time" in s.error(f.setFloat64, [s.vr["time"]], [1.0])
    assert "nValues = 2, expected 1" in s.error(f.fmi3GetFloat64, f.component, (ctypes.c_uint * 1)(u), 1,
                                                 (ctypes.c_double * 2)(), 2)
    assert "no Float32 variable" in s.error(f.getFloat32, [u])
    s.error(f.getInt32, [u])  # a Float64 asked as Int32
    f.setFloat64([u], [10.0])  # corrected: the instance goes on
    f.doStep(0.0, 0.01)
    state = f.getFMUState()
    data = f.serializeFMUState(state)
    assert data[:4] == b"PYF3"
    tampered = bytearray(data)
    tampered[4] = 1  # FMI state Instantiated over a slave state in its step phase
    assert "not a consistent state" in s.error(f.deserializeFMUState, bytes(tampered))
    assert "not a state serialized by this FMU" in s.error(f.deserializeFMUState, b"PYF2" + bytes(data[4:]))
    restored = f.deserializeFMUState(data)
    f.doStep(0.01, 0.01)
    after = f.getFloat64([s.vr["theta_m"]])
    f.setFMUState(restored)
    f.doStep(0.01, 0.01)
    assert f.getFloat64([s.vr["theta_m"]]) == after
    assert "communicationStepSize" in s.error(f.doStep, 0.02, -0.01)
    f.freeInstance()


def test_model_exchange_calls_are_checked(unpacked):
    s = Logged(unpacked["DualMotorPlant"], "DualMotorPlant", me=True).instantiate()
    f = s.fmu
    n = ctypes.c_size_t()
    f.fmi3GetNumberOfContinuousStates(f.component, ctypes.byref(n))
    assert n.value == 8
    f.fmi3GetNumberOfEventIndicators(f.component, ctypes.byref(n))
    assert n.value == 4
    assert "co-simulation function" in s.error(f.fmi3DoStep, f.component, 0.0, 0.01, True, None, None, None, None)
    f.enterInitializationMode(startTime=0.0)
    f.exitInitializationMode()
    assert "fmi3SetContinuousStates must not be called in state EventMode" in s.error(
        f.fmi3SetContinuousStates, f.component, (ctypes.c_double * 8)(), 8)
    f.updateDiscreteStates()
    f.enterContinuousTimeMode()
    x = (ctypes.c_double * 8)()
    assert "the FMU has 8 values, the caller asked for 7" in s.error(f.fmi3GetContinuousStates, f.component, x, 7)
    f.fmi3GetContinuousStates(f.component, x, 8)
    x[0] = math.nan
    assert "not finite" in s.error(f.fmi3SetContinuousStates, f.component, x, 8)
    g = f.getFloat64([s.vr[f"event_indicator_{i}"] for i in (1, 2, 3, 4)])
    z = (ctypes.c_double * 4)()
    f.fmi3GetEventIndicators(f.component, z, 4)
    assert g == list(z)
    f.terminate()
    f.freeInstance()


def test_a_co_simulation_fmu_refuses_model_exchange(unpacked):
    s = Logged(unpacked["ServoScenario"], "ServoScenario", me=True)
    with pytest.raises(Exception, match="Failed to instantiate"):
        s.instantiate()
    assert "is a co-simulation FMU only" in s.messages[-1][1]


# -- the compiled step without the interpreter -------------------------------------------------------
GIL_HELD = Path(__file__).resolve().parents[1] / "native_fmus" / "gil_held3.c"
HELD_RUN = """
    import ctypes, json, math, sys, threading
    from fmpy import extract, read_model_description
    from fmpy.fmi3 import FMU3Slave
    model, helper = {model!r}, ctypes.CDLL({helper!r})
    holder = ctypes.PyDLL({helper!r}).dmservo_hold_gil  # a PyDLL call keeps the GIL
    ins, outs, ints, bools = {case!r}
    folder = extract({fmu!r}, {where!r})
    md = read_model_description(folder)
    vrs = {{v.name: v.valueReference for v in md.modelVariables}}
    messages = []
    s = FMU3Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=model, instanceName="held")
    s.instantiate(logMessage=lambda env, status, cat, msg: messages.append(msg.decode()))
    s.enterInitializationMode(startTime=0.0)
    s.exitInitializationMode()
    U = (ctypes.c_uint * 16)
    vr = lambda names: U(*[vrs[n] for n in names])
    n = {steps}
    u = (ctypes.c_double * max(1, n * len(ins)))(*[math.sin(0.01 * k + j) for k in range(n) for j in range(len(ins))])
    y = (ctypes.c_double * (n * len(outs)))()
    yi = (ctypes.c_int * max(1, n * len(ints)))()
    yb = (ctypes.c_bool * max(1, n * len(bools)))()
    fn = lambda name: ctypes.cast(getattr(s.dll, name), ctypes.c_void_p)
    flag = ctypes.c_int(0)

    def hold():
        if helper.dmservo_wait_flag(ctypes.byref(flag), 5, {hold}):
            holder(ctypes.byref(flag), {hold})

    t = threading.Thread(target=hold)
    t.start()
    done = helper.dmservo_step3_while_held(
        ctypes.byref(flag), {hold}, ctypes.c_void_p(s.component), fn("fmi3SetFloat64"), fn("fmi3DoStep"),
        fn("fmi3GetFloat64"), fn("fmi3GetInt32"), fn("fmi3GetBoolean"), n, ctypes.c_double(0.001), vr(ins),
        ctypes.c_size_t(len(ins)), u, vr(outs), ctypes.c_size_t(len(outs)), y, vr(ints), ctypes.c_size_t(len(ints)),
        yi, vr(bools), ctypes.c_size_t(len(bools)), yb)
    t.join()
    print(json.dumps({{"done": done, "last": list(y[(n - 1) * len(outs):]), "messages": messages}}))
"""


@pytest.mark.parametrize("model", MODELS)
def test_the_fmi3_step_and_its_gets_and_sets_run_without_the_interpreter(built_fmi3_fmus, tmp_path, model):
    import json
    import os
    import subprocess
    import sys
    import textwrap

    from test_no_interpreter import CASES as HELD_CASES

    so = tmp_path / "gil_held3.so"
    r = subprocess.run(["gcc", "-O2", "-shared", "-fPIC", "-std=c99", "-Wall", "-Wextra", "-Werror", str(GIL_HELD),
                        "-o", str(so)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    code = HELD_RUN.format(model=model, helper=str(so), case=HELD_CASES[model], fmu=str(built_fmi3_fmus[model]),
                           where=str(tmp_path / "fmu"), steps=200, hold=3000)
    runs = {}
    for pure in ("", "1"):  # the same calls wait for the GIL where the model runs as its source
        env = {k: v for k, v in os.environ.items() if k != "DMSERVO_PURE_PYTHON"} | (
            {"DMSERVO_PURE_PYTHON": pure} if pure else {})
        done = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=env, capture_output=True, text=True,
                              timeout=300)
        assert done.returncode == 0, done.stderr
        runs[pure] = json.loads(done.stdout.strip().splitlines()[-1])
        if model != "DualMotorPlant":
            break
    compiled = runs[""]
    assert compiled["done"] == 200, compiled
    assert all(math.isfinite(v) for v in compiled["last"]) and any(v != 0.0 for v in compiled["last"]), compiled
    assert compiled["messages"] == []
    if model == "DualMotorPlant":
        assert runs["1"]["done"] == -2, runs["1"]
