"""Issue 11 through the command line on the built FMUs and SSPs: bad input is one line, before the
run, and what ``simulate`` would refuse ``validate`` reports.  (The unit-level checks are in
tests/test_checked_inputs.py; the list is in orchestrator/README.md, "What is checked".)
"""
from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from dmservo_orchestrator import system_problems
from dmservo_orchestrator.archive import safe_extract
from dmservo_orchestrator.errors import errors_of

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def ssp_dir(built_fmus) -> Path:
    return next(iter(built_fmus.values())).parent.parent / "ssp"


def dmservo(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dmservo.cli", *args], capture_output=True, text=True,
                          timeout=300, **kw)


def one_line_error(r: subprocess.CompletedProcess, *fragments: str) -> None:
    assert r.returncode == 1, r.stdout + r.stderr
    assert "Traceback" not in r.stderr, r.stderr
    for f in fragments:
        assert f in r.stderr, r.stderr


def unpacked(ssp_dir: Path, tmp_path: Path, name: str = "step_facac") -> Path:
    folder = tmp_path / name
    safe_extract(ssp_dir / f"{name}.ssp", folder)
    return folder


def rezip(folder: Path, dest: Path, extra: dict[str, bytes] | None = None) -> Path:
    with zipfile.ZipFile(dest, "w") as zf:
        for p in sorted(folder.rglob("*")):
            if p.is_file():
                zf.write(p, p.relative_to(folder).as_posix())
        for name, data in (extra or {}).items():
            zf.writestr(name, data)
    return dest


# -- item 3: integers beyond 32 bits, an Integer's min/max ----------------------------------------------
def test_an_integer_parameter_beyond_32_bits_is_an_error_before_running(ssp_dir, tmp_path):
    out = tmp_path / "r.csv"
    r = dmservo("simulate", str(ssp_dir / "step_facac.ssp"), "--param", "scenario.reference=4294967296", "-v",
                "--stop-time", "0.01", "--output-file", str(out))
    one_line_error(r, "scenario.reference: reference is Integer: 4294967296 is outside the range of fmi2Integer")
    assert not out.exists()
    r = dmservo("simulate", str(ssp_dir / "step_facac.ssp"), "--param", "scenario.reference=2",
                "--stop-time", "0.01", "--output-file", str(out))
    one_line_error(r, "reference = 2 is outside its range 0..1 (the modelDescription's min/max)")
    assert not out.exists()


def test_an_integer_in_a_parameter_set_beyond_32_bits_is_reported_by_validate(ssp_dir, tmp_path):
    folder = unpacked(ssp_dir, tmp_path)
    ssd = folder / "SystemStructure.ssd"
    text = ssd.read_text()
    assert text.count('<ssv:Integer value="0"/>') == 1
    ssd.write_text(text.replace('<ssv:Integer value="0"/>', '<ssv:Integer value="4294967296"/>'))
    problems = [str(p) for p in errors_of(system_problems(folder))]
    assert any("reference is Integer: 4294967296 is outside the range of fmi2Integer" in p for p in problems), problems
    r = dmservo("validate", str(folder))
    assert r.returncode >= 1 and "4294967296 is outside the range of fmi2Integer" in r.stdout, r.stdout + r.stderr
    r = dmservo("simulate", str(folder), "--stop-time", "0.01", "--output-file", str(tmp_path / "r.csv"))
    one_line_error(r, "4294967296 is outside the range of fmi2Integer")


# -- items 12 and 16: times -----------------------------------------------------------------------------
@pytest.mark.parametrize("args, message", [
    (("--stop-time", "1e300"), "stop time = 1e+300 s is beyond the range of the time grid"),
    (("--step-size", "1e-12"), "step size = 1e-12 s rounds to 0 ns: the time grid's resolution is 1 ns"),
])
def test_times_the_grid_cannot_hold_are_one_line_errors(ssp_dir, tmp_path, args, message):
    r = dmservo("simulate", str(ssp_dir / "step_facac.ssp"), *args, "--output-file", str(tmp_path / "r.csv"))
    one_line_error(r, message)
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "r.csv").exists()
