"""``dmservo build`` from a built wheel, away from the checkout (not an editable install).

The wheel (``pip wheel --no-deps``) is installed into a fresh virtual environment with
``--no-deps --no-index``; the dependencies (numpy, fmpy, pythonfmu, ...) come from this
environment's site-packages through a ``.pth`` file, so that nothing is downloaded but the build
backend (setuptools, from pip's cache when warm). ``.pth`` lines only extend ``sys.path``: this
environment's editable install of dmservo (itself a ``.pth`` hook) is not activated there, so
every ``dmservo*`` module comes from the wheel; the test checks it. ``dmservo build`` then needs
the C sources of the FMU binaries and the SSDs as package data (pyproject.toml).
"""
from __future__ import annotations

import os
import site
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]


def run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, **kw)
    assert r.returncode == 0, f"{' '.join(map(str, cmd))} failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r


def test_dmservo_build_works_from_the_wheel(tmp_path):
    wheels = tmp_path / "wheels"
    run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(wheels), str(REPO)])
    (wheel,) = wheels.glob("dmservo-*.whl")
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
    assert {"fmus/common/native/fmi2_python.c", "fmus/common/native/fmi2_loader.c",
            "ssp/sine_facac/SystemStructure.ssd", "ssp/sine_facac/reference.csv",
            "fmus/plant/kernel.pxd", "fmus/common/native/dmservo_fast.h"} <= names
    # the models compiled at the wheel's build, with their records, for in-process use
    for package, name in (("fmus.common", "values"), ("fmus.plant", "kernel"),
                          ("fmus.controller", "law"), ("fmus.scenario", "signals")):
        folder = package.replace(".", "/")
        assert {f"{folder}/_{name}_aot.abi3.so", f"{folder}/_{name}_aot.sha256"} <= names, name

    venv = tmp_path / "venv"
    run([sys.executable, "-m", "venv", "--without-pip", str(venv)])
    python = venv / "bin" / "python"
    purelib = Path(run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip())
    (purelib / "dependencies.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    # --ignore-installed: this environment's dmservo is visible through the .pth; it is not touched
    run([sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet", "--no-deps", "--no-index",
         "--ignore-installed", str(wheel)])

    work = tmp_path / "elsewhere"  # not the checkout
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    where = run([str(python), "-c", "import dmservo, fmus.common, fmus.plant, ssp; "
                 "print(dmservo.__file__, fmus.common.__file__, fmus.plant.__file__, ssp.__file__)"],
                cwd=work, env=env).stdout.split()
    assert all(Path(p).is_relative_to(purelib) for p in where), where
    kernel = run([str(python), "-c", "from fmus.common.compiled import load; t = load('fmus.plant.kernel'); "
                  "print(t.compiled, t.origin)"], cwd=work, env=env).stdout.split()
    assert kernel[0] == "True" and Path(kernel[1]).is_relative_to(purelib), kernel
    run([str(venv / "bin" / "dmservo"), "build", "--out-dir", str(work / "build")], cwd=work, env=env)
    fmus = sorted(p.name for p in (work / "build" / "fmus").glob("*.fmu"))
    assert fmus == ["AcacController.fmu", "DualMotorPlant.fmu", "ServoScenario.fmu"]
    from ssp.catalogue import SYSTEMS, editions  # every system of the catalogue is built, and its editions

    assert sorted(p.stem for p in (work / "build" / "ssp").glob("*.ssp")) == sorted(
        [*SYSTEMS, *(f"{name}.{e.name}" for name, e in editions())])
    # the build ran each FMU for its cross-check reference: the binaries compiled from the wheel work
    assert len(list((work / "build" / "cross-check" / "fmus" / "2.0" / "cs").rglob("*_ref.csv"))) == 3
    assert len(list((work / "build" / "cross-check" / "fmus" / "2.0" / "me").rglob("*_ref.csv"))) == 1  # the plant
    with zipfile.ZipFile(work / "build" / "fmus" / "DualMotorPlant.fmu") as zf:
        record = zf.read("binaries/linux64/fmi2_python.txt").decode()
        aot = [n for n in zf.namelist() if n.startswith("resources/fmus/plant/_kernel_aot.")]
    assert f"executable={python}" in record  # the wheel's environment built it
    assert sorted(aot) == ["resources/fmus/plant/_kernel_aot.abi3.so",  # from kernel.pxd, with its record
                           "resources/fmus/plant/_kernel_aot.sha256"]
