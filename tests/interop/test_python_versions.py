"""One build of the FMUs runs in every CPython from 3.9 on, compiled, with the reference's numbers.

The wrapper and the compiled models use only the stable ABI of CPython 3.9 (fmus/common/README.md,
"Any CPython 3.9 or newer"). Here, for each CPython 3.9 ... 3.13 this machine has
(``tests/python_versions.py``; a missing one is skipped with the reason):

* fmpy in a virtual environment of that Python, which holds fmpy and nothing of the project, runs
  each FMU's cross-check case (``<Model>_in.csv``, ``_ref.opt``, as ``tests/interop/test_compliance.py``
  replays it) within the cross-check band of ``<Model>_ref.csv`` (made by this Python at the build),
  with the compiled models in use: no fallback warning in the FMU's log, and the compiled libraries
  mapped into that process;
* the C host of ``tests/interop/test_c_host.py`` runs the plant with that version's libpython
  (``DMSERVO_LIBPYTHON``), started as a venv of that version (``DMSERVO_PYTHON``), whose
  site-packages come along.

And an older Python, or a Python host that lacks a package the FMU imports, gets fmi2Error naming
what was found and what is needed.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_c_host import bare_environment, cases, host, run_host  # noqa: F401  (fixtures)

import python_versions
from dmservo import __version__
from fmu_harness import HAVE_NATIVE_WRAPPER

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(not HAVE_NATIVE_WRAPPER, reason="the stable ABI is the project's native wrapper's"),
]

OURS = ("DualMotorPlant", "AcacController", "ServoScenario")
#: each FMU's compiled model (dmservo/build/aot.py), whose library must be mapped after its run
MODEL_LIBRARY = {"DualMotorPlant": "_kernel_aot", "AcacController": "_law_aot", "ServoScenario": "_signals_aot"}
#: the largest |difference| to <Model>_ref.csv allowed in fmpy (measured: 1.6e-10 N.m in the plant's
#: tau_2, of about 100 N.m, under fmpy 0.3.21, the newest for 3.9; 0 under the build's fmpy)
FMPY_ATOL = 1e-9
#: the C host's band (tests/interop/test_c_host.py): it sets up the experiment without a tolerance
ATOL = RTOL = 1e-9
SCRIPT = Path(__file__).resolve().parents[1] / "crosscheck_in_python.py"
#: the message of fmus.common.compiled.fmu_modules when a model runs as its source
FALLBACK = "runs as plain Python"


@pytest.fixture(scope="session")
def python_envs(tmp_path_factory) -> dict[str, Path | str]:
    """{version: the python of its fmpy environment, or why there is none}: made on first use."""
    return {}


def python_for(version: str, envs: dict, tmp_path_factory) -> Path:
    if version not in envs:
        found = python_versions.find(version)
        envs[version] = found if isinstance(found, str) else python_versions.environment(
            found, tmp_path_factory.mktemp("pythons"))
    if isinstance(envs[version], str):
        pytest.skip(envs[version])
    return envs[version]


@pytest.fixture(scope="module")
def cross_check_folder(built_fmus) -> Path:
    return next(iter(built_fmus.values())).parent.parent / "cross-check" / "fmus" / "2.0" / "cs" / "linux64" / \
        "dmservo" / __version__


def reference(folder: Path, model: str) -> np.ndarray:
    from fmpy.util import read_csv

    return read_csv(str(folder / model / f"{model}_ref.csv"))


@pytest.mark.parametrize("version", python_versions.VERSIONS)
def test_fmpy_under_each_python_gets_the_cross_check_references_compiled(version, python_envs, tmp_path_factory,
                                                                        cross_check_folder):
    python = python_for(version, python_envs, tmp_path_factory)
    r = subprocess.run([str(python), str(SCRIPT), str(cross_check_folder), *OURS], capture_output=True, text=True,
                       timeout=900, cwd=tmp_path_factory.mktemp("run"))
    assert r.returncode == 0, r.stderr[-4000:]
    out = json.loads(r.stdout.splitlines()[-1])
    assert out["python"].startswith(version + "."), out["python"]
    for model in OURS:
        got = out["models"][model]
        reference(cross_check_folder, model)  # the case has its reference (read, else an error)
        logged = [m for _, _, m in got["messages"]]
        assert not [m for m in logged if FALLBACK in m], logged
        for name, diff in got["max_abs_diff"].items():
            assert diff <= FMPY_ATOL, (version, model, name, diff)
        print(f"CPython {out['python']}: {model} max |diff| {max(got['max_abs_diff'].values()):.3g}, "
              f"simulate_fmu {got['seconds']:.3f} s")
    assert set(MODEL_LIBRARY.values()) | {"_values_aot"} <= set(out["compiled_models_mapped"]), out


@pytest.mark.parametrize("version", [v for v in python_versions.VERSIONS if v != f"{sys.version_info[0]}.{sys.version_info[1]}"])
def test_a_c_host_runs_the_plant_with_another_pythons_libpython(version, host, cases, tmp_path):
    found = python_versions.find(version)
    if isinstance(found, str):
        pytest.skip(found)
    libs = sorted((found.executable.parent.parent / "lib").glob(f"libpython{version}.so.1.0"))
    if not libs:
        pytest.skip(f"CPython {found.full_version} at {found.executable} has no shared libpython{version}.so.1.0 "
                    "(built without --enable-shared)")
    from fmpy import read_model_description
    from fmpy.util import read_csv, read_ref_opt_file

    # started as a venv of that version (Py_SetProgramName): its site-packages must come along, which
    # a .pth file there proves by running
    venv = tmp_path / f"venv{version}"
    subprocess.run([str(found.executable), "-m", "venv", "--without-pip", str(venv)], check=True, timeout=300)
    marker = tmp_path / "site-packages-ran"
    (venv / "lib" / f"python{version}" / "site-packages" / "marker.pth").write_text(
        f"import os; open({str(marker)!r}, 'w').close()\n")
    fmu_dir, folder = cases["DualMotorPlant"]
    md = read_model_description(str(fmu_dir))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    ref = read_csv(str(folder / "DualMotorPlant_ref.csv"))
    table = read_csv(str(folder / "DualMotorPlant_in.csv"))
    opts = read_ref_opt_file(str(folder / "DualMotorPlant_ref.opt"))
    n = len(ref) - 1
    outputs = list(ref.dtype.names[1:])
    r = run_host(host, fmu_dir, "DualMotorPlant", opts["StepSize"], n,
                 np.column_stack([table["u"], table["T_d"]])[:n], [vr["u"], vr["T_d"]], [vr[c] for c in outputs],
                 bare_environment(DMSERVO_LIBPYTHON=str(libs[0]), DMSERVO_PYTHON=str(venv / "bin" / "python"),
                                  FMI2_HOST_LOGGING_ON="1"))
    assert r.returncode == 0, r.stderr[-4000:]
    assert marker.exists(), "the venv's site-packages were not processed"
    assert f"loaded Python {found.full_version} from {libs[0]} (DMSERVO_LIBPYTHON)" in r.stderr, r.stderr[-2000:]
    assert FALLBACK not in r.stderr, r.stderr[-2000:]
    got = np.loadtxt(r.stdout.splitlines(), ndmin=2)
    for j, name in enumerate(outputs, start=1):
        diff = np.abs(got[:, j] - ref[name])
        assert (diff <= ATOL + RTOL * np.abs(ref[name])).all(), f"{version} {name}: max |diff| {diff.max():.3g}"


def test_the_loaders_search_takes_the_newest_python_when_the_builds_is_not_recorded(host, cases, tmp_path):
    """With no record of the build's Python, of all the python3.X on PATH the newest is loaded."""
    found = {v: python_versions.find(v) for v in python_versions.VERSIONS}
    shared = {v: i for v, i in found.items() if not isinstance(i, str)
              and (i.executable.parent.parent / "lib" / f"libpython{v}.so.1.0").is_file()}
    if len(shared) < 2:
        pytest.skip(f"fewer than two CPythons with a shared libpython here: {sorted(shared)}")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for v, i in shared.items():
        (bin_dir / f"python{v}").symlink_to(i.executable)
    newest = max(shared, key=lambda v: int(v.split(".")[1]))
    fmu_dir = tmp_path / "ServoScenario"
    shutil.copytree(cases["ServoScenario"][0], fmu_dir)
    (fmu_dir / "binaries" / "linux64" / "fmi2_python.txt").unlink()
    r = run_host(host, fmu_dir, "ServoScenario", 0.01, 3, None, [], [0],
                 bare_environment(PATH=str(bin_dir), FMI2_HOST_LOGGING_ON="1"))
    assert r.returncode == 0, r.stderr[-3000:]
    assert f"loaded Python {shared[newest].full_version} from " in r.stderr, r.stderr[-3000:]
    assert f"({bin_dir / f'python{newest}'})" in r.stderr, r.stderr[-3000:]


# fmi2Instantiate by ctypes alone (no fmpy in an old Python). The logger is variadic and the project's
# binaries log a format with one "%s" and its text: on x86-64 the first variadic pointer comes as a
# sixth argument (read only when the format has it).
_INSTANTIATE = """
import ctypes, sys
lib = ctypes.CDLL(sys.argv[1])
LOGGER = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                          ctypes.c_void_p)
class Callbacks(ctypes.Structure):
    _fields_ = [("logger", LOGGER), ("allocate", ctypes.c_void_p), ("free", ctypes.c_void_p),
                ("step_finished", ctypes.c_void_p), ("env", ctypes.c_void_p)]
def log(env, name, status, category, message, text):
    if message.count(b"%s") == 1 and b"%" not in message.replace(b"%s", b""):
        message = message.replace(b"%s", ctypes.string_at(text))
    print("status %d: %s" % (status, message.decode()))
callbacks = Callbacks(LOGGER(log), None, None, None, None)
lib.fmi2Instantiate.restype = ctypes.c_void_p
lib.fmi2Instantiate.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                                ctypes.POINTER(Callbacks), ctypes.c_int, ctypes.c_int]
c = lib.fmi2Instantiate(b"i", 1, sys.argv[2].encode(), sys.argv[3].encode(), ctypes.byref(callbacks), 0, 0)
print("instance" if c else "NULL")
"""


def _instantiate_in(python: Path, fmu_dir: Path, cwd: Path) -> subprocess.CompletedProcess:
    from fmpy import read_model_description

    md = read_model_description(str(fmu_dir))
    binary = fmu_dir / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    return subprocess.run([str(python), "-c", _INSTANTIATE, str(binary), md.guid, (fmu_dir / "resources").as_uri()],
                          capture_output=True, text=True, timeout=300, cwd=cwd, env=bare_environment())


def test_a_python_older_than_3_9_is_refused_with_both_versions(cases, tmp_path):
    old = python_versions.find("3.8")
    if isinstance(old, str):
        pytest.skip(old)
    r = _instantiate_in(old.executable, cases["ServoScenario"][0], tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[-1] == "NULL", r.stdout
    assert (f"status 3: fmi2Instantiate: this FMU runs its model in the Python of the importing process, which is "
            f"Python {old.full_version}, not CPython 3.9 or newer (the FMU's binaries use the stable ABI of CPython "
            "3.9): run it from a Python 3.9 or newer") in r.stdout, r.stdout


@pytest.mark.parametrize("version", ["3.9", "3.13"])
def test_a_host_python_without_pythonfmu_is_told_the_package_and_the_command(version, cases, tmp_path):
    # pythonfmu is shipped in each FMU's resources/: an FMU without it (as a partner might trim one)
    # needs it from the host's Python, here one that has only fmpy's packages
    found = python_versions.find(version)
    if isinstance(found, str):
        pytest.skip(found)
    fmu_dir = tmp_path / "ServoScenario"
    shutil.copytree(cases["ServoScenario"][0], fmu_dir)
    shutil.rmtree(fmu_dir / "resources" / "pythonfmu")
    r = _instantiate_in(found.executable, fmu_dir, tmp_path)
    assert r.stdout.splitlines()[-1] == "NULL", r.stdout + r.stderr
    assert (f"status 3: fmi2Instantiate: cannot create the Python slave ServoScenario from {fmu_dir / 'resources'}: "
            "ModuleNotFoundError: the FMU ServoScenario needs the Python package pythonfmu, missing from the Python "
            f"that runs it: {found.executable} (Python {found.full_version}") in r.stdout, r.stdout
    assert f"Install with: {found.executable} -m pip install pythonfmu==0.7.0" in r.stdout, r.stdout


def test_a_pythonhome_without_a_standard_library_is_an_error_not_the_hosts_end(host, cases, tmp_path):
    # the stable ABI's start (Py_InitializeEx) cannot fail gracefully: Python would end the host with a
    # fatal error, so the wrapper checks the home first
    home = tmp_path / "no-python-here"
    home.mkdir()
    r = run_host(host, cases["ServoScenario"][0], "ServoScenario", 0.01, 1, None, [], [0],
                 bare_environment(PYTHONHOME=str(home)))
    assert r.returncode == 5, r.stderr[-3000:]  # fmi2Instantiate returned NULL, the host lives on
    assert f"cannot start with PYTHONHOME={home}: its standard library is not there (no {home}/lib/python" \
        in r.stderr, r.stderr[-3000:]
