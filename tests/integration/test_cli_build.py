"""`dmservo build` through its console script: safe to rerun, clear errors."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from fmu_harness import HAVE_NATIVE_WRAPPER

pytestmark = pytest.mark.integration


def dmservo(*args, cwd):
    # the console script of this Python (another `dmservo` on PATH may be another install)
    exe = Path(sys.executable).with_name("dmservo")
    cmd = [str(exe), *args] if exe.is_file() else [sys.executable, "-m", "dmservo.cli", *args]
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, env=os.environ.copy())


def test_build_is_safe_to_rerun(tmp_path):
    extra = [] if HAVE_NATIVE_WRAPPER else ["--stock-binary"]
    first = dmservo("build", "--out-dir", str(tmp_path / "b"), "--fmu", "DualMotorPlant", *extra, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    fmu = tmp_path / "b" / "fmus" / "DualMotorPlant.fmu"
    data = fmu.read_bytes()
    second = dmservo("build", "--out-dir", str(tmp_path / "b"), "--fmu", "DualMotorPlant", *extra, cwd=tmp_path)
    assert second.returncode == 0, second.stderr
    assert fmu.read_bytes() == data  # same sources, same bytes
    assert not [p for p in fmu.parent.iterdir() if p.name.endswith(".partial")]


def test_unknown_fmu_is_one_clear_error(tmp_path):
    r = dmservo("build", "--out-dir", str(tmp_path), "--fmu", "NoSuchModel", cwd=tmp_path)
    assert r.returncode == 1
    assert "NoSuchModel" in r.stderr and "Traceback" not in r.stderr
