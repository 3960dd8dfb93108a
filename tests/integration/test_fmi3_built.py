"""FMI 3.0 co-simulation FMUs in the master, alone and in a system with FMI 2.0 ones.

On the built FMUs; the tests that build nothing are in ``tests/unit/test_fmi3.py``.
"""
from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
import pytest

from c_fmus import build_c_fmu, build_c_fmu3
from fmu_harness import HAVE_NATIVE_WRAPPER
from orchestrator import simulate, simulate_fmu, system_problems
from orchestrator.errors import SimulationError, SystemStructureError
from orchestrator.validation import fmi_problems

#: |dmservo - fmpy| allowed (as for the FMI 2.0 C FMUs): fmpy adds its time up in floats
ATOL = 1e-12


LOOPS = ("compiled", "python")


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
    from orchestrator.swap import swap_component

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
    from ssp.catalogue import EDITIONS, editions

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
