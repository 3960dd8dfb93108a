"""The sample-period study (dmservo.studies.ts_study): the catalogue's systems through the one loop,
measured with dmservo.studies.metrics."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dmservo.studies import closed_loop, ts_study
from fmus.controller.law import AcacParameters
from ssp import catalogue

PLANT_SINE_PEAK = 0.1  # rad, peak |e| after 1 s with the pure plant model (measured 0.015-0.02)
PLANT_STEP_END = 0.05  # rad, |e(10 s)| with the pure plant model (measured 0.008)
#: rad, peak |e| after 1 s in the default regime, where the gears open (measured 0.17-0.18 after 5 s)
ALTERNATING_SINE_PEAK = 0.3
BAND = 0.02  # rad, 2 % of the unit step


@pytest.mark.parametrize("regime, sine_peak", [("preloaded", PLANT_SINE_PEAK), ("alternating", ALTERNATING_SINE_PEAK)])
@pytest.mark.parametrize("controller", catalogue.CONTROLLERS)
def test_pure_plant_loop_is_stable_at_the_default_Ts(controller, regime, sine_peak):
    law = AcacParameters()
    step = ts_study.run_case("step", controller, law, regime)
    sine = ts_study.run_case("sine", controller, law, regime)
    print(f"{controller}: step {step}\n sine {sine}")
    assert "diverged" not in step and "diverged" not in sine
    assert step["settling_time"] < 1.0 and abs(step["e_end"]) < PLANT_STEP_END
    assert sine["max_error_before"] < sine_peak and sine["max_error_after"] < sine_peak


def test_the_settling_time_is_the_last_exit_from_the_band_between_samples():
    """The study's settling time is metrics.py's: the response leaves the 2 % band for the last
    time between the last sample outside it and the next one (and stays inside until 5 s)."""
    law = AcacParameters()
    m = ts_study.run_case("step", "acac", law)
    r = closed_loop.run("step_acac", base_step=law.Ts)
    t, e = r["time"], r["theta_m"] - 1.0
    before = t < 5.0
    last_out = t[before][np.abs(e[before]) > BAND][-1]
    assert last_out < m["settling_time"] < last_out + law.Ts
    assert m["overshoot"] == pytest.approx(100.0 * max(0.0, r["theta_m"][before].max() - 1.0), abs=1e-12)
    assert m["e_end"] == e[-1]


def test_saturated_samples_are_counted_from_one_second():
    law = replace(AcacParameters(), u_max=20.0)
    m = ts_study.run_case("sine", "acac", law)
    r = closed_loop.run("sine_acac", controller={"u_max": 20.0}, base_step=law.Ts)
    late = r["time"] >= 1.0
    assert m["saturated_pct"] == pytest.approx(100.0 * np.mean(np.abs(r["u"][late]) >= 20.0))
    assert m["saturated_pct"] > 0.0


def test_substeps_and_jacobi_run_the_loop_on_the_finer_grid():
    law = AcacParameters()
    gs = ts_study.run_case("sine", "facac", law, stop_time=2.0, substeps=2)
    jacobi = ts_study.run_case("sine", "facac", law, stop_time=2.0, substeps=2, coupling="jacobi")
    assert gs["max_error_before"] != jacobi["max_error_before"]  # half a sample of delay
    with pytest.raises(ValueError, match="substeps = 0"):
        ts_study.run_case("sine", "facac", law, substeps=0)


def test_a_diverged_run_is_reported_as_such(monkeypatch):
    monkeypatch.setattr(ts_study, "DIVERGED_RAD", 0.5)  # the unit step passes 0.5 rad
    assert ts_study.run_case("step", "acac", AcacParameters()) == {"diverged": 1.0}
    table = ts_study.format_table([(0.01, "ACAC", "step", {"diverged": 1.0}, 0.0),
                                   (0.01, "ACAC", "sine", ts_study.run_case("sine", "acac", AcacParameters(),
                                                                            stop_time=6.0), 0.0)])
    assert "| 10 | ACAC | diverged |" in table


def test_parameters_for_scales_the_g_box_with_Ts_squared():
    assert ts_study.parameters_for(ts_study.TS_REF) == AcacParameters()
    p = ts_study.parameters_for(0.02)
    d = AcacParameters()
    assert p.Ts == 0.02 and p.g0_max == pytest.approx(4 * d.g0_max) and p.g1_0 == pytest.approx(4 * d.g1_0)
    assert ts_study.parameters_for(0.02, scale_box=False) == replace(d, Ts=0.02)


def test_the_command_prints_the_table(capsys):
    assert ts_study.main(["--periods", "0.01", "--stop-time", "6"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0].startswith("| Ts (ms) | law | step: settling (s) |")
    assert [line.split(" | ")[:2] for line in lines[2:4]] == [["| 10", "ACAC"], ["| 10", "FACAC"]]
