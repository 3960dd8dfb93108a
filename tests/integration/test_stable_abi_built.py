"""Everything the FMUs load into a host's Python uses only CPython's stable ABI of 3.9 (abi3).

On the built FMUs; the tests that build nothing are in ``tests/unit/test_stable_abi.py``.
"""
from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from test_stable_abi import audit, violations  # noqa: F401 (fixtures)

from fmu_harness import HAVE_NATIVE_WRAPPER, unpack

OURS = ("DualMotorPlant", "AcacController", "ServoScenario")


#: each edition: (its binaries folder, its wrapper)
EDITIONS = {"FMI 2.0": ("linux64", "fmi2_python.so"), "FMI 3.0": ("x86_64-linux", "fmi3_python.so")}


@pytest.mark.integration
@pytest.mark.skipif(not HAVE_NATIVE_WRAPPER, reason="the wrapper and the loader are the project's native binaries")
@pytest.mark.parametrize("edition", EDITIONS)
@pytest.mark.parametrize("model", OURS)
def test_every_binary_an_fmu_loads_into_python_is_stable_abi_3_9(model, edition, built_fmus, built_fmi3_fmus,
                                                                  tmp_path):
    fmu = (built_fmus if edition == "FMI 2.0" else built_fmi3_fmus)[model]
    platform, wrapper = EDITIONS[edition]
    fmu_dir = Path(unpack(fmu, tmp_path / "fmu"))
    binaries = fmu_dir / "binaries" / platform
    objects = [binaries / wrapper, binaries / f"{model}.so", *sorted((fmu_dir / "resources").rglob("*.so"))]
    assert {p.name for p in objects} >= {wrapper, f"{model}.so", "_values_aot.abi3.so"}, objects
    results = audit(objects, tmp_path)
    assert set(results) == {p.name for p in objects}, results
    assert {name: violations(r) for name, r in results.items() if violations(r)} == {}
    loader = subprocess.run(["nm", "-D", "--undefined-only", str(binaries / f"{model}.so")], capture_output=True,
                            text=True, check=True).stdout
    assert not [line for line in loader.split() if line.startswith(("Py", "_Py"))], loader
