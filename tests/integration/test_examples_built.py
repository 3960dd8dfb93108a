"""The worked examples of ``examples/`` run as they stand, on the session's build, and stay short.

On the built FMUs; the tests that build nothing are in ``tests/unit/test_examples.py``.
"""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
from test_examples import EXAMPLES  # noqa: F401 (fixtures)


@pytest.fixture(scope="module")
def build_dir(built_fmus) -> Path:
    return next(iter(built_fmus.values())).parent.parent


def _run(script: str, build_dir: Path, out: Path, *extra: str) -> str:
    r = subprocess.run([sys.executable, str(EXAMPLES / script), "--build-dir", str(build_dir), "--out-dir", str(out),
                        *extra], capture_output=True, text=True, timeout=900, cwd=out)
    assert r.returncode == 0, f"{script}:\n{r.stdout}\n{r.stderr}"
    assert "rebuilding" not in r.stdout  # the build was used as it is
    return r.stdout


def test_the_plant_alone_in_fmpy(build_dir, tmp_path):
    said = _run("plant_in_fmpy.py", build_dir, tmp_path)
    assert "J_m = 0.028 kg.m2" in said
    moved = float(re.search(r"theta_m\(1 s\) = ([-\d.]+) rad", said).group(1))
    assert 1.0 < moved < 3.0  # 10 V for 0.9 s turns the load by about 2 rad
    assert (tmp_path / "plant_in_fmpy.png").stat().st_size > 10_000


def test_the_loop_with_the_pi_controller_swapped_in(build_dir, tmp_path):
    said = _run("swap_controller.py", build_dir, tmp_path)
    assert "dropped parameter values (PiController has no such variable): feedforward" in said
    errors = dict(re.findall(r"(\w+): tracking error after 1 s: RMS ([\d.]+) rad", said))
    assert float(errors["FACAC"]) < 0.03 and float(errors["PI"]) < 0.1, said
    assert (tmp_path / "sine_pi.ssp").is_file() and (tmp_path / "swap_controller.png").stat().st_size > 10_000


def test_the_20_run_sweep(build_dir, tmp_path):
    import pyarrow.parquet as pq

    said = _run("sweep_friction.py", build_dir, tmp_path, "--workers", "2")
    assert "2 systems (sine_acac, sine_facac) x 10 sample ids = 20 runs" in said
    rows = pq.read_table(tmp_path / "sweep_friction.parquet").to_pylist()
    assert len(rows) == 20 and all(r["status"] == "ok" for r in rows)
    assert all(r["plant.F_s"] >= r["plant.F_c"] for r in rows)
    assert (tmp_path / "sweep_friction.png").is_file() and (tmp_path / "sweep_friction_scatter.png").is_file()
