"""The plant kernel compiled ahead of time (Cython) and its source give the same results; a model
module is loaded compiled only when it is valid, and an FMU says why it fell back.  No wall-clock
assertions.

On the built FMUs; the tests that build nothing are in ``tests/unit/test_plant_kernel.py``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_plant_kernel import SAME_KERNEL, _run, _subprocess  # noqa: F401 (fixtures)

from fmus.plant import kernel as SOURCE_KERNEL
from fmus.plant.model import PlantParameters

_FMU_RUN = """
    import json, math, sys
    sys.path.insert(0, {tests!r})
    from fmu_harness import LoggedSlave, unpack
    from pathlib import Path
    where = unpack(Path({fmu!r}), Path({where!r}))
    res = Path(where) / "resources"
    plant, common = res / "fmus" / "plant", res / "fmus" / "common"
    {tamper}
    s = LoggedSlave(where, "fresh").start(logging=True)
    for k in range(100):
        s.set("u", 250.0 * math.sin(2 * math.pi * k * 0.01))
        s.doStep(k * 0.01, 0.01)
    out = s.get("theta_1", "omega_1", "theta_2", "omega_2", "theta_m", "omega_m", "i_1", "i_2")
    s.terminate()
    s.freeInstance()
    # the FMU's modules are in its private package _dmservo_fmu_<digest>
    private = {{k.partition(".")[2]: getattr(m, "__file__", "") for k, m in sys.modules.items()
               if k.startswith("_dmservo_fmu_") and "." in k}}
    host = [k for k in sys.modules if k.startswith(("fmus.plant", "fmus.common")) or k.endswith("_aot") and "." not in k]
    print(json.dumps({{"x": out, "messages": s.messages, "modules": private, "host": host}}))
"""


_GARBAGE = """for f in plant.glob("_kernel_aot.abi3.so"):  # bytes the record vouches for, but no library
        f.write_bytes(b"\\x7fELF not a library")
        (plant / "_kernel_aot.sha256").write_text(__import__("hashlib").sha256(f.read_bytes()).hexdigest()
                                                 + "  _kernel_aot.abi3.so\\n")"""


_OTHER_SOURCE = """(plant / "kernel.py").write_bytes((plant / "kernel.py").read_bytes() + b"# changed after the build\\n")"""


_TRUNCATED = """for f in plant.glob("_kernel_aot.abi3.so"):
        f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])"""


_NO_AOT = """(plant / "_kernel_aot.abi3.so").unlink()"""


_NO_RECORD = """(plant / "_kernel_aot.sha256").unlink()"""


_NO_VALUES = """(common / "_values_aot.abi3.so").unlink()"""


_WARNING = "DualMotorPlant: its model runs as plain Python, about 35 times slower than compiled, and every FMI call "


#: how -> (environment, tamper with the extracted FMU, compiled expected, what the warning says or None)
FMU_CASES = {
    "as built": ({}, "", True, None),
    "DMSERVO_PURE_PYTHON=1": ({"DMSERVO_PURE_PYTHON": "1"}, "", False, "(DMSERVO_PURE_PYTHON is set)"),
    "not a library": ({}, _GARBAGE, False, "_kernel_aot.abi3.so does not load in this cpython 3."),
    "from another kernel.py": ({}, _OTHER_SOURCE, False, "_kernel_aot.abi3.so was built from another source"),
    "truncated": ({}, _TRUNCATED, False, "is not the library the build recorded in _kernel_aot.sha256"),
    "missing from the FMU": ({}, _NO_AOT, False, "_kernel_aot.abi3.so is missing beside kernel.py: rebuild the FMU "
                                                 "(dmservo build)"),
    "without its record": ({}, _NO_RECORD, False, "has no readable record of its SHA-256 (_kernel_aot.sha256)"),
    "the value store missing": ({}, _NO_VALUES, False, "_values_aot.abi3.so is missing beside values.py"),
}


@pytest.mark.integration
@pytest.mark.parametrize("how", list(FMU_CASES))
def test_a_fresh_fmu_instance_takes_the_right_modules(built_fmus, tmp_path, how):
    env, tamper, is_compiled, warning = FMU_CASES[how]
    code = _FMU_RUN.format(tests=str(Path(__file__).parents[1]), tamper=tamper, fmu=str(built_fmus["DualMotorPlant"]),
                           where=str(tmp_path / "fmu"))
    r = _subprocess(code, env, tmp_path)
    # the FMU's own copy of the plant package ran, not the repository's, and nothing of it was
    # imported under the names of the repository's packages (nor under an extension's own name)
    assert r["modules"]["fmus.plant.model"].startswith(str(tmp_path / "fmu")), r["modules"]
    assert r["host"] == []
    compiled_modules = sorted(k for k in r["modules"] if k.endswith("_aot"))
    if is_compiled:  # loaded from the FMU's resources, under the private package
        assert compiled_modules == ["fmus.common._values_aot", "fmus.plant._kernel_aot"], compiled_modules
        assert r["modules"]["fmus.plant._kernel_aot"].startswith(str(tmp_path / "fmu" / "resources"))
    else:
        assert "fmus.plant.kernel" in r["modules"]
    assert r["stderr"] == ""  # nothing printed
    if warning is None:
        assert r["messages"] == []  # nothing logged
    else:  # one warning at instantiation: what it fell back to, why, what to do
        (status, category, message), = r["messages"]
        assert status == 1 and category == "logStatusWarning", r["messages"]  # fmi2Warning
        assert message.startswith(_WARNING) and warning in message, message
        if how != "DMSERVO_PURE_PYTHON=1":  # and what to do
            assert "rebuild the FMU (dmservo build)" in message or "rebuild it (dmservo build" in message, message
    # the same numbers as the plant's integrator here, with the FMU's tolerances
    X, _ = _run(SOURCE_KERNEL, PlantParameters(), T=1.0, rtol=1e-8, atol=1e-10, h_max=0.01)
    assert np.abs(np.array(r["x"]) - X[-1]).max() <= SAME_KERNEL * max(1.0, np.abs(X[-1]).max())
