"""The scenario: pure signals (fast) and ServoScenario.fmu (integration, run with fmpy)."""
from __future__ import annotations

import math

import pytest

from fmus.scenario.signals import SINES, STEP, ScenarioParameters, Sine, disturbance, reached, reference


# -- signals ------------------------------------------------------------------------------------------
def test_default_is_the_papers_tracking_scenario():
    p = ScenarioParameters()
    for t in (0.0, 0.1, 0.37, 2.5, 7.9):
        assert reference(t, p) == pytest.approx(math.sin(2 * math.pi * t) + math.sin(0.5 * math.pi * t), abs=1e-15)
    assert disturbance(4.999, p) == 0.0 and disturbance(5.0, p) == 8.0 and disturbance(9.0, p) == 8.0


def test_step_scenario():
    p = ScenarioParameters(reference=STEP, step_amplitude=1.0, step_time=0.0, disturbance=5.0)
    assert [reference(t, p) for t in (0.0, 1.0, 10.0)] == [1.0, 1.0, 1.0]
    p = ScenarioParameters(reference=STEP, theta_0=0.5, step_amplitude=2.0, step_time=1.0)
    assert [reference(t, p) for t in (0.999, 1.0, 3.0)] == [0.5, 2.5, 2.5]
    assert disturbance(5.0, ScenarioParameters(disturbance=5.0)) == 5.0


def test_a_smoothed_step_is_a_ramp_to_the_same_height():
    p = ScenarioParameters(reference=STEP, theta_0=0.5, step_amplitude=-2.0, step_time=1.0, step_rate=4.0)
    assert [reference(t, p) for t in (0.5, 1.0, 1.25, 1.5, 3.0)] == pytest.approx([0.5, 0.5, -0.5, -1.5, -1.5])
    assert ScenarioParameters(step_rate=-1.0).problems() and not ScenarioParameters(step_rate=0.0).problems()


def test_an_accumulated_float_time_reaches_the_step_at_the_same_communication_point():
    t = 0.0
    for _ in range(5000):
        t += 0.001  # what fmpy's SSP runner does
    assert t != 5.0 and reached(t, 5.0)
    assert not reached(5.0 - 1e-6, 5.0)


def test_sum_of_sines_and_problems():
    p = ScenarioParameters(reference=SINES, theta_0=1.0, sines=(Sine(2.0, 1.0, math.pi / 2),))
    assert reference(0.0, p) == pytest.approx(3.0)
    assert ScenarioParameters(reference=7).problems() == ["reference = 7: expected one of 0 (step), 1 (sum of sines)"]


