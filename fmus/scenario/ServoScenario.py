"""FMI 2.0 co-simulation source of the paper's scenarios (thin: the signals are in signals.py).

Module name == class name == model identifier (the project's build convention).
Outputs after ``fmi2DoStep(t, h)`` are the values at ``t + h``; after initialization, the
values at the start time.  No inputs: the FMU is a pure function of time.
"""
from __future__ import annotations

# first, before anything imports them: a missing package is named with the command that installs it
from fmus.common.requirements import require

require("ServoScenario", "pythonfmu")

from pythonfmu.enums import Fmi2Status

from fmus.common.compiled import fmu_modules
from fmus.common.metadata import default_experiment
from fmus.common.slave import FmuInputError, SpecSlave
from fmus.common.spec import Var, parameter, real
from fmus.scenario.signals import REFERENCE_KINDS, ScenarioParameters

_D = ScenarioParameters()
_ANGLE = dict(min=-1e6, max=1e6)
_TIME = dict(min=-1e9, max=1e9)
_OMEGA = dict(min=0.0, max=1e6)

SCENARIO_VARIABLES: tuple[Var, ...] = (
    real("theta_ref", "output", "continuous", 0.0, "rad", "Reference angle of the driven wheel"),
    real("T_d", "output", "continuous", 0.0, "N.m", "Load disturbance torque; positive opposes positive motion"),
    Var("reference", "Integer", "parameter", "fixed", _D.reference, None,
        "Reference kind: 0 step (Fig. 4), 1 sum of sines (Figs. 5-8)", min=0, max=max(REFERENCE_KINDS)),
    parameter("theta_0", _D.theta_0, "rad", "Offset added to the reference", tunable=True, **_ANGLE),
    parameter("step_amplitude", _D.step_amplitude, "rad", "Height of the step reference", tunable=True, **_ANGLE),
    parameter("step_time", _D.step_time, "s", "Time of the step of the reference", tunable=True, **_TIME),
    parameter("step_rate", _D.step_rate, "rad/s", "Slope of the smoothed step (0: an ideal step)", tunable=True,
              min=0.0),
    parameter("sine_1_amplitude", _D.sines[0].amplitude, "rad", "Amplitude of the first sine", tunable=True, **_ANGLE),
    parameter("sine_1_omega", _D.sines[0].omega, "rad/s", "Angular frequency of the first sine (paper: 2 pi)", tunable=True, **_OMEGA),
    parameter("sine_1_phase", _D.sines[0].phase, "rad", "Phase of the first sine", tunable=True, **_ANGLE),
    parameter("sine_2_amplitude", _D.sines[1].amplitude, "rad", "Amplitude of the second sine", tunable=True, **_ANGLE),
    parameter("sine_2_omega", _D.sines[1].omega, "rad/s", "Angular frequency of the second sine (paper: 0.5 pi)", tunable=True, **_OMEGA),
    parameter("sine_2_phase", _D.sines[1].phase, "rad", "Phase of the second sine", tunable=True, **_ANGLE),
    parameter("disturbance", _D.disturbance, "N.m", "Height of the disturbance step (paper: 5 with the step, 8 with the sines)",
              tunable=True, min=-1e6, max=1e6),
    parameter("disturbance_time", _D.disturbance_time, "s", "Time of the disturbance step (paper: 5 s)", tunable=True, **_TIME),
)

_PARAMETER_NAMES = ScenarioParameters.variable_names()
# the FMU's parameters are what ScenarioParameters.from_variables reads, and nothing else
_FMU_PARAMETERS = {v.name for v in SCENARIO_VARIABLES if v.causality == "parameter"}
if _FMU_PARAMETERS != set(_PARAMETER_NAMES):
    raise ImportError("ServoScenario's parameters differ from ScenarioParameters.variable_names(): "
                      f"{sorted(_FMU_PARAMETERS ^ set(_PARAMETER_NAMES))}")


_VR = {v.name: vr for vr, v in enumerate(SCENARIO_VARIABLES)}


class ServoScenario(SpecSlave):
    """Reference angle and load disturbance of the paper's scenarios."""

    VARIABLES = SCENARIO_VARIABLES
    description = "Reference (step or sum of sines) and load disturbance step of the paper's scenarios"
    default_experiment = default_experiment("ServoScenario")
    #: the signals compiled ahead of time with the value store, or both as their sources
    MODULES = fmu_modules("ServoScenario", ("fmus.common.values", "fmus.scenario.signals"))

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # the signals of the parameters, publishing into this slave's values (the native wrapper
        # steps on them when they are compiled)
        self._signals = self.MODULES["fmus.scenario.signals"].Signals(_D)
        self._signals.bind(self._values, (_VR["theta_ref"], _VR["T_d"]))
        if self.MODULES.warning:  # a host that would silently run slower must hear it
            self.log(self.MODULES.warning, status=Fmi2Status.warning)

    def _parameters(self) -> ScenarioParameters:
        return ScenarioParameters.from_variables({name: getattr(self, name) for name in _PARAMETER_NAMES})

    def check_parameters(self) -> list[str]:
        return self._parameters().problems()

    def initialize(self, start_time: float) -> None:
        self._signals.set_parameters(self._parameters())
        self._signals.publish(start_time)  # a non-finite output is refused by the initialisation's check

    def parameters_changed(self) -> None:
        p = self._parameters()
        problems = p.problems()
        if problems:
            raise FmuInputError("; ".join(problems))
        self._signals.set_parameters(p)

    def step(self, current_time: float, step_size: float) -> bool:
        # the signals' step (Signals.fmu_step), which the wrapper calls itself when it is compiled
        if self._signals.fmu_step(current_time, step_size):
            self.step_error(1, current_time, step_size)
        return True

    def step_error(self, code: int, current_time: float, step_size: float) -> None:
        self._check_outputs(f"the step from t = {current_time!r} s by {step_size!r} s")

    # The outputs depend on the time and the parameters only: the registered variables are the
    # whole state; after a restored state the parameters are re-read.
    def load_internal(self, internal: dict) -> None:
        self._signals.set_parameters(self._parameters())
