"""How ``dmservo paper`` decides a claim: not on runs whose commands are bit-identical, not before
the commands differ, not while both sit on the same limit, not on a run that limit-cycles; and
the robustness count (no FMU built: synthetic runs and the in-process loop)."""
from __future__ import annotations

import numpy as np
import pytest

from dmservo.studies.metrics import start_saturation_end, startup_error
from dmservo.studies.paper.claims import claim_summary, decidable, robustness_verdict, startup_after_saturation


def run(u, e=None, saturated=None, dt=0.01):
    u = np.asarray(u, dtype=float)
    t = np.arange(len(u)) * dt
    return {"time": t, "u": u, "e": np.zeros_like(u) if e is None else np.asarray(e, float),
            "saturated": np.abs(u) >= 50.0 if saturated is None else np.asarray(saturated)}


def test_identical_commands_are_not_decidable_however_different_the_label():
    a = run([50.0, 50.0, 10.0, 5.0, 1.0])
    ok, why = decidable(a, run([50.0, 50.0, 10.0, 5.0, 1.0]), (0.0, 0.04))
    assert not ok and "bit-identical over [0, 0.04] s" in why
    # identical over the window, different after it: still the same run where the metric reads
    ok, why = decidable(a, run([50.0, 50.0, 10.0, 5.0, 2.0]), (0.0, 0.03))
    assert not ok and "bit-identical" in why


def test_a_value_taken_before_the_commands_differ_is_not_decidable():
    a, f = run([50.0, 50.0, 10.0, 5.0]), run([50.0, 50.0, 12.0, 5.0])
    ok, why = decidable(a, f, (0.0, 0.03), instants=(0.01, 0.01))
    assert not ok and "before the commands first differ (0.020 s)" in why
    ok, why = decidable(a, f, (0.0, 0.03), instants=(0.01, 0.03))
    assert ok and "first differ at 0.020 s" in why


def test_both_commands_on_the_same_limit_throughout_the_window_is_not_decidable():
    a, f = run([10.0, 50.0, 50.0, 50.0, 3.0]), run([12.0, 50.0, 50.0, 50.0, 4.0])
    ok, why = decidable(a, f, (0.01, 0.03))
    assert not ok and "same limit throughout [0.010, 0.030] s" in why
    assert decidable(a, f, (0.0, 0.04))[0]  # the window holds samples where they differ unsaturated
    g = run([12.0, 50.0, -50.0, 50.0, 4.0])
    assert decidable(a, g, (0.01, 0.03))[0]  # on opposite limits the plant saw different inputs


def test_the_sine_start_up_is_read_after_both_commands_leave_saturation():
    # the first row holds the controller's start value (not saturated), then 3 saturated samples
    a = run([0.0, 50.0, 50.0, 50.0, 30.0, 20.0, 10.0], e=[0.0, -0.3, -0.2, -0.1, 0.05, 0.02, 0.0])
    f = run([0.0, 50.0, 50.0, 50.0, 50.0, 20.0, 10.0], e=[0.0, -0.3, -0.2, -0.1, 0.04, 0.03, 0.0])
    assert start_saturation_end(a["time"], a["saturated"]) == pytest.approx(0.04)
    assert start_saturation_end(f["time"], f["saturated"]) == pytest.approx(0.05)
    s = startup_after_saturation(a, f, t_end=1.0)
    assert s["from"] == pytest.approx(0.05) and (s["acac"], s["facac"]) == (0.02, 0.03)
    # per run (the sweep's column max_error_startup): from its own end of saturation
    assert startup_error(a["time"], a["e"], a["saturated"]) == 0.05


def test_robustness_counts_variants_held_without_a_cycle_first():
    def row(acac_cycles, facac_cycles, acac, facac, identical=False):
        return {"acac_sine_cycles": acac_cycles, "facac_sine_cycles": facac_cycles, "acac_sine_rms": acac,
                "facac_sine_rms": facac, "sine_commands_identical": identical}

    rb = {"a": row(False, False, 0.02, 0.01), "b": row(True, False, 0.5, 0.05), "c": row(False, False, 0.03, 0.04)}
    r = robustness_verdict(rb, "sine", "sine_rms")
    assert (r["acac_held"], r["facac_held"], r["verdict"]) == (2, 3, "holds")
    # equal counts: the worst error over the variants where neither cycles decides (b is left out)
    rb["b"] = row(True, True, 0.5, 0.05)
    r = robustness_verdict(rb, "sine", "sine_rms")
    assert (r["common"], r["acac"], r["facac"], r["verdict"]) == (2, 0.03, 0.04, "does not hold")
    same = {k: {**v, "sine_commands_identical": True} for k, v in rb.items()}
    assert robustness_verdict(same, "sine", "sine_rms")["verdict"] == "not decidable here"


def test_the_summary_gives_one_verdict_per_claim_with_where_it_is_not_decidable():
    def row(claim, figure, verdict, regime="alternating", reading="literal", why="w"):
        return {"claim": claim, "figure": figure, "verdict": verdict, "regime": regime, "reading": reading,
                "acac": 2.0, "facac": 1.0, "why": why, "metric": "m"}

    rows = [row("quicker response", "Fig. 4", "not decidable here", why="the applied commands are bit-identical"),
            row("quicker response", "sine", "holds"), row("quicker response", "sine", "holds", reading="reset"),
            row("higher steady accuracy", "sine", "holds"), row("higher steady accuracy", "ramp", "does not hold"),
            row("stronger anti-interference", "Fig. 4", "not decidable here")]
    s = {x["claim"]: x for x in claim_summary(rows)}
    assert s["quicker response"]["verdict"] == "holds"
    assert "not decidable on Fig. 4 (the applied commands are bit-identical)" in s["quicker response"]["line"]
    assert s["higher steady accuracy"]["verdict"] == "mixed"
    assert s["stronger anti-interference"]["verdict"] == "not decidable here"
    assert s["better robustness"]["verdict"] == "not decidable here" and s["better robustness"]["of"] == 0


def test_fig4s_two_runs_are_one_run_and_so_not_decidable():
    """The paper's step: FACAC's only difference, u_f = 115 V at k = 0, is clipped to u_max like
    ACAC's command, so the applied commands are bit-identical over the whole run."""
    from dmservo.studies import closed_loop

    a, f = closed_loop.run("step_acac", base_step=0.01), closed_loop.run("step_facac", base_step=0.01)
    ok, why = decidable(a, f, (0.0, 10.0))
    assert not ok and "bit-identical" in why
    s, g = closed_loop.run("sine_acac", base_step=0.01), closed_loop.run("sine_facac", base_step=0.01)
    assert decidable(s, g, (1.0, 5.0))[0]
