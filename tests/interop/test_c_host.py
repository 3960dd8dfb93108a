"""The FMUs in a C host with no Python: no libpython linked or preloaded, no PYTHONHOME/PYTHONPATH.

``tests/native_fmus/fmi2_host.c`` is such a host (compiled here with gcc, linked only against
libc/libdl): it dlopens the FMU's ``binaries/linux64/<model>.so``, instantiates, steps and frees
it. The FMU's loader (``fmus/common/native/fmi2_loader.c``) must then find a Python 3.11 by
itself (here: the one that built it, recorded in ``binaries/linux64/fmi2_python.txt``) and the
results must be the cross-check references (``<Model>_ref.csv``, made by fmpy in this Python
process) replayed from ``<Model>_in.csv`` at its ``StepSize``, within the cross-check band (ATOL,
RTOL). When no Python is found, or the one found lacks a package, the message says
what was searched or what is missing and the command to run.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description

from dmservo import __version__
from dmservo.build.native import find_fmi2_headers, find_libpython
from fmu_harness import HAVE_NATIVE_WRAPPER, unpack

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(not HAVE_NATIVE_WRAPPER, reason="the loader is part of the project's native binaries"),
    pytest.mark.skipif(find_libpython() is None, reason="this Python has no shared libpython to record"),
]

HOST_SOURCE = Path(__file__).resolve().parents[1] / "native_fmus" / "fmi2_host.c"
OURS = ("DualMotorPlant", "AcacController", "ServoScenario")
#: the cross-check band of tests/interop/test_compliance.py; measured 4.2e-12 rad in the plant's theta_m
#: (the reference ran with setupExperiment's tolerance given, the host gives none: the FMU's rtol
#: start value is the same 1e-8, but the integrator's first step differs in its last bits)
ATOL = RTOL = 1e-9
#: what a partner's shell may have that would make the test pass for the wrong reason
PYTHON_ENV = ("LD_PRELOAD", "PYTHONHOME", "PYTHONPATH", "DMSERVO_LIBPYTHON", "DMSERVO_PYTHON", "VIRTUAL_ENV")


@pytest.fixture(scope="module")
def host(tmp_path_factory) -> Path:
    exe = tmp_path_factory.mktemp("c-host") / "fmi2_host"
    r = subprocess.run(["gcc", "-O2", "-std=c99", "-Wall", "-Wextra", "-Werror", "-I", str(find_fmi2_headers()),
                        str(HOST_SOURCE), "-o", str(exe), "-ldl"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    ldd = subprocess.run(["ldd", str(exe)], capture_output=True, text=True).stdout
    assert "python" not in ldd, ldd  # nothing of Python in the host
    return exe


def bare_environment(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in PYTHON_ENV}
    env.update(extra)
    return env


@pytest.fixture(scope="module")
def cases(built_fmus, tmp_path_factory) -> dict[str, tuple[Path, Path]]:
    """{model: (unpacked cross-check FMU, its cross-check folder)}"""
    root = next(iter(built_fmus.values())).parent.parent / "cross-check"
    out = {}
    for model in OURS:
        folder = root / "fmus" / "2.0" / "cs" / "linux64" / "dmservo" / __version__ / model
        out[model] = (Path(unpack(folder / f"{model}.fmu", tmp_path_factory.mktemp(model))), folder)
    return out


def run_host(host: Path, fmu_dir: Path, model: str, step: float, n: int, inputs: np.ndarray | None,
             input_vrs: list[int], output_vrs: list[int], env: dict[str, str]) -> subprocess.CompletedProcess:
    guid = read_model_description(str(fmu_dir)).guid
    args = [str(host), str(fmu_dir / "binaries" / "linux64" / f"{model}.so"), (fmu_dir / "resources").as_uri(),
            guid, repr(step), str(n), str(len(input_vrs)), str(len(output_vrs)),
            *map(str, input_vrs), *map(str, output_vrs)]
    stdin = "" if inputs is None else "\n".join(" ".join(repr(float(x)) for x in row) for row in inputs) + "\n"
    return subprocess.run(args, input=stdin, capture_output=True, text=True, env=env, timeout=300)


@pytest.mark.parametrize("model", OURS)
def test_a_c_host_without_python_gets_the_reference_values(model, host, cases):
    from fmpy.util import read_csv, read_ref_opt_file

    fmu_dir, folder = cases[model]
    md = read_model_description(str(fmu_dir))
    vr = {v.name: v for v in md.modelVariables}
    opts = read_ref_opt_file(str(folder / f"{model}_ref.opt"))
    ref = read_csv(str(folder / f"{model}_ref.csv"))
    n = len(ref) - 1
    in_csv = folder / f"{model}_in.csv"
    inputs, input_names = None, []
    if in_csv.exists():
        table = read_csv(str(in_csv))  # one row per step: the values at t_k (dmservo/build/crosscheck.py)
        input_names = list(table.dtype.names[1:])
        inputs = np.column_stack([table[c] for c in input_names])[:n]
    outputs = [c for c in ref.dtype.names[1:] if vr[c].type == "Real"]
    r = run_host(host, fmu_dir, model, opts["StepSize"], n, inputs, [vr[c].valueReference for c in input_names],
                 [vr[c].valueReference for c in outputs], bare_environment())
    assert r.returncode == 0, r.stderr
    got = np.loadtxt(r.stdout.splitlines(), ndmin=2)
    assert got.shape == (n + 1, 1 + len(outputs))
    assert np.allclose(got[:, 0], ref["time"], rtol=0, atol=1e-12)
    for j, name in enumerate(outputs, start=1):
        diff = np.abs(got[:, j] - ref[name])
        assert (diff <= ATOL + RTOL * np.abs(ref[name])).all(), f"{model}.{name}: max |diff| {diff.max():.3g}"


def test_no_python_found_is_one_message_with_what_was_searched_and_what_to_install(host, cases, tmp_path):
    fmu_dir, _ = cases["ServoScenario"]
    missing = tmp_path / "nowhere" / "libpython3.11.so.1.0"
    r = run_host(host, fmu_dir, "ServoScenario", 0.01, 1, None, [], [],
                 bare_environment(DMSERVO_LIBPYTHON=str(missing)))
    assert r.returncode == 5, r.stderr  # fmi2Instantiate returned NULL
    assert "no usable Python (CPython 3.9 or newer, with its shared library) was found. Searched:" in r.stderr, r.stderr
    assert f"DMSERVO_LIBPYTHON: {missing}: no such file" in r.stderr, r.stderr
    assert "apt-get install libpython3.X for the python3.X installed" in r.stderr and "the FMU brings every package it needs" in r.stderr


def test_a_python_with_nothing_installed_runs_the_plant(host, cases, tmp_path):
    # a virtual environment of this Python with nothing installed, started by the loader (DMSERVO_PYTHON):
    # pythonfmu is shipped in the FMU's resources/, and the models need no package (no numpy)
    venv = tmp_path / "bare"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    fmu_dir, _ = cases["DualMotorPlant"]
    r = run_host(host, fmu_dir, "DualMotorPlant", 0.01, 10, np.full((10, 2), 5.0), [0, 1], [2],
                 bare_environment(DMSERVO_PYTHON=str(python)))
    assert r.returncode == 0, r.stderr
    rows = np.loadtxt(r.stdout.splitlines())
    assert rows.shape == (11, 2) and np.all(np.isfinite(rows)) and rows[-1, 1] != 0.0, r.stdout


