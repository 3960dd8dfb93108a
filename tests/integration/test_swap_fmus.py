"""A plant and a controller from "another generator": native C FMUs in place of ours in sine_facac.

``tests/native_fmus`` holds a linear two-inertia plant and a plain PID controller written in C
against the FMI 2.0 headers fmpy ships (built by gcc in the test, ``c_fmus.py``); each honours its
side of ``fmus/INTERFACE.md`` and nothing more. The SSP is copied with one FMU swapped by
``dmservo swap`` (``orchestrator.swap``):

* plant: only the component's ``source`` changes (and the FMU file in ``resources/``), because
  the SSD declares exactly the interface's connectors for the plant and binds no parameter of it;
* controller: the source changes and the SSD entries that belong to the ACAC FMU, not to the
  interface, are dropped: its diagnostic output connectors (f1_hat ... u_f, saturated, n_samples,
  unconnected) and its ``feedforward`` parameter (``Ts`` stays: the PID has one).

The other FMUs (bytes) and the master are the same; the loop tracks the paper's reference
sin(2 pi t) + sin(0.5 pi t) through the 8 N.m disturbance at 5 s.
"""
from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest
from lxml import etree

from c_fmus import build_c_fmu
from ecos_host import require
from fmu_harness import HAVE_NATIVE_WRAPPER
from orchestrator import simulate
from orchestrator.swap import swap_component

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(not HAVE_NATIVE_WRAPPER, reason="needs the project's native FMI wrapper (pythonfmu's stock "
                       "binary aborts a process that loaded two of its FMUs)"),
]

SSD = "{http://ssp-standard.org/SSP1/SystemStructureDescription}"
#: tracking bounds after the first second (rad); measured: C plant + FACAC rms 0.0073, max 0.0138;
#: our plant + C PID rms 0.044, max 0.068 (a PID without feedforward lags the 1 Hz sine), on
#: sine_facac_preloaded: in the default regime the gears open and the PID, tuned for the
#: preloaded plant, reaches 0.29 rad after the disturbance
PLANT_SWAP_RMS, PLANT_SWAP_MAX = 0.02, 0.04
PID_RMS, PID_MAX = 0.08, 0.12
ATOL = RTOL = 1e-9


@pytest.fixture(scope="module")
def ssp(built_fmus) -> Path:
    return next(iter(built_fmus.values())).parent.parent / "ssp" / "sine_facac.ssp"


@pytest.fixture(scope="module")
def ssp_preloaded(built_fmus) -> Path:
    return next(iter(built_fmus.values())).parent.parent / "ssp" / "sine_facac_preloaded.ssp"


@pytest.fixture(scope="module")
def c_fmus(tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("c-fmus")
    return {m: build_c_fmu(m, out) for m in ("LinearTwoInertiaPlant", "PidController")}


def swap(ssp: Path, component: str, fmu: Path, out: Path) -> list[str]:
    """Copy ``ssp`` to ``out`` with ``component`` running ``fmu``; return the SSD entries dropped
    because the new FMU has no such variable (connectors, parameter values)."""
    plan = swap_component(ssp, component, fmu, out).plan
    assert plan.added_connectors == {} and plan.notes == []  # the C FMUs declare their units
    return plan.dropped_connectors + plan.dropped_parameters


def tracking(data, t_from: float = 1.0) -> tuple[float, float]:
    e = (data["plant.theta_m"] - data["scenario.theta_ref"])[data["time"] > t_from]
    return float(np.sqrt(np.mean(e**2))), float(np.abs(e).max())


def entries(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as z:
        return {i.filename: z.read(i) for i in z.infolist()}


@pytest.fixture(scope="module")
def plant_swapped(ssp, c_fmus, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("swap") / "sine_facac_linear_plant.ssp"
    assert swap(ssp, "plant", c_fmus["LinearTwoInertiaPlant"], out) == []
    return out


def test_the_plant_swap_changes_only_the_source(ssp, plant_swapped):
    old, new = entries(ssp), entries(plant_swapped)
    assert set(old) - set(new) == {"resources/DualMotorPlant.fmu"}
    assert set(new) - set(old) == {"resources/LinearTwoInertiaPlant.fmu"}
    for name in set(old) & set(new) - {"SystemStructure.ssd"}:
        assert old[name] == new[name], f"{name} changed"  # the controller and scenario FMUs are the same bytes
    original = etree.fromstring(old["SystemStructure.ssd"])
    next(c for c in original.iter(f"{SSD}Component") if c.get("name") == "plant").set(
        "source", "resources/LinearTwoInertiaPlant.fmu")
    assert etree.tostring(original, method="c14n") == etree.tostring(etree.fromstring(new["SystemStructure.ssd"]),
                                                                    method="c14n")


def test_the_master_checks_the_swapped_system_and_finds_no_problem(plant_swapped):
    from orchestrator.errors import errors_of
    from orchestrator.system import system_problems

    assert errors_of(system_problems(plant_swapped)) == []  # units, connectors, causalities all match


def test_sine_facac_tracks_with_the_c_plant(plant_swapped):
    d = simulate(plant_swapped).data  # the master's default (Gauss-Seidel), unchanged
    rms, worst = tracking(d)
    assert rms < PLANT_SWAP_RMS and worst < PLANT_SWAP_MAX, (rms, worst)
    assert tracking(d, 5.5)[1] < PLANT_SWAP_MAX  # after the 8 N.m disturbance
    assert np.isfinite(d["controller.u"]).all() and np.abs(d["controller.u"]).max() <= 50.0 + 1e-9
    # the C plant's two drive shafts move together (no backlash): its outputs are what it says
    assert np.array_equal(d["plant.theta_1"], d["plant.theta_2"]) and np.array_equal(d["plant.tau_1"], d["plant.tau_2"])


def test_the_c_plant_system_runs_in_libcosim_as_in_the_master(plant_swapped):
    require("libcosimpy")  # skips without it (fails in CI)
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    ours = simulate(plant_swapped, algorithm="jacobi").data
    execution = CosimExecution.from_ssp_file(str(plant_swapped))
    observer = CosimObserver.create_time_series(buffer_size=len(ours) + 10)
    execution.add_observer(observer)
    # libcosim keeps time series of Reals and Integers only (tests/interop/test_other_tools.py): the
    # controller's Boolean saturated is left out
    kinds = {CosimVariableType.REAL.value: observer.time_series_real_samples,
             CosimVariableType.INTEGER.value: observer.time_series_integer_samples}
    refs, booleans = {}, []
    for info in execution.slave_infos():
        for v in execution.slave_variables(info.index):
            name = f"{info.name.decode()}.{v.name.decode()}"
            if name in ours.dtype.names and v.type in kinds:
                observer.start_time_series(info.index, v.reference, CosimVariableType(v.type))
                refs[name] = (info.index, v.reference, kinds[v.type])
            elif name in ours.dtype.names:
                booleans.append(name)
    assert booleans == ["controller.saturated"] and len(refs) == len(ours.dtype.names) - 2  # and time
    assert execution.simulate_until(10 * 10**9)
    worst = 0.0
    for name, (index, vr, samples) in refs.items():
        _t, _s, values = samples(index, vr, from_step=1, sample_count=len(ours) - 1)
        ref = ours[name][1:]
        diff = np.abs(np.array(values) - ref)
        assert (diff <= ATOL + RTOL * np.abs(ref)).all(), f"{name}: max |diff| {diff.max():.3g}"
        worst = max(worst, float(diff.max()))
    print(f"C plant in libcosim: max |libcosim - dmservo jacobi| = {worst:.3g}")  # measured 0


def test_sine_facac_tracks_with_the_c_pid_controller(ssp_preloaded, c_fmus, tmp_path):
    ssp = ssp_preloaded
    out = tmp_path / "sine_facac_pid.ssp"
    dropped = swap(ssp, "controller", c_fmus["PidController"], out)
    assert sorted(dropped) == sorted(["f1_hat", "f2_hat", "g0_hat", "g1_hat", "u_gs", "u_i", "u_f", "saturated",
                                      "n_samples", "feedforward"])
    assert entries(out)["resources/DualMotorPlant.fmu"] == entries(ssp)["resources/DualMotorPlant.fmu"]
    d = simulate(out).data
    rms, worst = tracking(d)
    assert rms < PID_RMS and worst < PID_MAX, (rms, worst)
    assert tracking(d, 5.5)[1] < PID_MAX
    u = d["controller.u"]
    assert np.isfinite(u).all() and np.abs(u).max() <= 50.0 + 1e-9
    # the PID's u is discrete: the master passes u(k) on at once, so the plant integrates
    # [t_k, t_k + Ts] with u(k). A row at t holds the value held over the step that ended at t,
    # so u(k) first shows in the row t_k + 1 ms, and changes nowhere else.
    changes = np.flatnonzero(np.diff(u)) + 1
    k = (d["time"][changes] - 0.001) / 0.01
    assert len(changes) > 900 and np.allclose(k, np.round(k), rtol=0, atol=1e-6)
