"""The plant refuses a state it cannot be in, and never returns a non-finite number as a result.

FMU states (``fmi2SetFMUstate``, ``fmi2DeSerializeFMUstate``: JSON a host may keep, edit or get
corrupted): modes outside -1/0/1, modes that do not hold at the state (a gear in contact with its
gap open), states beyond any run's (1e300), outputs that disagree with the integrator's state;
each refused, leaving the instance as it was, while every state a run saves restores.  Model
Exchange: derivatives, event indicators and ``der(...)`` that overflow from finite states are an
error, as a co-simulation step's outputs are.  The slave class runs in this process (the wrapper
turns these exceptions into fmi2Error: tests/integration/test_native_wrapper.py); no FMU is built.
"""
from __future__ import annotations

import copy
import math

import pytest

from fmus.common.slave import FmuInputError
from fmus.plant.DualMotorPlant import DERIVATIVE_NAMES, DualMotorPlant

H = 0.01


def _started(me: bool = False) -> DualMotorPlant:
    s = DualMotorPlant(instance_name="plant", resources="", visible=False)
    if me:
        s.me_instantiate()
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    return s


def _drive(s: DualMotorPlant, k0: int, k1: int) -> list[float]:
    """Steps k0..k1 of a command that makes the gears cross the gap and the motors stick and slip."""
    for k in range(k0, k1):
        t = k * H
        s.u = 30.0 * math.sin(2 * math.pi * t) + (8.0 if (k // 40) % 2 else -8.0)
        s.do_step(t, H)
    return [s.theta_m, s.omega_m, s.theta_1, s.i_2, s.tau_1]


@pytest.mark.parametrize("what, change, says", [
    ("modes=[5,0,1,1]", lambda d: d["internal"]["integrator"].update(modes=[5, 0, 1, 1]),
     "modes = [5, 0, 1, 1] (expected 4 modes, each -1, 0 or 1)"),
    ("a Boolean mode", lambda d: d["internal"]["integrator"].update(modes=[True, 0, 1, 1]), "each -1, 0 or 1"),
    ("x=[1e300]*8", lambda d: d["internal"]["integrator"].update(x=[1e300] * 8),
     "(a state beyond +-1e+12, which no run of the plant reaches)"),
    ("theta_m published apart from the integrator", lambda d: d["variables"].update(theta_m=123.0),
     "outputs that disagree with its integrator's state: theta_m = 123.0 (its state gives "),
    ("gear 1 held in contact on the other flank", lambda d: d["internal"]["integrator"]["modes"].__setitem__(
        0, -d["internal"]["integrator"]["modes"][0] or 1), "the modes do not hold at the state: contact of gear 1"),
])
def test_a_state_the_plant_cannot_be_in_is_refused_and_changes_nothing(what, change, says):
    s, reference = _started(), _started()
    _drive(s, 0, 30)
    _drive(reference, 0, 30)
    good = s._get_fmu_state()
    bad = copy.deepcopy(good)
    change(bad)
    assert bad != good
    with pytest.raises((FmuInputError, ValueError)) as info:
        s._set_fmu_state(bad)
    assert says in str(info.value), str(info.value)
    assert _drive(s, 30, 60) == _drive(reference, 30, 60)  # as it was: bit-identical


def test_every_state_a_run_saves_restores():
    s, fresh = _started(), _started()
    modes = set()
    for k in range(300):
        _drive(s, k, k + 1)
        state = s._get_fmu_state()
        fresh._set_fmu_state(copy.deepcopy(state))  # never refused
        modes.add(tuple(state["internal"]["integrator"]["modes"]))
    assert len(modes) >= 4  # the run went through contact and stick/slip modes
    assert _drive(fresh, 300, 320) == _drive(s, 300, 320)


def test_model_exchange_never_returns_a_non_finite_number():
    s = _started(me=True)
    s.me_enter_continuous_time_mode()
    s.me_set_states([1e308] * 8)  # finite states: their products overflow in the model
    with pytest.raises(FmuInputError, match=r"fmi2GetDerivatives: not finite: der\(.*\) = -?inf"):
        s.me_get_derivatives()
    with pytest.raises(FmuInputError, match=r"fmi2GetReal: der\(omega_m\): not finite: der\(omega_m\) = -?inf"):
        getattr(s, "der(omega_m)")
    s.me_set_states([0.0] * 8)
    assert all(math.isfinite(v) for v in s.me_get_derivatives())
    assert all(math.isfinite(getattr(s, name)) for name in DERIVATIVE_NAMES)


def test_model_exchange_event_indicators_are_finite_or_an_error():
    s = _started(me=True)
    s.me_enter_continuous_time_mode()
    s.me_set_states([1e308] * 8)
    with pytest.raises(FmuInputError, match=r"fmi2GetEventIndicators: not finite: (contact|stick/slip) of "):
        s.me_get_event_indicators()
    # contact torques that overflow are refused where the states are set, which stay as they were
    before = s.me_get_states()
    with pytest.raises(FmuInputError, match="fmi2SetContinuousStates: not finite: tau_1 = inf"):
        s.me_set_states([1e308, 0.0, 0.0, 0.0, -1e308, 0.0, 0.0, 0.0])
    assert s.me_get_states() == before
