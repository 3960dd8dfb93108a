"""The FMUs this project builds, in one list (``dmservo build`` builds them all)."""
from __future__ import annotations

from pathlib import Path

import dmservo_controller
import dmservo_fmu_common
import dmservo_plant
import dmservo_scenario

from dmservo.build.aot import resources as compiled_modules
from dmservo.build.fmu import FmuTarget


def _folder(package) -> Path:
    """Where an installed package lives (the checkout's fmus/... in an editable install, the
    site-packages copy after ``pip install .``): the build reads its sources from there."""
    return Path(package.__file__).resolve().parent


PLANT, SCENARIO, CONTROLLER, COMMON = map(_folder, (dmservo_plant, dmservo_scenario, dmservo_controller,
                                                     dmservo_fmu_common))

TARGETS: tuple[FmuTarget, ...] = (
    FmuTarget(
        "DualMotorPlant",
        PLANT / "DualMotorPlant.py",
        {"dmservo_plant": PLANT, "dmservo_fmu_common": COMMON},
        "Dual-motor driving servo with backlash, Stribeck friction and bias torque (paper eqs. 1-4, Table 1)",
        # resources/dmservo_plant/_kernel_aot.abi3.so, resources/dmservo_fmu_common/_values_aot.abi3.so
        compiled=compiled_modules(("dmservo_plant", "dmservo_fmu_common")),
    ),
    FmuTarget(
        "ServoScenario",
        SCENARIO / "ServoScenario.py",
        {"dmservo_scenario": SCENARIO, "dmservo_fmu_common": COMMON},
        "Reference (step or sum of sines) and load disturbance step of the paper's scenarios (section 4)",
        compiled=compiled_modules(("dmservo_scenario", "dmservo_fmu_common")),
    ),
    FmuTarget(
        "AcacController",
        CONTROLLER / "AcacController.py",
        {"dmservo_controller": CONTROLLER, "dmservo_fmu_common": COMMON},
        "All-coefficient adaptive control ACAC/FACAC (paper eqs. 13-17), sampled at Ts with zero-order hold",
        compiled=compiled_modules(("dmservo_controller", "dmservo_fmu_common")),
    ),
)
