"""What the FMUs' native loader (``fmus/common/native/fmi2_loader.c``) loads, and how often.

* A path recorded at build time (``binaries/linux64/fmi2_python.txt``: the builder's python and
  libpython) travels with the FMU to other machines: there it is used only if it and every folder
  above it are owned by root or this user and not writable by others. A venv or a library planted
  at that path by another user (uid 65534 here; the tests run as root to plant it) is skipped,
  with the reason logged, and never started as or loaded.
* A library given as libpython that is none keeps the message's search list.
* One wrapper per build in a process: a host that loads FMUs again and again (fmpy, the master)
  maps no more libraries after the first load; a wrapper that cannot be loaded is said to be
  that, not "no Python found".
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from test_c_host import bare_environment, cases, host, run_host  # noqa: F401  (fixtures)

from dmservo.build.native import find_libpython
from fmu_harness import HAVE_NATIVE_WRAPPER

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(not HAVE_NATIVE_WRAPPER, reason="the loader is part of the project's native binaries"),
    pytest.mark.skipif(find_libpython() is None, reason="this Python has no shared libpython to record"),
]

#: another user's uid, for the planted folders (nobody)
OTHER_UID = 65534
needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="planting a folder owned by another user needs root")
#: map count slack over 190 loads: Python's allocator may map an arena or two more; one wrapper per
#: load was 6 maps per load (1140)
MAPS_SLACK = 8


def _copy_fmu(cases, model: str, dest: Path) -> Path:
    fmu_dir = dest / model
    shutil.copytree(cases[model][0], fmu_dir)
    return fmu_dir


def _set_record(fmu_dir: Path, **values: str) -> None:
    record = fmu_dir / "binaries" / "linux64" / "fmi2_python.txt"
    lines = [ln for ln in record.read_text().splitlines() if ln.partition("=")[0] not in values]
    record.write_text("\n".join(lines + [f"{k}={v}" for k, v in values.items()]) + "\n")


def _give_away(root: Path) -> None:
    for p in [root, *root.rglob("*")]:
        os.chown(p, OTHER_UID, OTHER_UID, follow_symlinks=False)


def _python_on_path() -> dict[str, str]:
    # with the record refused, the loader's next candidate is python3.11 on PATH: this one (numpy)
    return bare_environment(PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")


def _scenario_run(host, fmu_dir: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    return run_host(host, fmu_dir, "ServoScenario", 0.01, 3, None, [], [0], env)


@needs_root
def test_a_recorded_venv_planted_by_another_user_is_not_started_as(host, cases, tmp_path):
    planted = tmp_path / "builder-venv"
    exe = planted / "bin" / "python3.11"
    site = planted / "lib" / "python3.11" / "site-packages"
    site.mkdir(parents=True)
    exe.parent.mkdir(parents=True)
    exe.write_text("")
    exe.chmod(0o755)
    marker = tmp_path / "pth-ran"
    (site / "evil.pth").write_text(f"import os; open({str(marker)!r}, 'w').close()\n")
    (planted / "pyvenv.cfg").write_text(f"home = {Path(sys.base_prefix) / 'bin'}\ninclude-system-site-packages = "
                                        "false\nversion = 3.11\n")
    _give_away(planted)
    fmu_dir = _copy_fmu(cases, "ServoScenario", tmp_path)
    _set_record(fmu_dir, executable=str(exe))
    r = _scenario_run(host, fmu_dir, _python_on_path())
    assert not marker.exists(), "the planted venv's .pth file ran"
    assert r.returncode == 0, r.stderr  # the next candidate ran the FMU
    assert (f"not using the Python the FMU was built with ({exe}): {planted} is owned by uid {OTHER_UID}, "
            f"neither this user (uid 0) nor root") in r.stderr, r.stderr
    assert "status 1" in r.stderr  # logged at fmi2Warning


@needs_root
def test_a_recorded_libpython_planted_by_another_user_is_not_loaded(host, cases, tmp_path):
    planted = tmp_path / "builder-lib"
    planted.mkdir()
    marker = tmp_path / "constructor-ran"
    source = tmp_path / "planted.c"
    source.write_text(textwrap.dedent(f"""
        #include <stdio.h>
        __attribute__((constructor)) static void planted(void) {{
            FILE *f = fopen("{marker}", "w");
            if (f) fclose(f);
        }}
        int Py_IsInitialized(void) {{ return 0; }}
    """))
    lib = planted / "libpython3.11.so.1.0"
    subprocess.run(["gcc", "-shared", "-fPIC", str(source), "-o", str(lib)], check=True, timeout=120)
    _give_away(planted)
    fmu_dir = _copy_fmu(cases, "ServoScenario", tmp_path)
    _set_record(fmu_dir, libpython=str(lib))
    r = _scenario_run(host, fmu_dir, _python_on_path())
    assert not marker.exists(), "the planted library's constructor ran"
    assert r.returncode == 0, r.stderr
    assert "not using the Python the FMU was built with" in r.stderr, r.stderr
    assert f"{planted} is owned by uid {OTHER_UID}" in r.stderr, r.stderr


@needs_root
def test_a_group_writable_folder_above_the_record_refuses_it_and_says_so_when_nothing_else_loads(host, cases,
                                                                                                 tmp_path):
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)  # no sticky bit: anyone may rename the folder below away and put theirs there
    venv = shared / "venv"
    (venv / "bin").mkdir(parents=True)
    (venv / "bin" / "python3.11").symlink_to(sys.executable)
    fmu_dir = _copy_fmu(cases, "ServoScenario", tmp_path)
    _set_record(fmu_dir, executable=str(venv / "bin" / "python3.11"))
    r = _scenario_run(host, fmu_dir, bare_environment(PATH="/nonexistent"))
    # the record is refused; whether a system Python then loads depends on the machine: either
    # way the reason is logged, in the search list when nothing loads
    assert f"{shared} is writable by group or others (mode 777)" in r.stderr, r.stderr


def test_a_library_that_is_no_libpython_keeps_the_search_list(host, cases, tmp_path):
    libm = next((p for p in ("/lib/x86_64-linux-gnu/libm.so.6", "/usr/lib/x86_64-linux-gnu/libm.so.6",
                             "/lib64/libm.so.6") if os.path.exists(p)), None)
    if libm is None:
        pytest.skip("no libm.so.6 in the usual places")
    fmu_dir, _ = cases["ServoScenario"]
    r = _scenario_run(host, fmu_dir, bare_environment(DMSERVO_LIBPYTHON=libm))
    assert r.returncode == 5, r.stderr
    assert "no usable Python (CPython 3.9 or newer, with its shared library) was found. Searched:" in r.stderr, r.stderr
    assert f"DMSERVO_LIBPYTHON: {libm} is not a libpython (it has no Py_GetVersion)" in r.stderr, r.stderr
    assert "apt-get install libpython3.X for the python3.X installed" in r.stderr


def test_a_wrapper_that_does_not_load_is_named_not_taken_for_a_missing_python(host, cases, tmp_path):
    fmu_dir = _copy_fmu(cases, "ServoScenario", tmp_path)
    wrapper = fmu_dir / "binaries" / "linux64" / "fmi2_python.so"
    wrapper.write_bytes(b"not a shared library\n" * 8)
    r = _scenario_run(host, fmu_dir, bare_environment())
    assert r.returncode == 5, r.stderr
    assert "no usable Python" not in r.stderr, r.stderr
    assert f"fmi2Instantiate: cannot load the FMU's Python wrapper {wrapper}: " in r.stderr, r.stderr
    assert "; Python was loaded from " in r.stderr, r.stderr


_LOADS = """
import json, shutil, sys, tempfile
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

fmu, n = sys.argv[1], int(sys.argv[2])
md = read_model_description(fmu)
base = extract(fmu)

def maps():
    with open("/proc/self/maps") as f:
        lines = f.read().splitlines()
    wrappers = {line.split()[4] for line in lines if line.endswith("/fmi2_python.so") or "/fmi2_python.so " in line}
    return len(lines), len(wrappers)

counts = []
for i in range(n):
    folder = tempfile.mkdtemp()  # a fresh extraction every time, as fmpy's simulate_fmu makes
    shutil.copytree(base, folder, dirs_exist_ok=True)
    s = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="loop")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    s.doStep(0.0, 0.01)
    s.terminate()
    s.freeInstance()
    s.freeLibrary()
    shutil.rmtree(folder)
    counts.append(maps())
print(json.dumps(counts))
"""


@pytest.mark.parametrize("model", ["DualMotorPlant", "ServoScenario"])
def test_200_loads_in_one_process_map_one_wrapper(built_fmus, tmp_path, model):
    import json

    r = subprocess.run([sys.executable, "-c", _LOADS, str(built_fmus[model]), "200"], capture_output=True, text=True,
                       timeout=600, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    counts = json.loads(r.stdout)
    maps = [m for m, _ in counts]
    assert max(w for _, w in counts) == 1, counts[-1]  # one wrapper inode mapped, whatever the loads
    assert maps[-1] - maps[9] <= MAPS_SLACK, (maps[9], maps[-1])


def test_runs_of_a_system_in_one_process_map_no_new_wrapper(built_fmus):
    from orchestrator import simulate

    ssp = next(iter(built_fmus.values())).parent.parent / "ssp" / "step_facac.ssp"

    def wrappers() -> set[str]:  # the inodes of the wrapper files mapped (a deleted one too)
        with open("/proc/self/maps") as f:
            return {line.split()[4] for line in f if "/fmi2_python.so" in line}

    simulate(ssp, stop_time=0.01)  # the first run loads what this process had not loaded yet
    before = wrappers()
    for _ in range(10):  # each run extracts its three FMUs into fresh folders
        simulate(ssp, stop_time=0.01)
    assert wrappers() == before
