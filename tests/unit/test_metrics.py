"""The metric functions on signals with known answers."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from dmservo.studies.metrics import contact_metrics, largest_error, limit_cycle, saturated_from_command, step_metrics, tracking_metrics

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
    from dmservo.studies.metrics import UNITS, contact_metrics, scenario_metric_names

    t = np.linspace(0.0, 1.0, 101)
    z = np.zeros_like(t)
    names = set(scenario_metric_names(0)) | set(scenario_metric_names(1)) | set(contact_metrics(t, z, z, z, z))
    assert names == set(UNITS)


# -- the limit-cycle detector and the largest error ------------------------------------------------
def bang_bang(t, period, amplitude=0.3, u_max=50.0):
    """An error oscillating at ``period`` with a command that switches between the limits."""
    e = amplitude * np.sin(2 * np.pi * t / period)
    u = np.where(np.sin(2 * np.pi * t / period + np.pi) >= 0, u_max, -u_max)
    return e, u, np.ones_like(t, dtype=bool)


def test_a_bang_bang_oscillation_is_a_limit_cycle_with_its_period():
    t = np.arange(0.0, 10.0 + 5e-4, 1e-3)
    e, u, sat = bang_bang(t, 0.25)
    lc = limit_cycle(t, e, u, sat, np.ones_like(t), t_disturbance=5.0)
    assert lc["limit_cycle"] == 1.0
    assert lc["cycle_period"] == pytest.approx(0.25, abs=2e-3)
    assert lc["cycle_window_start"] == pytest.approx(2.0)  # the phase before the disturbance comes first
    assert lc["cycle_peak_to_peak"] == pytest.approx(0.6, rel=1e-3)
    assert lc["cycle_saturated_share"] == 1.0


def test_a_settled_run_a_small_oscillation_and_a_saturated_tracking_error_are_not_limit_cycles():
    t = np.arange(0.0, 10.0 + 5e-4, 1e-3)
    settled = limit_cycle(t, 0.01 * np.exp(-t), np.zeros_like(t), np.zeros_like(t, bool), np.ones_like(t), 5.0)
    assert settled["limit_cycle"] == 0.0 and math.isnan(settled["cycle_period"])
    e, u, sat = bang_bang(t, 0.25, amplitude=0.01)  # bang-bang, but swinging less than 0.04 rad
    assert limit_cycle(t, e, u, sat, np.ones_like(t), 5.0)["limit_cycle"] == 0.0
    # the command saturated half of the time, reversing with the reference (a reference that asks
    # for more than u_max), not on its own: a periodic tracking error, no limit cycle
    r = np.sin(2 * np.pi * t)
    u = np.clip(200.0 * np.cos(2 * np.pi * t), -50.0, 50.0)
    lc = limit_cycle(t, 0.2 * np.cos(2 * np.pi * t), u, np.abs(u) >= 50.0, r, 5.0)
    assert lc["cycle_saturated_share"] > 0.5 and lc["cycle_reversals"] <= lc["cycle_reference_reversals"] + 1
    assert lc["limit_cycle"] == 0.0


def test_a_cycle_that_starts_after_the_disturbance_is_found_at_the_end():
    t = np.arange(0.0, 10.0 + 5e-4, 1e-3)
    e, u, sat = bang_bang(t, 0.2)
    after = t >= 5.0
    lc = limit_cycle(t, np.where(after, e, 0.0), np.where(after, u, 0.0), sat & after, np.ones_like(t), 5.0)
    assert lc["limit_cycle"] == 1.0 and lc["cycle_window_start"] == pytest.approx(7.0)


def test_saturation_is_read_from_the_command_where_there_is_no_flag():
    u = np.array([0.0, 50.0, 20.0, -50.0, -50.0, 10.0])
    assert saturated_from_command(u).tolist() == [False, True, False, True, True, False]
    assert not saturated_from_command(np.zeros(4)).any()


@pytest.mark.parametrize("plant, period", [({"w": 2.5}, 0.28), ({"J_m": 0.042}, 0.20)])
def test_the_two_known_limit_cycles_of_the_step_are_found(plant, period):
    """Step with bias w x 0.5 and J_m x 1.5 (the regime of Assumption 1): sustained bang-bang
    cycles from the first second; with the flag and with saturation read from u alike."""
    from dmservo.studies import closed_loop

    r = closed_loop.run("step_acac", plant=plant, base_step=0.01)
    for sat in (r["saturated"], saturated_from_command(r["u"])):
        lc = limit_cycle(r["time"], r["e"], r["u"], sat, r["theta_ref"], t_disturbance=5.0)
        assert lc["limit_cycle"] == 1.0, lc
        assert lc["cycle_period"] == pytest.approx(period, abs=0.02)
        assert lc["cycle_peak_to_peak"] > 0.4 and lc["cycle_saturated_share"] > 0.9


@pytest.mark.parametrize("system", ["step_acac", "sine_facac"])
def test_the_paper_systems_settle_and_track_without_a_limit_cycle(system):
    from dmservo.studies import closed_loop

    r = closed_loop.run(system, base_step=0.01)
    lc = limit_cycle(r["time"], r["e"], r["u"], r["saturated"], r["theta_ref"], t_disturbance=5.0)
    assert lc["limit_cycle"] == 0.0, lc


def test_the_largest_error_is_named_with_the_contact_state_and_the_command():
    t = np.arange(0.0, 3.0, 0.01)
    e = np.where(np.abs(t - 2.0) < 1e-9, 0.3, 0.01)
    tau_1 = np.where((t > 1.9) & (t < 1.95), 0.0, 10.0)  # both gears out over (1.9, 1.95), then gear 1 back
    tau_2 = np.where(t > 1.8, 0.0, -10.0)
    u = np.where(t >= 1.99, 50.0, 5.0)
    run = {"time": t, "e": e, "theta_ref": np.ones_like(t), "u": u, "saturated": u >= 50.0,
           "tau_1": tau_1, "tau_2": tau_2}
    le = largest_error(run, t_disturbance=1.0)
    assert le["time"] == pytest.approx(2.0) and le["e"] == 0.3
    assert le["gear_1_in_contact"] and not le["gear_2_in_contact"] and le["saturated"]
    assert "gear 1 re-engaged at 1.950 s" in le["why"] and "command saturated at +50 V" in le["why"]
    assert "1.000 s after the disturbance" in le["why"] and "reference at rest" in le["why"]
