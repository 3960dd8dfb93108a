"""The FMUs this project builds, in one list (``dmservo build`` builds them all)."""
from __future__ import annotations

from .fmubuild import REPO_ROOT, FmuTarget

FMUS = REPO_ROOT / "fmus"

TARGETS: tuple[FmuTarget, ...] = (
    FmuTarget(
        "DualMotorPlant",
        FMUS / "plant" / "DualMotorPlant.py",
        {"dmservo_plant": FMUS / "plant", "dmservo_fmu_common": FMUS / "common"},
        "Dual-motor driving servo with backlash, Stribeck friction and bias torque (paper eqs. 1-4, Table 1)",
    ),
    FmuTarget(
        "ServoScenario",
        FMUS / "scenario" / "ServoScenario.py",
        {"dmservo_scenario": FMUS / "scenario", "dmservo_fmu_common": FMUS / "common"},
        "Reference (step or sum of sines) and load disturbance step of the paper's scenarios (section 4)",
    ),
    FmuTarget(
        "AcacController",
        FMUS / "controller" / "AcacController.py",
        {"dmservo_controller": FMUS / "controller", "dmservo_fmu_common": FMUS / "common"},
        "All-coefficient adaptive control ACAC/FACAC (paper eqs. 13-17), sampled at Ts with zero-order hold",
    ),
)
