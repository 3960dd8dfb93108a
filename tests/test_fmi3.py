"""FMI 3.0 co-simulation FMUs in the master, alone and in a system with FMI 2.0 ones.

* the reader: FMI 3.0 types as the master exchanges them, what it refuses by name (64-bit
  integers, Binary, Clock, arrays, clocked variables), the capabilities it leaves unused, the
  structural parameters it cannot set (fast: descriptions only);
* the native C test FMUs of ``tests/native_fmus`` built as FMI 3.0 (``fmi3_cs.c``, the same
  models as their FMI 2.0 builds): each against fmpy's ``simulate_fmu`` under both loops of the
  master; Counter's terminateSimulation ends the run as its FMI 2.0 Discard does; an FMU that
  returns early or asks for event handling, which it may not when instantiated as the master
  does, fails the step naming it;
* sine_facac with the C plant as FMI 3.0 (mixed with our FMI 2.0 controller and scenario), and
  with the C plant and the C PID controller both FMI 3.0, equal to the same systems of FMI 2.0
  FMUs, bit for bit, under both loops and both algorithms;
* the catalogue's editions of sine_facac and step_facac packed by ``dmservo build`` with the
  project's own FMI 3.0 FMUs (``<system>.fmi3.ssp``: all three; ``<system>.mixed.ssp``: the plant,
  with the FMI 2.0 controller and scenario) equal to the FMI 2.0 systems within 1e-12 in every
  recorded output (measured: bit for bit), under both loops and both algorithms.
"""
from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
import pytest

from c_fmus import build_c_fmu, build_c_fmu3, fmi3_description, NATIVE
from dmservo_orchestrator import simulate, simulate_fmu, system_problems
from dmservo_orchestrator.errors import SimulationError, SystemStructureError
from dmservo_orchestrator.modeldescription import read_model_info
from dmservo_orchestrator.parameters import resolve_parameters
from dmservo_orchestrator.validation import CHECKS, fmi_problems
from fmu_harness import HAVE_NATIVE_WRAPPER

#: |dmservo - fmpy| allowed (as for the FMI 2.0 C FMUs): fmpy adds its time up in floats
ATOL = 1e-12
LOOPS = ("compiled", "python")


def description_folder(tmp_path: Path, xml: str) -> Path:
    folder = tmp_path / "fmu"
    folder.mkdir()
    (folder / "modelDescription.xml").write_text(xml, encoding="utf-8")
    return folder


def pid3(edit=lambda xml: xml) -> str:
    return edit(fmi3_description((NATIVE / "PidController.xml").read_text(encoding="utf-8")))


def add_variables(xml: str, variables: str) -> str:
    return xml.replace('<Float64 name="time"', variables + '\n    <Float64 name="time"')


# -- the reader and the checks (descriptions only) -------------------------------------------------
def test_fmi3_types_read_as_the_master_exchanges_them(tmp_path):
    xml = add_variables(pid3(), '<Int8 name="mode" valueReference="20" causality="parameter" variability="fixed" '
                                'start="3" min="-5" max="100"/>\n'
                                '    <Float32 name="gain32" valueReference="21" causality="parameter" '
                                'variability="tunable" start="0.5"/>\n'
                                '    <Boolean name="on" valueReference="22" causality="parameter" '
                                'variability="fixed" start="true"/>')
    folder = description_folder(tmp_path, xml)
    info = read_model_info(folder)
    assert info.fmi_version == "3.0" and info.guid == "{9a4d7c21-6e0b-4f83-a5d2-1b8c3e7f0a64}"
    v = info.variables
    assert (v["u"].type, v["u"].fmi_type, v["u"].unit, v["u"].variability) == ("Real", "Float64", "V", "discrete")
    assert (v["mode"].type, v["mode"].fmi_type, v["mode"].start, v["mode"].min) == ("Integer", "Int8", 3, -5)
    assert (v["gain32"].type, v["gain32"].fmi_type) == ("Real", "Float32")
    assert (v["on"].type, v["on"].start) == ("Boolean", True)
    assert v["time"].causality == "independent"
    assert v["u"].depends_on == () and not v["u"].array and not v["u"].clocked
    assert fmi_problems(folder, "pid") == []


def test_fmi3_integer_ranges_are_those_of_the_type(tmp_path):
    xml = add_variables(pid3(), '<Int8 name="mode" valueReference="20" causality="parameter" variability="fixed" '
                                'start="3"/>\n    <UInt16 name="count" valueReference="21" causality="parameter" '
                                'variability="fixed" start="3"/>')
    infos = {"c": read_model_info(description_folder(tmp_path, xml))}
    values, problems = resolve_parameters(None, infos, ["c.mode=127", "c.count=65535"])
    assert problems == [] and values["c"]["mode"].value == 127 and values["c"]["count"].value == 65535
    _, problems = resolve_parameters(None, infos, ["c.mode=128", "c.count=-1"])
    assert [p.message for p in problems] == ["mode is Integer: 128 is outside the range of fmi3Int8 (-128..127)",
                                             "count is Integer: -1 is outside the range of fmi3UInt16 (0..65535)"]


def test_what_the_master_cannot_exchange_is_refused_by_name(tmp_path):
    xml = add_variables(pid3(), '<Int64 name="ticks" valueReference="20" causality="output" variability="discrete"/>\n'
                                '    <Binary name="blob" valueReference="21" causality="input" variability="discrete">'
                                '<Start value="00"/></Binary>\n'
                                '    <Float64 name="spectrum" valueReference="22" causality="output" '
                                'variability="discrete"><Dimension start="3"/></Float64>\n'
                                '    <Clock name="tick" valueReference="23" causality="input" intervalVariability='
                                '"triggered"/>\n'
                                '    <Float64 name="sampled" valueReference="24" causality="output" '
                                'variability="discrete" clocks="23"/>')
    xml = xml.replace('<Output valueReference="3" dependencies=""/>',
                      '<Output valueReference="3" dependencies=""/>\n    <Output valueReference="20"/>\n'
                      '    <Output valueReference="22"/>\n    <Output valueReference="24"/>')
    problems = fmi_problems(description_folder(tmp_path, xml), "pid")
    found = {p.check: p.message for p in problems if p.check.startswith("fmi3.")}
    assert set(found) == {"fmi3.types", "fmi3.arrays", "fmi3.clocks"}, problems
    assert "ticks (output, Int64)" in found["fmi3.types"] and "blob (input, Binary)" in found["fmi3.types"]
    assert "spectrum (output)" in found["fmi3.arrays"]
    assert "tick" in found["fmi3.clocks"] and "sampled" in found["fmi3.clocks"]
    assert all(CHECKS[c].severity == "error" and CHECKS[c].affects_run for c in found)


def test_unused_capabilities_are_warnings_and_structural_parameters_are_not_set(tmp_path):
    xml = pid3(lambda x: x.replace('canGetAndSetFMUState="false"', 'canGetAndSetFMUState="false" hasEventMode="true" '
                                   'providesIntermediateUpdate="true"'))
    xml = add_variables(xml, '<UInt32 name="n" valueReference="20" causality="structuralParameter" '
                             'variability="fixed" start="4"/>')
    folder = description_folder(tmp_path, xml)
    problems = [p for p in fmi_problems(folder, "pid") if p.check.startswith("fmi3.")]
    assert [(p.check, p.severity) for p in problems] == [("fmi3.event-mode", "warning"),
                                                       ("fmi3.intermediate-update", "warning")]
    assert "providesIntermediateUpdate" in problems[1].message
    _, found = resolve_parameters(None, {"c": read_model_info(folder)}, ["c.n=8"])
    assert len(found) == 1 and "structural parameter" in found[0].message and "Configuration Mode" in found[0].message


def test_an_fmi3_fmu_without_co_simulation_is_refused(tmp_path):
    xml = pid3().replace("<CoSimulation", "<ModelExchange")
    with pytest.raises(ValueError, match="does not support co-simulation"):
        read_model_info(description_folder(tmp_path, xml))


# -- the C test FMUs as FMI 3.0, against fmpy -----------------------------------------------------
@pytest.fixture(scope="module")
def fmus3(tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("fmi3")
    built = {m: build_c_fmu3(m, out) for m in ("LinearTwoInertiaPlant", "PidController", "Counter",
                                                 "VanDerPolOscillator")}
    built.update({f"{m}.fmi2": build_c_fmu(m, out) for m in ("LinearTwoInertiaPlant", "PidController", "Counter")})
    built["EarlyReturn"] = build_c_fmu3("VanDerPolOscillator", out, name="EarlyReturn",
                                        defines=("FMI3_TEST_EARLY_RETURN",))
    built["Event"] = build_c_fmu3("VanDerPolOscillator", out, name="Event", defines=("FMI3_TEST_EVENT",))
    return built


@pytest.mark.integration
def test_fmpy_validates_the_fmi3_test_fmus(fmus3):
    from fmpy.validation import validate_fmu

    for name in ("LinearTwoInertiaPlant", "PidController", "Counter", "VanDerPolOscillator"):
        assert validate_fmu(str(fmus3[name])) == [], name
        assert fmi_problems(fmus3[name], name) == []


@pytest.mark.integration
@pytest.mark.parametrize("loop", LOOPS)
def test_the_van_der_pol_fmu_runs_as_in_fmpy(fmus3, loop):
    from fmpy import simulate_fmu as fmpy_simulate

    ref = fmpy_simulate(str(fmus3["VanDerPolOscillator"]), stop_time=5.0, output_interval=0.05,
                        start_values={"mu": 1.5, "x0": 1.0})
    r = simulate_fmu(fmus3["VanDerPolOscillator"], stop_time=5.0, step_size=0.05, parameters=["mu=1.5", "x0=1"],
                     loop=loop)
    assert r.loop == loop and len(r.data) == len(ref) == 101
    for name in ref.dtype.names:
        np.testing.assert_allclose(r.data[name], ref[name], rtol=0, atol=ATOL, err_msg=name)


@pytest.mark.integration
def test_the_plant_with_an_input_table_runs_as_in_fmpy(fmus3, tmp_path):
    """(an input table is stepped by the Python loop)"""
    from fmpy import simulate_fmu as fmpy_simulate

    table = tmp_path / "in.csv"
    table.write_text("time,u,T_d\n0,0,0\n0.5,20,0\n1,20,2\n2,-10,2\n")
    ref = fmpy_simulate(str(fmus3["LinearTwoInertiaPlant"]), stop_time=2.0, output_interval=0.01,
                        input=np.genfromtxt(table, delimiter=",", names=True))
    r = simulate_fmu(fmus3["LinearTwoInertiaPlant"], stop_time=2.0, step_size=0.01, input_file=table)
    assert len(r.data) == len(ref)
    for name in ref.dtype.names:  # interpolated at fmpy's float times: a few ulps of the input apart
        np.testing.assert_allclose(r.data[name], ref[name], rtol=1e-10, atol=ATOL, err_msg=name)


@pytest.mark.integration
@pytest.mark.parametrize("loop", LOOPS)
def test_terminate_simulation_ends_the_run_as_fmi2s_discard_does(fmus3, loop):
    from fmpy import simulate_fmu as fmpy_simulate

    ref = fmpy_simulate(str(fmus3["Counter"]))
    r3 = simulate_fmu(fmus3["Counter"], loop=loop)
    r2 = simulate_fmu(fmus3["Counter.fmi2"], loop=loop)
    assert r3.loop == loop
    np.testing.assert_array_equal(r3.data["counter"], ref["counter"])
    np.testing.assert_array_equal(r3.data, r2.data)
    assert (r3.end.component, r3.end.requested, r3.end.time) == ("Counter", 9.0, 9.0)
    assert "fmi3DoStep returned terminateSimulation = true" in str(r3.end)


@pytest.mark.integration
@pytest.mark.parametrize("loop", LOOPS)
@pytest.mark.parametrize("fmu, flag", [("EarlyReturn", "earlyReturn = true"),
                                       ("Event", "eventHandlingNeeded = true")])
def test_a_step_the_fmu_may_not_return_fails_naming_it(fmus3, loop, fmu, flag):
    with pytest.raises(SimulationError) as caught:
        simulate_fmu(fmus3[fmu], stop_time=1.0, step_size=0.1, loop=loop)
    message = str(caught.value)
    assert f"component 'VanDerPolOscillator' failed at t = 0.0 s (step): fmi3DoStep returned OK with {flag}" in message
    assert ("earlyReturnAllowed = false" if fmu == "EarlyReturn" else "eventModeUsed = false") in message


@pytest.mark.integration
@pytest.mark.parametrize("loop", LOOPS)
def test_an_fmi3_error_fails_the_run_through_the_one_status_rule(fmus3, loop):
    """The FMU's Error from a set before initialization and from a step, with its message."""
    plant = fmus3["LinearTwoInertiaPlant"]
    with pytest.raises(SimulationError, match=r"\(parameters\): fmi3SetFloat64 returned Error; last log message: "
                                              r"fmi3SetFloat64: J_m = -1: expected a value > 0"):
        simulate_fmu(plant, stop_time=1.0, step_size=0.5, parameters=["J_m=-1"], loop=loop)
    with pytest.raises(SimulationError, match=r"failed at t = 0.0 s \(step\): fmi3DoStep returned Error; last log "
                                              r"message: fmi3DoStep: communicationStepSize = 0.5 needs 500000000"):
        simulate_fmu(plant, stop_time=1.0, step_size=0.5, parameters=["h_max=1e-9"], loop=loop)


# -- systems: FMI 3.0 and FMI 2.0 components together ---------------------------------------------
def _swapped(ssp: Path, swaps: dict[str, Path], out: Path) -> Path:
    from dmservo_orchestrator.swap import swap_component

    src = ssp
    for i, (component, fmu) in enumerate(swaps.items()):
        dst = out.with_name(f"{out.stem}.{i}.ssp") if i < len(swaps) - 1 else out
        swap_component(src, component, fmu, dst)
        src = dst
    return out


@pytest.fixture(scope="module")
def systems(built_fmus, fmus3, tmp_path_factory) -> dict[str, Path]:
    """sine_facac with the C plant (FMI 2.0 / FMI 3.0), and with the C plant and C PID controller
    (both FMI 2.0 / both FMI 3.0); our scenario (FMI 2.0) in all."""
    ssp = next(iter(built_fmus.values())).parent.parent / "ssp" / "sine_facac_preloaded.ssp"
    out = tmp_path_factory.mktemp("fmi3-systems")
    return {
        "plant.fmi2": _swapped(ssp, {"plant": fmus3["LinearTwoInertiaPlant.fmi2"]}, out / "plant2.ssp"),
        "plant.fmi3": _swapped(ssp, {"plant": fmus3["LinearTwoInertiaPlant"]}, out / "plant3.ssp"),
        "both.fmi2": _swapped(ssp, {"plant": fmus3["LinearTwoInertiaPlant.fmi2"],
                                    "controller": fmus3["PidController.fmi2"]}, out / "both2.ssp"),
        "both.fmi3": _swapped(ssp, {"plant": fmus3["LinearTwoInertiaPlant"],
                                    "controller": fmus3["PidController"]}, out / "both3.ssp"),
    }


@pytest.mark.integration
@pytest.mark.skipif(not HAVE_NATIVE_WRAPPER, reason="needs the project's native FMI wrapper")
@pytest.mark.parametrize("which", ["plant", "both"])
@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_fmi3_components_run_as_their_fmi2_builds_in_a_system(systems, which, algorithm):
    assert system_problems(systems[f"{which}.fmi3"]) == []
    reference = simulate(systems[f"{which}.fmi2"], algorithm=algorithm, stop_time=3.0, loop="compiled")
    for loop in LOOPS:
        r = simulate(systems[f"{which}.fmi3"], algorithm=algorithm, stop_time=3.0, loop=loop)
        assert r.loop == loop and r.data.dtype.names == reference.data.dtype.names
        assert len(r.data) == len(reference.data) == 3001
        for name in reference.data.dtype.names:
            np.testing.assert_array_equal(r.data[name], reference.data[name], err_msg=f"{name}, {loop}")
    assert np.abs(r.data["plant.theta_m"]).max() > 0.5  # the loop moved the plant


@pytest.mark.integration
def test_an_fmi3_component_with_an_unsupported_output_is_refused_before_it_runs(fmus3, tmp_path):
    fmu = build_c_fmu3("VanDerPolOscillator", tmp_path, name="Int64Out", description=lambda xml: xml.replace(
        '<Float64 name="time"', '<Int64 name="ticks" valueReference="90" causality="output" '
                                'variability="discrete"/>\n    <Float64 name="time"').replace(
        "</ModelStructure>", '  <Output valueReference="90"/>\n  </ModelStructure>'))
    with pytest.raises(SystemStructureError, match=r"does not exchange FMI 3.0 variables of these types: ticks "
                                                   r"\(output, Int64\)") as caught:
        simulate_fmu(fmu, stop_time=1.0, step_size=0.1, accept_flawed_fmu=True)
    assert [p.check for p in caught.value.problems if p.severity == "error"] == ["fmi.model-structure", "fmi3.types"]


# -- the project's FMUs as FMI 3.0 (dmservo build's <build>/fmi3/): the catalogue's editions -------
def _columns(a, b, atol: float) -> None:
    assert a.dtype.names == b.dtype.names and len(a) == len(b)
    for name in a.dtype.names:
        np.testing.assert_allclose(a[name].astype(float), b[name].astype(float), rtol=0, atol=atol, err_msg=name)


@pytest.mark.integration
@pytest.mark.skipif(not HAVE_NATIVE_WRAPPER, reason="the FMI 3.0 editions need the project's native wrapper")
@pytest.mark.parametrize("name", ["sine_facac", "step_facac"])
def test_the_fmi3_and_mixed_editions_equal_the_fmi2_system(built_fmus, name):
    """Every recorded output within 1e-12 (rad, V, N.m: measured bit for bit), the whole run under
    Gauss-Seidel, 2 s under Jacobi, both loops; the editions are what the catalogue says."""
    from dmservo_ssp.catalogue import EDITIONS, editions

    ssp = next(iter(built_fmus.values())).parent.parent / "ssp"
    assert {e.name for n, e in editions() if n == name} == {"fmi3", "mixed"}
    for edition in EDITIONS.values():
        path = ssp / f"{name}.{edition.name}.ssp"
        assert system_problems(path) == []
        with zipfile.ZipFile(path) as z:  # the FMUs the catalogue names, in their FMI versions
            for component, model in (("scenario", "ServoScenario"), ("controller", "AcacController"),
                                     ("plant", "DualMotorPlant")):
                text = z.read(f"resources/{model}.fmu")
                version = "3.0" if component in edition.fmi3 else "2.0"
                inner = zipfile.ZipFile(io.BytesIO(text)).read("modelDescription.xml")
                assert f'fmiVersion="{version}"'.encode() in inner, (edition.name, component)
        for algorithm, stop in (("gauss-seidel", None), ("jacobi", 2.0)):
            reference = simulate(ssp / f"{name}.ssp", algorithm=algorithm, stop_time=stop)
            for loop in LOOPS:
                r = simulate(path, algorithm=algorithm, stop_time=stop, loop=loop)
                assert r.loop == loop
                _columns(r.data, reference.data, 1e-12)
