"""Each default is typed once: Ts and the law's gains in ``AcacParameters``, the plant's parameters in
``PlantParameters``; the sources and docs below read them, or show them in generated tables.

The check looks for a default's name followed by its value (``Ts = 0.01``, ``k_f: float = 115``,
``"eta": 1.8e-4``, ``(Table 1: J_m = 0.028)``, a Markdown row ``| `J_m` | 0.028 |``) anywhere in the
covered files outside the definitions, the generated ``docs/parameters.md`` (its freshness:
``tests/unit/test_parameter_listing.py``) and the checked blocks of the docs: text between
``<!-- defaults of ELEMENT, checked: NAME=VALUE ... -->`` and ``<!-- end of defaults -->``, whose
values and Markdown rows (a cell of `` `names` ``, then a cell of their defaults) are compared here
with the FMU's start values.
"""
from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import pytest

from fmus.controller.law import AcacParameters
from fmus.plant.model import PlantParameters

ROOT = Path(__file__).resolve().parents[2]

#: where a default must not be typed again: the project's sources and its docs (the tests and the
#: benchmarks state expected or measured values, not defaults)
COVERED = ("dmservo/**/*.py", "fmus/**/*.py", "fmus/**/*.md", "orchestrator/**/*.py", "orchestrator/*.md",
           "ssp/*.py", "ssp/*.md", "examples/*.py", "docs/*.md", "docs/*.toml", "README.md")
#: records of measurements, each with the conditions it was taken in
NOT_COVERED = {"docs/benchmarks.md"}
#: the one definition of each: the dataclasses' bodies
DEFINITIONS = {"fmus/controller/law.py": "class AcacParameters", "fmus/plant/model.py": "class PlantParameters"}
#: generated, and checked against the definitions by their own test
GENERATED_FILES = {"docs/parameters.md"}
CHECKED = re.compile(r"<!-- defaults of (\w+), checked(?::([^>]*))? -->(.*?)<!-- end of defaults -->", re.DOTALL)

#: the controller's defaults the check covers: Ts and the law's gains, with the names they go by
LAW = {"Ts": ("Ts", "T_s", "TS", "TS_REF"), "eta": ("eta", "η"), "k_i_plus": ("k_i_plus", "k_i", "k_i+"),
       "k_i_minus": ("k_i_minus", "k_i", "k_i−"), "k_f": ("k_f",), "c_i": ("c_i",),
       "lambda_rls": ("lambda_rls", "λ")}


def _spellings(name: str, value: float) -> set[str]:
    """The ways a number is written in code and prose: repr, %g, an integer, 1.8e-4 for 0.00018."""
    out = {repr(value), f"{value:g}"}
    if float(value).is_integer():
        out.add(str(int(value)))
    if value != 0 and not 1e-3 <= abs(value) < 1e4:
        mantissa, exponent = f"{value:e}".split("e")
        mantissa = mantissa.rstrip("0").rstrip(".")
        out |= {f"{mantissa}e{int(exponent)}", f"{mantissa}e{int(exponent):+03d}".replace("+", ""),
                f"{mantissa}e-0{-int(exponent)}" if -10 < int(exponent) < 0 else f"{mantissa}e{int(exponent)}"}
    if name == "Ts":
        out.add(f"{value * 1e3:g} ms")
    if math.isclose(value, math.pi):
        out |= {"pi", "π"}
    return out


def defaults() -> dict[str, tuple[tuple[str, ...], set[str]]]:
    """{field: (names it goes by, spellings of its default)} of every covered default."""
    out = {}
    law = AcacParameters()
    for field, names in LAW.items():
        out[f"AcacParameters.{field}"] = names, _spellings(field, float(getattr(law, field)))
    plant = PlantParameters()
    for f in dataclasses.fields(PlantParameters):
        if f.type in ("float", float):
            out[f"PlantParameters.{f.name}"] = (f.name,), _spellings(f.name, float(getattr(plant, f.name)))
    return out


def _pattern(names: tuple[str, ...], spellings: set[str]) -> re.Pattern:
    name = "|".join(re.escape(n) for n in sorted(names, key=len, reverse=True))
    value = "|".join(re.escape(s) for s in sorted(spellings, key=len, reverse=True))
    assign = rf"(?<![\w.]){'`?'}(?:{name}){'`?'}[\"']?(?:\s*:\s*[A-Za-z]\w*)?\s*(?:=|:|≈|\bis\b)\s*(?:{value})(?![\w.]|\d)(?!\s*[*/×])"
    row = rf"^\|[^|\n]*(?<![\w.])`?(?:{name})`?(?![\w.])[^|\n]*\|(?:[^|\n]*\|)*?\s*(?:{value})\s*\|"
    return re.compile(f"{assign}|{row}", re.MULTILINE)


def _covered_text(path: Path, root: Path) -> str:
    """``path``'s text without the definitions and checked blocks (blanked, lines kept)."""
    rel = path.relative_to(root).as_posix()
    text = path.read_text(encoding="utf-8")
    if rel in GENERATED_FILES or rel in NOT_COVERED:
        return ""
    if rel in DEFINITIONS:
        start = text.index(DEFINITIONS[rel])
        end = text.find("\n    def ", start)
        text = text[:start] + re.sub(r"[^\n]", " ", text[start:end]) + text[end:]
    return CHECKED.sub(lambda m: re.sub(r"[^\n]", " ", m.group(0)), text)


def second_typings(root: Path = ROOT) -> list[str]:
    """Every place in the covered files where a default's value is typed next to its name."""
    patterns = {field: _pattern(names, spellings) for field, (names, spellings) in defaults().items()}
    found = []
    for glob in COVERED:
        for path in sorted(root.glob(glob)):
            text = _covered_text(path, root)
            for field, pattern in patterns.items():
                for m in pattern.finditer(text):
                    line = text.count("\n", 0, m.start()) + 1
                    found.append(f"{path.relative_to(root)}:{line}: {field} typed again: {m.group(0).strip()!r}")
    return found


def _number(text: str):
    text = text.strip().replace("−", "-").replace("`", "")
    if text in ("true", "false"):
        return text == "true"
    if text in ("π", "pi"):
        return math.pi
    return float(text)


def checked_blocks(root: Path = ROOT) -> list[str]:
    """Every value of a checked block that is not its FMU's start value."""
    from ssp.generate import fmu_variables

    problems = []
    for glob in COVERED:
        for path in sorted(root.glob(glob)):
            if path.suffix != ".md":
                continue
            text = path.read_text(encoding="utf-8")
            for m in CHECKED.finditer(text):
                where = f"{path.relative_to(root)}:{text.count(chr(10), 0, m.start()) + 1}"
                start = {v.name: v.start for v in fmu_variables(m.group(1))}
                pairs = [p.split("=") for p in (m.group(2) or "").split()]
                column = None  # of the defaults, in the current table (its header says "default")
                for row in re.findall(r"^\|.*\|$", m.group(3), re.MULTILINE):
                    cells = [c.strip() for c in row.strip("|").split("|")]
                    if "default" in cells:
                        column = cells.index("default")
                    elif column is not None and not set(row) <= set("|-: "):
                        names = [c for c in cells[:column] if re.fullmatch(r"`\w+`(?:, `\w+`)*", c)]
                        if names and cells[column] not in ("", "–"):
                            keys = [n.strip("`") for n in names[-1].split(", ")]
                            values = cells[column].split(", ")
                            if len(values) == 1:  # the same default for each name of the row
                                values *= len(keys)
                            if len(values) != len(keys):
                                problems.append(f"{where}: row {row!r}: one default per name expected")
                            pairs += zip(keys, values)
                for name, value in pairs:
                    if name not in start:
                        problems.append(f"{where}: {name} is not a parameter of the {m.group(1)}")
                    elif not math.isclose(_number(value), start[name], rel_tol=1e-12):
                        problems.append(f"{where}: {name} = {value}, but its default is {start[name]!r}")
    return problems


def test_the_checked_blocks_give_the_defaults():
    assert checked_blocks() == []


def test_a_checked_block_with_another_value_fails(tmp_path):
    (tmp_path / "README.md").write_text(
        "<!-- defaults of plant, checked: w=5 J_m=0.03 -->\n| name | default |\n|---|---|\n| `J_1`, `J_2` | 0.185, 0.2 |\n"
        "| `k_w` | π |\n<!-- end of defaults -->\n", encoding="utf-8")
    assert checked_blocks(tmp_path) == ["README.md:1: J_m = 0.03, but its default is 0.028",
                                        "README.md:1: J_2 = 0.2, but its default is 0.185"]


def test_no_default_is_typed_a_second_time():
    found = second_typings()
    assert not found, "read these from their definition instead:\n" + "\n".join(found)


@pytest.mark.parametrize("line", [
    "TS = 0.01", "Ts: float = 0.01", "at Ts = 10 ms", '"eta": 1.8e-4', "the same η = 1.8e-4", "k_i = 85",
    "only k_f = 115 is added", "(Table 1: J_m = 0.028, b_m = 1.3)", "| J_m | `J_m` | 0.028 | kg.m2 | Table 1 |",
    "k_w = π", "TS_REF = 0.01"])
def test_the_check_finds_a_second_typing(tmp_path, line):
    (tmp_path / "README.md").write_text(f"intro\n{line}\n", encoding="utf-8")
    found = second_typings(tmp_path)
    assert found and all(f.startswith("README.md:2: ") for f in found), found


@pytest.mark.parametrize("line", ["Ts = 0.02", "J_m=normal:0.028:0.003", "k_i_plus(0) = 0", "eta_2 = 1.8e-4",
                                  "the step settles in 0.0185 s"])
def test_the_check_leaves_other_numbers_alone(tmp_path, line):
    (tmp_path / "README.md").write_text(f"{line}\n", encoding="utf-8")
    assert second_typings(tmp_path) == []


# -- the plant's parameter layout: one order, that of the dataclass ---------------------------------
#: the kernel's name of the index of a parameter, where it is not P_ + the name in capitals
_INDEX_NAMES = {"r": "P_R_SMOOTH"}  # P_R is the resistance


def test_the_kernels_parameter_layout_follows_the_dataclass():
    """kernel.py's PARAM_NAMES and P_* indices, kernel.pxd's declarations and the FMU's Var table
    follow ``PlantParameters``: the kernel reads the parameters by position."""
    from fmus.plant import kernel
    from ssp.generate import fmu_variables

    names = PlantParameters.names()
    assert kernel.PARAM_NAMES == names and kernel.N_PARAMS == len(names)
    indices = {_INDEX_NAMES.get(n, f"P_{n.upper()}"): i for i, n in enumerate(names)}
    assert {k: getattr(kernel, k, None) for k in indices} == indices
    assert {k for k in vars(kernel) if k.startswith("P_")} == set(indices)
    pxd = (Path(kernel.__file__).with_suffix(".pxd")).read_text(encoding="utf-8")
    declared = set(re.findall(r"\bP_\w+", pxd))
    assert declared == set(indices), f"kernel.pxd declares {sorted(declared ^ set(indices))} differently"
    parameters = [v for v in fmu_variables("plant") if v.causality == "parameter"][:len(names)]
    defaults_ = PlantParameters()
    assert [(v.name, v.start) for v in parameters] == [(n, getattr(defaults_, n)) for n in names]
