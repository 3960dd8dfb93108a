"""The catalogue of the project's systems: each closed loop defined once, as pure data.

A system is three FMU components (scenario, controller, plant) with parameter values by FMU
variable name, the four connections of the loop, its stop time, the controller's sample period
Ts and the master's base step.  Everything that needs a system reads it from here: the SSD
renderer (``ssp/generate.py``, whose connectors come from each FMU's own variable table), the
in-process loop (``dmservo.studies.closed_loop``), ``dmservo paper``, ``dmservo sweep`` and the tests.
Adding a system is one entry in :data:`SYSTEMS`.

The paper's systems (section 4) are the two scenarios (a unit step with a 5 N.m load step at
5 s, Fig. 4; the sum of sines sin(2 pi t) + sin(0.5 pi t) with an 8 N.m load step at 5 s,
Figs. 5-8) times the two controllers (ACAC, FACAC), each in the plant regime of Assumption 1
(the plant's defaults: the gears separate and re-engage) and in the preloaded regime
(``*_preloaded``: w = 50 N.m per motor, the gears never open; ``fmus.plant.model.REGIMES``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping, Union

from fmus.controller.law import AcacParameters

Value = Union[bool, int, float]

#: Model identifiers of the project's FMUs, by the element name they have in every system
MODELS: Mapping[str, str] = MappingProxyType(
    {"scenario": "ServoScenario", "controller": "AcacController", "plant": "DualMotorPlant"})

#: The closed loop: (start element, start connector, end element, end connector)
CONNECTIONS: tuple[tuple[str, str, str, str], ...] = (
    ("scenario", "theta_ref", "controller", "theta_ref"),
    ("plant", "theta_m", "controller", "theta_m"),
    ("controller", "u", "plant", "u"),
    ("scenario", "T_d", "plant", "T_d"),
)

#: Controller sample period of the paper's systems, s: the controller's default
TS = AcacParameters.Ts
#: The master's base step, s: Ts/10, so that a Jacobi master (fmpy's runner, libcosim, Ecos)
#: adds 1 ms of loop delay instead of a whole sample
BASE_STEP = TS / 10
STOP_TIME = 10.0

#: The scenarios of section 4, as ServoScenario's parameter values (``reference``: 0 step, 1 sines)
STEP: Mapping[str, Value] = MappingProxyType({
    "reference": 0, "step_amplitude": 1.0, "step_time": 0.0, "disturbance": 5.0, "disturbance_time": 5.0})
SINE: Mapping[str, Value] = MappingProxyType({
    "reference": 1, "sine_1_amplitude": 1.0, "sine_1_omega": 2.0 * math.pi,
    "sine_2_amplitude": 1.0, "sine_2_omega": 0.5 * math.pi, "disturbance": 8.0, "disturbance_time": 5.0})
SCENARIOS: Mapping[str, Mapping[str, Value]] = MappingProxyType({"step": STEP, "sine": SINE})
SCENARIO_TEXT = {
    "step": "Unit step with a 5 N.m load disturbance at 5 s",
    "sine": "Tracking sin(2 pi t) + sin(0.5 pi t), 8 N.m disturbance at 5 s",
}
#: the paper's figures of each (scenario, controller)
FIGURES = {("step", "acac"): "Fig. 4", ("step", "facac"): "Fig. 4",
           ("sine", "acac"): "Figs. 5, 6", ("sine", "facac"): "Figs. 7, 8"}
CONTROLLERS = ("acac", "facac")
#: Plant regimes, default first; each names a parameter set of ``fmus.plant.model.REGIMES``
REGIMES = ("alternating", "preloaded")
REGIME_TEXT = {"alternating": "", "preloaded": "; preloaded regime (w = 50 N.m per motor, gears never open)"}
#: the regimes' short names in reports and figures (``dmservo paper``)
REGIME_LABELS = {"alternating": "Assumption 1 (default)", "preloaded": "preloaded"}


@dataclass(frozen=True)
class System:
    """One closed loop.  ``parameters[element]`` holds the values the system sets on that
    element's FMU, by FMU variable name (all other variables keep the FMU's start values)."""

    name: str
    description: str
    scenario: str  #: a key of :data:`SCENARIOS`
    controller: str  #: "acac" or "facac"
    regime: str  #: a key of ``fmus.plant.model.REGIMES``
    parameters: Mapping[str, Mapping[str, Value]]
    stop_time: float = STOP_TIME
    Ts: float = TS  #: controller sample period, s (also the controller's parameter ``Ts``)
    base_step: float = BASE_STEP  #: the master's communication step, s

    @property
    def base(self) -> str:
        """The name of this system in the default regime (``step_acac`` for ``step_acac_preloaded``)."""
        return f"{self.scenario}_{self.controller}"

    @property
    def feedforward(self) -> bool:
        return self.controller == "facac"


def _plant_values(regime: str) -> dict[str, Value]:
    from fmus.plant.regimes import REGIMES as PLANT_REGIMES

    if regime not in PLANT_REGIMES:
        raise ValueError(f"regime {regime!r}: expected one of {', '.join(PLANT_REGIMES)}")
    return {k: float(v) for k, v in PLANT_REGIMES[regime].items()}


def _system(scenario: str, controller: str, regime: str) -> System:
    base = f"{scenario}_{controller}"
    name = base if regime == REGIMES[0] else f"{base}_{regime}"
    parameters = {
        "scenario": MappingProxyType(dict(SCENARIOS[scenario])),
        "controller": MappingProxyType({"Ts": TS, "feedforward": controller == "facac"}),
        "plant": MappingProxyType(_plant_values(regime)),
    }
    description = (f"{SCENARIO_TEXT[scenario]}, {controller.upper()} (paper {FIGURES[scenario, controller]})"
                   f"{REGIME_TEXT[regime]}")
    return System(name, description, scenario, controller, regime, MappingProxyType(parameters))


#: name -> system, in the order the paper's report shows them: each regime, step before sine,
#: ACAC before FACAC
SYSTEMS: Mapping[str, System] = MappingProxyType({
    s.name: s for s in (_system(sc, c, r) for r in REGIMES for sc in SCENARIOS for c in CONTROLLERS)})


@dataclass(frozen=True)
class Edition:
    """A system packed with FMI 3.0 FMUs: ``fmi3`` names the components that run their FMU's FMI 3.0
    edition (``dmservo build``'s ``<build>/fmi3/<Model>.fmu``: the same model, variables and names),
    the others the FMI 2.0 FMU.  The SSD is the system's own (``generate.py``): only the FMUs in the
    archive differ, so the edition must give the FMI 2.0 system's results."""

    name: str
    description: str
    fmi3: tuple[str, ...]


#: the editions, each an SSP ``<system>.<edition>.ssp`` next to ``<system>.ssp``
EDITIONS: Mapping[str, Edition] = MappingProxyType({e.name: e for e in (
    Edition("fmi3", "every FMU its FMI 3.0 edition", ("scenario", "controller", "plant")),
    Edition("mixed", "the plant's FMI 3.0 edition, the controller and the scenario FMI 2.0", ("plant",)),
)})
#: the systems packed in every edition too: one of each scenario, the paper's full controller
EDITION_SYSTEMS = ("sine_facac", "step_facac")


def editions() -> tuple[tuple[str, Edition], ...]:
    """(system name, edition) of every edition SSP the build packs."""
    return tuple((name, e) for name in EDITION_SYSTEMS for e in EDITIONS.values())


def system(name: str) -> System:
    """The system called ``name``; a clear error naming the known ones otherwise."""
    try:
        return SYSTEMS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown system {name!r}; expected one of {', '.join(SYSTEMS)}") from None


def variant(base: str, regime: str) -> System:
    """The system ``base`` (e.g. ``sine_facac``) in ``regime``."""
    for s in SYSTEMS.values():
        if s.base == base and s.regime == regime:
            return s
    raise ValueError(f"no system {base!r} in regime {regime!r}; systems: {', '.join(SYSTEMS)}")


def names(regime: str | None = None) -> tuple[str, ...]:
    """The systems' names, all or those of one regime, in catalogue order."""
    return tuple(n for n, s in SYSTEMS.items() if regime is None or s.regime == regime)
