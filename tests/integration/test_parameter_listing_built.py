"""Parameters findable: ``dmservo params`` (every parameter, its value, unit, origin and
description), "did you mean" for an unknown name, and the generated table ``docs/parameters.md``.

On the built FMUs; the tests that build nothing are in ``tests/unit/test_parameter_listing.py``.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest


# ------------------------------------------------------------------------------------------------
# dmservo params on the built SSP and FMU
# ------------------------------------------------------------------------------------------------
def _dmservo(*args):
    return subprocess.run([sys.executable, "-m", "dmservo.cli", *args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def build_dir(built_fmus) -> Path:
    return next(iter(built_fmus.values())).parent.parent


def _table(stdout: str) -> dict[str, list[str]]:
    lines = stdout.splitlines()
    starts = [lines[0].index(h) for h in ("parameter", "value", "unit", "origin", "description")]
    return {line[:starts[1]].strip(): [line[a:b].strip() for a, b in zip(starts[1:], starts[2:] + [None])]
            for line in lines[1:]}


def test_params_lists_every_parameter_of_a_system_with_its_origin(build_dir):
    ssp = build_dir / "ssp" / "sine_facac.ssp"
    r = _dmservo("params", str(ssp), "--param", "plant.F_c=1.2")
    assert r.returncode == 0, r.stderr
    rows = _table(r.stdout)
    from fmus.controller.AcacController import VARIABLES as CONTROLLER
    from fmus.plant.DualMotorPlant import PLANT_VARIABLES
    from fmus.scenario.ServoScenario import SCENARIO_VARIABLES

    expected = [f"{c}.{v.name}" for c, table in (("scenario", SCENARIO_VARIABLES), ("controller", CONTROLLER),
                                                 ("plant", PLANT_VARIABLES)) for v in table if v.causality == "parameter"]
    assert list(rows) == expected
    assert rows["plant.J_m"] == ["0.028", "kg.m2", "start value (DualMotorPlant)", "Inertia of the driven wheel (Table 1)"]
    assert rows["plant.F_c"][:3] == ["1.2", "N.m", "command line"]
    assert rows["controller.feedforward"][0] == "true"
    assert rows["controller.feedforward"][2].startswith("parameter set 'sine_facac' (SystemStructure.ssd:")
    assert rows["scenario.disturbance"][:2] == ["8.0", "N.m"]


def test_params_of_an_fmu_and_names_chosen(build_dir):
    fmu = build_dir / "fmus" / "DualMotorPlant.fmu"
    r = _dmservo("params", str(fmu), "F_*", "--param", "F_s=2")
    assert r.returncode == 0, r.stderr
    assert {k: v[:3] for k, v in _table(r.stdout).items()} == {
        "F_c": ["1.0", "N.m", "start value (DualMotorPlant)"], "F_s": ["2.0", "N.m", "command line"]}


def test_params_with_an_unknown_name_says_did_you_mean(build_dir):
    ssp = build_dir / "ssp" / "sine_facac.ssp"
    r = _dmservo("params", str(ssp), "plant.Jm")
    assert r.returncode == 1 and r.stdout == ""
    assert r.stderr.strip() == (f"dmservo params: error: {ssp}: error: plant.Jm: no parameter matches; did you mean "
                                "'plant.J_m' or 'plant.J_2' or 'plant.J_1'?")
    r = _dmservo("simulate", str(ssp), "--param", "plant.Jm=0.03", "--stop-time", "0.01", "-q",
                 "--output-file", "/dev/null")
    assert r.returncode == 1 and "component 'plant' has no variable 'Jm'; did you mean 'J_m'?" in r.stderr
