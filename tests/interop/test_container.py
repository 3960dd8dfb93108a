"""The whole closed loop as one FMU: sine_facac packed by fmucontainer (``dmservo/build/container.py``).

A tool that imports a single FMU runs the paper's scenario from it: fmpy (``simulate_fmu``, at the
container's 1 ms and at a 10 ms host step) and the ``ecos`` program (a C++ host). Inside, the
container couples the three FMUs by Jacobi at its internal 1 ms step (fmucontainer's parallel
mode: every FMU gets the outputs all had at the step's start), with time counted as start + n*h.
That is ``dmservo simulate --algorithm jacobi``; agreement: |y - y_ref| <= ATOL + RTOL*|y_ref| at
every row (a host step of 10 ms: every 10th row), measured 2.2e-10 (controller.u), from the
time t_n = n*0.001 against our (n*10^6 ns)/1e9, which differ in the last bit.
"""
from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description

import ecos_host
from fmu_harness import HAVE_NATIVE_WRAPPER
from orchestrator import simulate
from ssp.catalogue import system

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(not HAVE_NATIVE_WRAPPER, reason="needs the project's native FMI wrapper (pythonfmu's stock "
                       "binary aborts a process that loaded two of its FMUs)"),
]

ATOL = RTOL = 1e-9
TRACKING_BOUND = 0.25  # rad after 1 s, as for the master's Jacobi run (measured 0.1732, default regime)


@pytest.fixture(scope="module")
def ssp(built_fmus) -> Path:
    ecos_host.require("fmu_manipulation_toolbox")  # skips without it (fails in CI)
    return next(iter(built_fmus.values())).parent.parent / "ssp" / "sine_facac.ssp"


@pytest.fixture(scope="module")
def container(ssp, tmp_path_factory) -> Path:
    """``dmservo container SSP -o OUT``, as the README says."""
    out = tmp_path_factory.mktemp("container") / "sine_facac.fmu"
    r = subprocess.run([sys.executable, "-m", "dmservo.cli", "container", str(ssp), "-o", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.strip() == str(out)
    return out


@pytest.fixture(scope="module")
def jacobi(ssp):
    return simulate(ssp, algorithm="jacobi").data


def outputs_of(ssp: Path) -> list[str]:
    from orchestrator.archive import unpacked_ssp
    from orchestrator.structure import read_system_structure

    with unpacked_ssp(ssp) as ssd:
        structure, _ = read_system_structure(ssd)
    return [f"{c.name}.{k.name}" for c in structure.components for k in c.connectors.values() if k.kind == "output"]


def test_the_container_is_one_valid_fmu_with_the_systems_outputs(container, ssp):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(container)) == []
    r = subprocess.run([sys.executable, "-m", "fmu_manipulation_toolbox.cli.fmutool", "-input", str(container),
                        "-check"], capture_output=True, text=True, timeout=120)
    assert "compliant with FMI-2.0" in r.stdout + r.stderr and "No semantic error" in r.stdout + r.stderr
    md = read_model_description(str(container))
    assert md.coSimulation is not None
    assert sorted(v.name for v in md.modelVariables if v.causality == "output") == sorted(outputs_of(ssp))
    assert not [v for v in md.modelVariables if v.causality == "input"]  # closed loop: nothing to feed
    e, s = md.defaultExperiment, system(ssp.stem)
    assert (float(e.startTime), float(e.stopTime), float(e.stepSize)) == (0.0, s.stop_time, s.base_step)
    with zipfile.ZipFile(container) as z:
        txt = z.read("resources/container.txt").decode()
    flags = txt.splitlines()[2]  # "<MT> <Profiling> <Sequential>"
    assert flags.split() == ["0", "0", "0"], "expected the parallel (Jacobi), single-thread mode"


def compare(result, jacobi, every: int, columns: list[str]) -> float:
    ref = jacobi[::every]
    assert len(result) == len(ref) and np.abs(result["time"] - ref["time"]).max() < 1e-9
    worst = 0.0
    for name in columns:
        # the Integer and Boolean outputs (controller.n_samples, saturated) compare as numbers too
        got, want = np.asarray(result[name], dtype=float), np.asarray(ref[name], dtype=float)
        diff = np.abs(got - want)
        bad = diff > ATOL + RTOL * np.abs(want)
        assert not bad.any(), f"{name}: {bad.sum()} rows differ, max {diff.max():.3g}"
        worst = max(worst, float(diff.max()))
    return worst


@pytest.mark.parametrize("host_step", [0.001, 0.01])
def test_fmpy_runs_the_container_as_dmservo_jacobi(container, jacobi, ssp, host_step):
    from fmpy import simulate_fmu

    result = simulate_fmu(str(container), output_interval=host_step)  # 0..10 s from its DefaultExperiment
    worst = compare(result, jacobi, round(host_step / 0.001), outputs_of(ssp))
    print(f"container in fmpy, host step {host_step} s: max |container - dmservo jacobi| = {worst:.3g}")
    e = (result["plant.theta_m"] - result["scenario.theta_ref"])[result["time"] > 1.0]
    assert np.abs(e).max() < TRACKING_BOUND  # the paper's scenario, tracked


def test_the_ecos_program_runs_the_container(container, jacobi, ssp, tmp_path):
    ecos = ecos_host.ecos_binaries(tmp_path / "bin")  # skips without ecospy (fails in CI)
    lib = ecos_host.libpython()
    if lib is None:
        pytest.skip("this Python has no shared libpython: a C host cannot load pythonfmu FMUs")
    columns = outputs_of(ssp)
    # ecos names the single FMU's instance "instance"; log only the system's outputs
    config = ecos_host.csv_config(tmp_path / "csv_config.xml", {"instance": columns})
    r = subprocess.run([str(ecos), "simulate", "--path", str(container), "--stepSize", "0.01", "--stopTime", "10",
                        "--csvConfig", str(config), "--logLevel", "warn"], cwd=tmp_path, capture_output=True,
                       text=True, timeout=300,
                       env=ecos_host.host_environment(lib, ecos_host.precision_shim(tmp_path / "shim")))
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    got = ecos_host.read_ecos_csv(tmp_path / f"{container.stem}.csv")
    result = np.zeros(len(got["time"]), dtype=[("time", float)] + [(c, float) for c in columns])
    result["time"] = got["iterations"] * 0.01
    for c in columns:
        result[c] = got[f"instance.{c}"]
    worst = compare(result, jacobi, 10, columns)
    print(f"container in ecos, host step 0.01 s: max |container - dmservo jacobi| = {worst:.3g}")
