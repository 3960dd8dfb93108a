"""``dmservo swap``: a component's FMU replaced, connected by variable names.

The plan (what is kept, dropped, added or refused) is tested on the committed ``sine_facac`` SSD
against model descriptions made up here (no FMU); the command end to end on the built SSP with
pythonfmu controllers: the PI controller of ``examples/PiController.py`` (dropped connectors and
parameters, said; the result runs and tracks), and variants that must be refused.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from orchestrator.modeldescription import ModelInfo, VariableInfo
from orchestrator.structure import read_system_structure
from orchestrator.swap import plan_swap

ROOT = Path(__file__).resolve().parents[2]
SINE_FACAC = ROOT / "ssp" / "sine_facac" / "SystemStructure.ssd"
ACAC_DIAGNOSTICS = ["f1_hat", "f2_hat", "g0_hat", "g1_hat", "u_gs", "u_i", "u_f", "saturated", "n_samples"]


def _var(name, causality, type_="Real", unit=None, variability=None):
    variability = variability or {"parameter": "fixed", "output": "discrete"}.get(causality, "continuous")
    return VariableInfo(name, 0, type_, causality, variability, 0.0 if type_ == "Real" else 0, unit)


def _info(*variables, model="Other") -> ModelInfo:
    return ModelInfo(model, "{guid}", {v.name: v for v in variables}, {"mV": {"kg": 1.0, "factor": 0.001}})


def _pi(**replace) -> ModelInfo:
    """A PI controller's description (as pythonfmu writes one: no units), with ``replace`` instead."""
    variables = {v.name: v for v in (_var("theta_ref", "input"), _var("theta_m", "input"), _var("u", "output"),
                                     _var("e", "output"), _var("Ts", "parameter"), _var("k_p", "parameter"))}
    variables.update(replace)
    return _info(*[v for v in variables.values() if v is not None], model="PiController")


@pytest.fixture(scope="module")
def structure():
    s, problems = read_system_structure(SINE_FACAC)
    assert s is not None and not [p for p in problems if p.severity == "error"]
    return s


def test_a_controller_with_the_interface_only_drops_the_rest_and_says_why(structure):
    plan = plan_swap(structure, "controller", _pi())
    assert plan.refused == []
    assert list(plan.connected) == ["theta_ref", "theta_m", "u", "e"]
    assert plan.connections == ["scenario.theta_ref -> controller.theta_ref", "plant.theta_m -> controller.theta_m",
                                "controller.u -> plant.u"]
    assert plan.dropped_connectors == ACAC_DIAGNOSTICS
    assert (plan.kept_parameters, plan.dropped_parameters) == (["Ts"], ["feedforward"])
    assert plan.added_connectors == {}
    # no units in the FMU: the connectors keep the system's, and the swap says so
    assert plan.connected["u"].unit == "V" and plan.connected["theta_m"].unit == "rad"
    assert plan.notes == ["PiController declares no unit for theta_ref [rad], theta_m [rad], u [V], e [rad]: the "
                          "connectors keep the system's units in brackets; check that it computes in them"]


def test_inputs_and_outputs_the_system_did_not_declare_are_added(structure):
    plan = plan_swap(structure, "controller", _pi(u_p=_var("u_p", "output", unit="V"),
                                                  k=_var("k", "output", "Integer")))
    assert plan.refused == []
    assert {n: (d.kind, d.type, d.unit) for n, d in plan.added_connectors.items()} == {
        "u_p": ("output", "Real", "V"), "k": ("output", "Integer", None)}


@pytest.mark.parametrize("replace, says", [
    ({"u": _var("u", "output", "Integer")}, "connection controller.u -> plant.u: type: PiController's u is Integer, "
                                            "plant.u is Real"),
    ({"u": _var("u", "output", "Boolean")}, "connection controller.u -> plant.u: type: PiController's u is Boolean, "
                                            "plant.u is Real"),
    ({"u": _var("u", "input")}, "connection controller.u -> plant.u: causality: PiController's u is an input, the "
                                "connection needs an output"),
    ({"theta_m": _var("theta_m", "output")}, "connection plant.theta_m -> controller.theta_m: causality: "
                                             "PiController's theta_m is an output, the connection needs an input"),
    ({"u": _var("u", "output", unit="mV")}, "connection controller.u -> plant.u: unit: PiController's u is in 'mV', "
                                            "plant.u in 'V' (the master does not convert units)"),
    ({"u": None, "U": _var("U", "output")}, "connection controller.u -> plant.u: PiController has no variable 'u'; "
                                            "did you mean 'U'?"),
    ({"u": _var("u", "local")}, "connection controller.u -> plant.u: PiController's u has causality 'local'"),
    ({"Ts": _var("Ts", "parameter", "Integer")}, "parameter Ts (SystemStructure.ssd:93, set 'sine_facac'): type: the "
                                                 "parameter set gives a Real, PiController's Ts is Integer"),
    ({"Ts": _var("Ts", "output")}, "parameter Ts (SystemStructure.ssd:93, set 'sine_facac'): PiController: Ts "
                                   "(output, initial=\"calculated\") cannot be set: FMI 2.0 lets a master set inputs "
                                   "and variables with initial=\"exact\" or \"approx\" before initialization"),
])
def test_what_cannot_connect_is_refused_with_the_reason(structure, replace, says):
    plan = plan_swap(structure, "controller", _pi(**replace))
    assert says in plan.refused, plan.refused


def test_an_unknown_component_gets_the_closest_name(structure):
    assert plan_swap(structure, "controler", _pi()).refused == [
        "the system has no component 'controler' (components: scenario, controller, plant); did you mean 'controller'?"]


def test_the_plant_swapped_for_one_with_its_interface_keeps_everything(structure):
    plant = [_var(n, "input", unit=u) for n, u in (("u", "V"), ("T_d", "N.m"))]
    plant += [_var(n, "output", unit=u) for n, u in (("theta_m", "rad"), ("omega_m", "rad/s"), ("theta_1", "rad"),
                                                     ("theta_2", "rad"), ("omega_1", "rad/s"), ("omega_2", "rad/s"),
                                                     ("i_1", "A"), ("i_2", "A"), ("tau_1", "N.m"), ("tau_2", "N.m"))]
    plan = plan_swap(structure, "plant", _info(*plant, _var("J_m", "parameter", unit="kg.m2")))
    assert (plan.refused, plan.dropped_connectors, plan.added_connectors, plan.notes) == ([], [], {}, [])
    assert len(plan.connected) == 12 and plan.connections == ["controller.u -> plant.u", "scenario.T_d -> plant.T_d",
                                                              "plant.theta_m -> controller.theta_m"]


