"""The FMUs this project builds, in one list (``dmservo build`` builds them all)."""
from __future__ import annotations

from pathlib import Path

import fmus.controller
import fmus.common
import fmus.plant
import fmus.scenario

from dmservo.build.aot import resources as compiled_modules
from dmservo.build.fmu import FmuTarget


def _folder(package) -> Path:
    """Where an installed package lives (the checkout's fmus/... in an editable install, the
    site-packages copy after ``pip install .``): the build reads its sources from there."""
    return Path(package.__file__).resolve().parent


PLANT, SCENARIO, CONTROLLER, COMMON = map(_folder, (fmus.plant, fmus.scenario, fmus.controller,
                                                     fmus.common))

TARGETS: tuple[FmuTarget, ...] = (
    FmuTarget(
        "DualMotorPlant",
        PLANT / "DualMotorPlant.py",
        {"fmus.plant": PLANT, "fmus.common": COMMON},
        "Dual-motor driving servo with backlash, Stribeck friction and bias torque (paper eqs. 1-4, Table 1)",
        # resources/fmus/plant/_kernel_aot.abi3.so, resources/fmus/common/_values_aot.abi3.so
        compiled=compiled_modules(("fmus.plant", "fmus.common")),
    ),
    FmuTarget(
        "ServoScenario",
        SCENARIO / "ServoScenario.py",
        {"fmus.scenario": SCENARIO, "fmus.common": COMMON},
        "Reference (step or sum of sines) and load disturbance step of the paper's scenarios (section 4)",
        compiled=compiled_modules(("fmus.scenario", "fmus.common")),
    ),
    FmuTarget(
        "AcacController",
        CONTROLLER / "AcacController.py",
        {"fmus.controller": CONTROLLER, "fmus.common": COMMON},
        "All-coefficient adaptive control ACAC/FACAC (paper eqs. 13-17), sampled at Ts with zero-order hold",
        compiled=compiled_modules(("fmus.controller", "fmus.common")),
    ),
)
