"""Parameters findable: ``dmservo params`` (every parameter, its value, unit, origin and
description), "did you mean" for an unknown name, and the generated table ``docs/parameters.md``."""
from __future__ import annotations

from pathlib import Path

import pytest

from orchestrator.modeldescription import ModelInfo, VariableInfo
from orchestrator.parameter_listing import ParameterEntry, format_table, select
from orchestrator.parameters import did_you_mean, resolve_parameters

ROOT = Path(__file__).resolve().parents[2]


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


