"""An FMU whose Python lacks a package it imports names the FMU, the interpreter and the command
(``fmus.common.requirements``); the project's FMUs import none (pythonfmu is shipped in
each FMU, the models need no package: ``tests/interop/test_c_host.py`` runs the plant in a Python with
nothing installed)."""
from __future__ import annotations

import sys

import pytest

from fmus.common.requirements import require


def test_a_missing_package_is_named_with_the_command_that_installs_it():
    with pytest.raises(ModuleNotFoundError) as info:
        require("SomeModel", "math", "no_such_package_anywhere")
    text = str(info.value)
    assert text.startswith("the FMU SomeModel needs the Python package no_such_package_anywhere, missing from the "
                           f"Python that runs it: {sys.executable} (Python ")
    assert text.endswith(f"Install with: {sys.executable} -m pip install no_such_package_anywhere")


def test_the_fmus_require_nothing_but_pythonfmu():
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "fmus"
    for script in ("plant/DualMotorPlant.py", "controller/AcacController.py", "scenario/ServoScenario.py"):
        text = (root / script).read_text()
        call = text[text.index("require("):].split(")")[0]
        assert call.count('"') == 4 and '"pythonfmu"' in call, (script, call)
