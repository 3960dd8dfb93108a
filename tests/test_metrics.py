"""The metric functions on signals with known answers."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from dmservo.metrics import contact_metrics, step_metrics, tracking_metrics

TAU = 0.2  # s, time constant of the first-order test response
DT = 1e-4  # s, sampling of the test signals
TOL = 1e-3  # s / % / rad: interpolation error on this grid is far below


def first_order(t, t_step=0.0, t_dist=5.0, dip=0.1, tau=TAU):
    y = np.where(t >= t_step, 1.0 - np.exp(-(t - t_step) / tau), 0.0)
    # a disturbance that pushes the output down by `dip` and decays with the same tau
    y = y - np.where(t >= t_dist, dip * (t - t_dist) / tau * np.exp(1 - (t - t_dist) / tau), 0.0)
    return y


def test_first_order_step_response_has_the_textbook_metrics():
    t = np.arange(0.0, 10.0 + DT / 2, DT)
    y = first_order(t)
    u = np.full_like(t, 2.0)
    m = step_metrics(t, y, u)
    assert m["rise_time"] == pytest.approx(TAU * math.log(9.0), abs=TOL)
    assert m["overshoot"] == 0.0
    assert m["settling_time"] == pytest.approx(TAU * math.log(50.0), abs=TOL)
    assert abs(m["steady_state_error"]) < 1e-9
    # the dip te^(1-t/tau) peaks at t = tau with value dip
    assert m["disturbance_deviation"] == pytest.approx(0.1, abs=1e-6)
    assert m["u_max_abs"] == 2.0 and m["u_rms"] == pytest.approx(2.0)
    # back within 2 %: dip * s e^(1-s) = 0.02 with s = (t - 5)/tau beyond the peak
    s = brentq(lambda s: s * math.exp(1 - s) - 0.2, 1.0, 50.0)
    assert m["recovery_time"] == pytest.approx(s * TAU, abs=TOL)


def test_overshoot_and_a_response_that_never_settles():
    t = np.arange(0.0, 10.0, 1e-3)
    zeta, wn = 0.3, 10.0
    wd = wn * math.sqrt(1 - zeta**2)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
    m = step_metrics(t, y, np.zeros_like(t))
    assert m["overshoot"] == pytest.approx(100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2)), rel=1e-3)
    never = step_metrics(t, 0.5 * np.ones_like(t), np.zeros_like(t))
    assert math.isnan(never["settling_time"]) and math.isnan(never["rise_time"])


def test_pure_sine_error_has_rms_amplitude_over_root_two():
    t = np.arange(0.0, 10.0 + 1e-4, 1e-4)
    e = np.where(t < 5.0, 0.05 * np.sin(2 * np.pi * t), 0.2 * np.sin(2 * np.pi * t))
    m = tracking_metrics(t, e)
    assert m["rms_error_before"] == pytest.approx(0.05 / math.sqrt(2), rel=1e-4)
    assert m["max_error_before"] == pytest.approx(0.05, rel=1e-6)
    assert m["rms_error_after"] == pytest.approx(0.2 / math.sqrt(2), rel=1e-3)
    assert m["max_error_disturbance_second"] == pytest.approx(0.2, rel=1e-6)


def test_bad_signals_are_refused_with_a_clear_message():
    with pytest.raises(ValueError, match="one length"):
        tracking_metrics([0, 1, 2], [0, 1])
    with pytest.raises(ValueError, match="increasing"):
        tracking_metrics([0, 2, 1], [0, 1, 2])
    with pytest.raises(ValueError, match="non-zero"):
        step_metrics([0, 1], [0, 1], [0, 0], reference=0.0)


def test_contact_metrics_count_gaps_crossings_and_sticks():
    t = np.arange(10) * 0.1
    # gear 1: in contact forward, out for 3 samples, back on the same flank
    tau_1 = np.array([5.0, 4.0, 0.0, 0.0, 0.0, 3.0, 2.0, 2.0, 2.0, 2.0])
    # gear 2: backward, out for 2 samples, then on the forward flank (it crossed the gap)
    tau_2 = np.array([-5.0, -4.0, -3.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    omega_1 = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0])  # stuck from the start, then again
    omega_2 = np.ones(10)
    m = contact_metrics(t, tau_1, tau_2, omega_1, omega_2)
    assert m["gear_1_out_share"] == pytest.approx(0.3) and m["gear_2_out_share"] == pytest.approx(0.2)
    assert m["both_out_share"] == pytest.approx(0.2)
    assert (m["contact_changes_1"], m["contact_changes_2"]) == (2, 2)
    assert (m["flank_crossings_1"], m["flank_crossings_2"]) == (0, 1)
    assert (m["stick_events_1"], m["stick_events_2"]) == (2, 0)
    assert m["stick_share_1"] == pytest.approx(0.5) and m["stick_share_2"] == 0.0


def test_every_metric_has_its_unit():
    from dmservo.metrics import UNITS, contact_metrics, scenario_metric_names

    t = np.linspace(0.0, 1.0, 101)
    z = np.zeros_like(t)
    names = set(scenario_metric_names(0)) | set(scenario_metric_names(1)) | set(contact_metrics(t, z, z, z, z))
    assert names == set(UNITS)
