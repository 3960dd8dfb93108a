"""Parameters findable: ``dmservo params`` (every parameter, its value, unit, origin and
description), "did you mean" for an unknown name, and the generated table ``docs/parameters.md``."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from dmservo_orchestrator.modeldescription import ModelInfo, VariableInfo
from dmservo_orchestrator.parameter_listing import ParameterEntry, format_table, select
from dmservo_orchestrator.parameters import did_you_mean, resolve_parameters

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name, candidates, says", [
    ("Jm", ["J_1", "J_2", "J_m", "b_m"], "; did you mean 'J_m'?"),
    ("j_m", ["J_1", "J_m"], "; did you mean 'J_m'?"),
    ("fc", ["F_c", "F_s"], "; did you mean 'F_c'?"),
    ("k_i", ["k_i_plus", "k_i_minus", "k_f"], "; did you mean 'k_i_plus' or 'k_i_minus' or 'k_f'?"),
    ("plnt", ["scenario", "controller", "plant"], "; did you mean 'plant'?"),
    ("xyz", ["J_m", "alpha"], ""),
])
def test_did_you_mean_names_the_closest(name, candidates, says):
    assert did_you_mean(name, candidates) == says


def _info() -> ModelInfo:
    variables = [VariableInfo("J_m", 0, "Real", "parameter", "tunable", 0.028, "kg.m2"),
                 VariableInfo("F_c", 1, "Real", "parameter", "tunable", 1.0, "N.m")]
    return ModelInfo("DualMotorPlant", "{g}", {v.name: v for v in variables}, {})


def test_an_unknown_name_in_param_gets_did_you_mean():
    _, problems = resolve_parameters(None, {"plant": _info()}, ["plant.Jm=0.03", "plnt.J_m=0.03"])
    assert [p.message for p in problems] == [
        "component 'plant' has no variable 'Jm'; did you mean 'J_m'?",
        "unknown component 'plnt' (components: plant); did you mean 'plant'?"]


def _rows() -> list[ParameterEntry]:
    return [ParameterEntry("plant.J_m", "Real", "tunable", 0.028, "kg.m2", "start value (DualMotorPlant)", "inertia"),
            ParameterEntry("plant.F_c", "Real", "tunable", 1.2, "N.m", "command line", "Coulomb friction"),
            ParameterEntry("controller.feedforward", "Boolean", "tunable", True, None,
                           "parameter set 'sine_facac' (SystemStructure.ssd:96)", "FACAC")]


def test_names_select_rows_by_name_component_or_pattern():
    rows = _rows()
    assert [r.name for r in select(rows, ["plant.F_*"])[0]] == ["plant.F_c"]
    assert [r.name for r in select(rows, ["plant"])[0]] == ["plant.J_m", "plant.F_c"]
    assert [r.name for r in select(rows, ["controller.feedforward", "plant.J_m"])[0]] == ["plant.J_m",
                                                                                         "controller.feedforward"]
    chosen, problems = select(rows, ["plant.Jm"])
    assert chosen == [] and [str(p) for p in problems] == [
        "error: plant.Jm: no parameter matches; did you mean 'plant.J_m' or 'plant.F_c'?"]


def test_the_table_has_value_unit_origin_and_description():
    rows = _rows()
    lines = format_table(rows)
    assert lines[0].split() == ["parameter", "value", "unit", "origin", "description"]
    assert lines[1].split() == ["plant.J_m", "0.028", "kg.m2", "start", "value", "(DualMotorPlant)", "inertia"]
    assert lines[3].split()[:3] == ["controller.feedforward", "true", "-"]
    at = {h: lines[0].index(h) for h in ("value", "origin", "description")}  # aligned columns
    assert all(line[at["origin"]:].startswith(r.origin) and line[at["description"]:] == r.description
               for line, r in zip(lines[1:], rows))


def test_the_generated_parameter_table_is_up_to_date():
    from dmservo.build.parameter_table import DEFAULT_PATH, render

    text = render()
    assert DEFAULT_PATH == ROOT / "docs" / "parameters.md"
    assert DEFAULT_PATH.read_text(encoding="utf-8") == text, "run: python -m dmservo.build.parameter_table"
    # the nominal J_m of Table 1, and what the preloaded systems set
    assert "| `J_m` | Real | tunable | 0.028 | kg.m2 | (0.0, 1000.0] | Inertia of the driven wheel (Table 1) |" in text
    assert "| `sine_facac_preloaded` |" in text and "`w` = 50.0" in text


def test_the_readme_links_the_parameter_table():
    assert "docs/parameters.md" in (ROOT / "README.md").read_text(encoding="utf-8")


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
    from dmservo_controller.AcacController import VARIABLES as CONTROLLER
    from dmservo_plant.DualMotorPlant import PLANT_VARIABLES
    from dmservo_scenario.ServoScenario import SCENARIO_VARIABLES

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
