"""The FMI 3.0 editions in a C host with no Python (``tests/native_fmus/fmi3_host.c``, linked only against
libc/libdl): their loader (``fmus/common/native/fmi3_loader.c``, fmi2_loader.c's search) finds a Python by
itself and each cross-check case gives its ``_ref.csv`` (made by fmpy on the FMI 2.0 edition)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from test_c_host import ATOL, OURS, RTOL, bare_environment

from dmservo import __version__
from dmservo.build.native import find_fmi3_headers, find_libpython
from fmu_harness import HAVE_NATIVE_WRAPPER, unpack

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(not HAVE_NATIVE_WRAPPER, reason="the loader is part of the project's native binaries"),
    pytest.mark.skipif(find_libpython() is None, reason="this Python has no shared libpython to record"),
]

HOST_SOURCE = Path(__file__).resolve().parents[1] / "native_fmus" / "fmi3_host.c"


@pytest.fixture(scope="module")
def host(tmp_path_factory) -> Path:
    exe = tmp_path_factory.mktemp("c-host3") / "fmi3_host"
    r = subprocess.run(["gcc", "-O2", "-std=c99", "-Wall", "-Wextra", "-Werror", "-I", str(find_fmi3_headers()),
                        str(HOST_SOURCE), "-o", str(exe), "-ldl"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    ldd = subprocess.run(["ldd", str(exe)], capture_output=True, text=True).stdout
    assert "python" not in ldd, ldd
    return exe


@pytest.fixture(scope="module")
def cases(built_fmi3_fmus, tmp_path_factory) -> dict[str, tuple[Path, Path]]:
    """{model: (the unpacked FMI 3.0 FMU, the FMI 2.0 edition's cross-check folder)}"""
    root = next(iter(built_fmi3_fmus.values())).parent.parent / "cross-check"
    return {m: (Path(unpack(built_fmi3_fmus[m], tmp_path_factory.mktemp(m))),
                root / "fmus" / "2.0" / "cs" / "linux64" / "dmservo" / __version__ / m) for m in OURS}


def run_host(host, fmu_dir, model, step, n, inputs, input_vrs, output_vrs, env):
    token = read_model_description(str(fmu_dir)).guid
    args = [str(host), str(fmu_dir / "binaries" / "x86_64-linux" / f"{model}.so"), str(fmu_dir / "resources") + "/",
            token, repr(step), str(n), str(len(input_vrs)), str(len(output_vrs)), *map(str, input_vrs),
            *map(str, output_vrs)]
    stdin = "" if inputs is None else "\n".join(" ".join(repr(float(x)) for x in row) for row in inputs) + "\n"
    return subprocess.run(args, input=stdin, capture_output=True, text=True, env=env, timeout=300)


@pytest.mark.parametrize("model", OURS)
def test_a_c_host_without_python_gets_the_fmi2_reference_values(model, host, cases):
    from fmpy.util import read_csv, read_ref_opt_file

    fmu_dir, folder = cases[model]
    vr = {v.name: v for v in read_model_description(str(fmu_dir)).modelVariables}
    opts = read_ref_opt_file(str(folder / f"{model}_ref.opt"))
    ref = read_csv(str(folder / f"{model}_ref.csv"))
    n = len(ref) - 1
    inputs, names = None, []
    if (folder / f"{model}_in.csv").exists():
        table = read_csv(str(folder / f"{model}_in.csv"))
        names = list(table.dtype.names[1:])
        inputs = np.column_stack([table[c] for c in names])[:n]
    outputs = [c for c in ref.dtype.names[1:] if vr[c].type == "Float64"]
    r = run_host(host, fmu_dir, model, opts["StepSize"], n, inputs, [vr[c].valueReference for c in names],
                 [vr[c].valueReference for c in outputs], bare_environment())
    assert r.returncode == 0, r.stderr
    got = np.loadtxt(r.stdout.splitlines(), ndmin=2)
    assert got.shape == (n + 1, 1 + len(outputs))
    for j, name in enumerate(outputs, start=1):
        diff = np.abs(got[:, j] - ref[name])
        assert (diff <= ATOL + RTOL * np.abs(ref[name])).all(), f"{model}.{name}: max |diff| {diff.max():.3g}"


def test_no_python_found_is_one_message_with_what_was_searched(host, cases, tmp_path):
    fmu_dir, _ = cases["ServoScenario"]
    missing = tmp_path / "nowhere" / "libpython3.11.so.1.0"
    r = run_host(host, fmu_dir, "ServoScenario", 0.01, 1, None, [], [], bare_environment(DMSERVO_LIBPYTHON=str(missing)))
    assert r.returncode == 5, r.stderr
    assert "fmi3InstantiateCoSimulation: this FMU runs its model in Python" in r.stderr, r.stderr
    assert f"DMSERVO_LIBPYTHON: {missing}: no such file" in r.stderr, r.stderr


def test_a_python_with_nothing_installed_runs_the_plant(host, cases, tmp_path):
    venv = tmp_path / "bare"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    fmu_dir, _ = cases["DualMotorPlant"]
    r = run_host(host, fmu_dir, "DualMotorPlant", 0.01, 10, np.full((10, 2), 5.0), [0, 1], [2],
                 bare_environment(DMSERVO_PYTHON=str(venv / "bin" / "python")))
    assert r.returncode == 0, r.stderr
    rows = np.loadtxt(r.stdout.splitlines())
    assert rows.shape == (11, 2) and np.all(np.isfinite(rows)) and rows[-1, 1] != 0.0, r.stdout


def test_a_pythonhome_without_a_standard_library_is_an_error_not_the_hosts_end(host, cases, tmp_path):
    # both wrappers start Python through python_start.h, which checks the home before the stable
    # ABI's start (it would end the host with a fatal error)
    home = tmp_path / "no-python-here"
    home.mkdir()
    fmu_dir, _ = cases["ServoScenario"]
    r = run_host(host, fmu_dir, "ServoScenario", 0.01, 1, None, [], [], bare_environment(PYTHONHOME=str(home)))
    assert r.returncode == 5, r.stderr[-3000:]  # fmi3InstantiateCoSimulation returned NULL, the host lives on
    assert f"cannot start with PYTHONHOME={home}: its standard library is not there (no {home}/lib/python" \
        in r.stderr, r.stderr[-3000:]
