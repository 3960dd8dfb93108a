"""The fast tier builds nothing: tests/conftest.py refuses every way of building an FMU in a test
that is not marked ``integration`` (these tests are not, and build nothing because of it)."""
from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

from conftest import BUILDERS, BuildOutsideIntegrationTier


def _function(module_name: str, path: str):
    owner = importlib.import_module(module_name)
    for part in path.split("."):
        owner = getattr(owner, part)
    return owner


@pytest.mark.parametrize("module_name, path", BUILDERS, ids=[f"{m}.{p}" for m, p in BUILDERS])
def test_a_builder_called_outside_the_integration_tier_fails_the_test(module_name, path, tmp_path):
    with pytest.raises(BuildOutsideIntegrationTier) as info:
        _function(module_name, path)(tmp_path / "out")  # refused before the arguments are looked at
    assert "test_tiers.py::test_a_builder_called_outside" in str(info.value)
    assert f"{module_name}.{path}" in str(info.value) and "not marked integration" in str(info.value)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("command", [["-m", "dmservo.cli", "build"], ["-m", "dmservo", "build", "--fmu", "X"]])
def test_dmservo_build_as_a_process_outside_the_integration_tier_fails_the_test(command, tmp_path):
    with pytest.raises(BuildOutsideIntegrationTier):
        subprocess.run([sys.executable, *command, "--out-dir", str(tmp_path / "out")], check=True)
    assert list(tmp_path.iterdir()) == []


def test_other_processes_run():
    r = subprocess.run([sys.executable, "-c", "print('build')"], capture_output=True, text=True, check=True)
    assert r.stdout == "build\n"
