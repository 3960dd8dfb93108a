"""Unit tests of the pure ACAC/FACAC law (no FMI): RLS, projection, (15)-(17), closed loops
(the loops with the pure plant at other sample periods: test_ts_study.py)."""
from __future__ import annotations

import json
import math
import random
from dataclasses import replace

import pytest

from fmus.controller.law import (
    G0,
    G1,
    L1,
    L2,
    RLS_GUARD_EXCITATION,
    RLS_GUARD_NONE,
    RLS_GUARD_TRACE,
    AcacLaw,
    AcacParameters,
    Rls,
    project,
)

# Tolerances and bars, named once
RLS_RECOVERY = 1e-6  # the bar for the recovered coefficients
HAND_COMPUTATION_RTOL = 1e-12
STEP_BAND = 0.02  # rad, 2 % of the unit step
LINEAR_SINE_PEAK = 0.05  # rad, peak |e| after 1 s with the in-process linear plant

WIDE_BOX = dict(f1_min=-10.0, f1_max=10.0, f2_min=-10.0, f2_max=10.0, g0_min=1e-9, g0_max=10.0,
                g1_min=-10.0, g1_max=10.0)


def wide(**kw) -> AcacParameters:
    return replace(AcacParameters(), **WIDE_BOX, **kw)


# ---------------------------------------------------------------------------------------------
# RLS and projection
# ---------------------------------------------------------------------------------------------
def difference_equation(theta, n, seed=1, u_amp=1.0):
    """y(k) = f1 y(k-1) + f2 y(k-2) + g0 u(k-1) + g1 u(k-2) with white u: (phis, ys)."""
    rng = random.Random(seed)
    f1, f2, g0, g1 = theta
    y1 = y2 = u1 = u2 = 0.0
    out = []
    for _ in range(n):
        y = f1 * y1 + f2 * y2 + g0 * u1 + g1 * u2
        out.append(([y1, y2, u1, u2], y))
        y2, y1 = y1, y
        u2, u1 = u1, rng.uniform(-u_amp, u_amp)
    return out


@pytest.mark.parametrize("theta, p, n, u_amp", [
    # a stable system, box wide open, P(0) = I
    ([1.5, -0.7, 0.5, 0.3], wide(P0_g=1.0), 1000, 1.0),
    # the plant's characteristic model at Ts = 10 ms (an integrator: f1 + f2 = 1) with every
    # default (box, P(0), the paper's lambda; white input: the excitation guard never acts)
    ([1.87, -0.87, 3e-4, 1.5e-4], AcacParameters(), 10_000, 50.0),
])
def test_rls_recovers_the_coefficients_under_persistent_excitation(theta, p, n, u_amp):
    rls = Rls(p.theta0(), p.P0(), p.box())
    for phi, y in difference_equation(theta, n, u_amp=u_amp):
        rls.update(phi, y, p.lambda_rls, p.P_trace_max, p.eta, p.gs_pole_max)
    err = max(abs(a - b) / max(1.0, abs(b)) for a, b in zip(rls.theta, theta))
    assert err < RLS_RECOVERY, (rls.theta, theta)
    assert rls.n_resets == 0


def test_projection_clips_to_the_box_and_bounds_the_golden_section_pole():
    box = AcacParameters().box()
    assert project([3.0, 0.0, 1.0, -1.0], box) == [2.0, -0.5134, 1e-3, 0.0]
    assert project([1.0, -2.0, 0.0, 0.0], box) == [1.4331, -1.0, 1e-4, 0.0]
    inside = [1.8, -0.8, 5e-4, 1e-4]
    assert project(inside, box) == inside
    # the guard: |g1| <= 0.9*(g0 + eta)
    eta = 1.8e-4
    out = project([1.8, -0.8, 1e-4, 9e-4], box, eta, 0.9)
    assert out[G1] == pytest.approx(0.9 * (1e-4 + eta), rel=1e-15)


def test_every_estimate_stays_in_its_box_whatever_the_data():
    p = AcacParameters()
    box = p.box()
    rls = Rls(p.theta0(), p.P0(), box)
    rng = random.Random(7)
    for k in range(5000):
        scale = 10.0 ** rng.uniform(-6, 3)
        phi = [rng.gauss(0, scale) for _ in range(4)]
        y = rng.gauss(0, 10.0 ** rng.uniform(-6, 3))
        rls.update(phi, y, p.lambda_rls, p.P_trace_max, p.eta, p.gs_pole_max)
        for v, (lo, hi) in zip(rls.theta, box):
            assert lo <= v <= hi, (k, rls.theta)
        assert abs(rls.theta[G1]) <= p.gs_pole_max * (rls.theta[G0] + p.eta) * (1 + 1e-15)
    assert rls.n_updates + rls.n_resets == 5000


@pytest.mark.parametrize("guard", [RLS_GUARD_EXCITATION, RLS_GUARD_TRACE])
def test_covariance_stays_bounded_over_1e5_samples_of_constant_output(guard):
    p = replace(AcacParameters(), rls_guard=guard)
    law = AcacLaw(p)
    for _ in range(100_000):
        law.sample(1.0, 1.0)  # plant at rest at the reference: constant output, u = 0
    P = law.rls.P
    trace = sum(P[5 * i] for i in range(4))
    assert math.isfinite(trace) and trace <= sum(p.P0()[5 * i] for i in range(4)) * (1 + 1e-12) \
        if guard == RLS_GUARD_EXCITATION else trace <= p.P_trace_max * (1 + 1e-12)
    assert all(P[4 * i + j] == P[4 * j + i] for i in range(4) for j in range(4))  # exactly symmetric
    assert all(P[5 * i] >= 0.0 for i in range(4))
    assert law.rls.n_resets == 0
    if guard == RLS_GUARD_EXCITATION:  # every update at rest is unexcited: no forgetting in any
        assert law.rls.n_unexcited == law.rls.n_updates == 100_000 - 2 and law.rls.n_trace_limits == 0
    else:
        assert law.rls.n_trace_limits > 0 and law.rls.n_unexcited == 0
    assert all(math.isfinite(v) for v in law.theta)
    # without a guard (the paper as written) the same data makes P grow like lambda^-k
    free = AcacLaw(replace(p, rls_guard=RLS_GUARD_NONE))
    for _ in range(1000):
        free.sample(1.0, 1.0)
    assert sum(free.rls.P[5 * i] for i in range(4)) > 1e10


def paper_rls(theta, P, phi, y, lam):
    """The paper's update (after eq. 13), written out from its three lines with plain lists:
    K = P phi / (lam + phi^T P phi), theta += K (y - phi^T theta), P = (I - K phi^T) P / lam."""
    n = len(theta)
    Pphi = [sum(P[i][j] * phi[j] for j in range(n)) for i in range(n)]
    K = [v / (lam + sum(phi[i] * Pphi[i] for i in range(n))) for v in Pphi]
    eps = y - sum(phi[i] * theta[i] for i in range(n))
    theta = [theta[i] + K[i] * eps for i in range(n)]
    IKphi = [[(1.0 if i == j else 0.0) - K[i] * phi[j] for j in range(n)] for i in range(n)]
    P = [[sum(IKphi[i][m] * P[m][j] for m in range(n)) / lam for j in range(n)] for i in range(n)]
    return theta, P


def test_the_default_estimator_is_the_papers_rls_wherever_the_guard_does_not_act():
    """The default law in the loop with the pure plant (sine_facac, whose regressor always moves,
    then the step, whose loop comes to rest): each update is compared with the paper's formula
    applied to the same estimates and covariance, then projected onto the box as the law does (the
    projection moves the estimates only, never P).  Where the guard did not act the two agree to
    rounding; where it acted, the paper's formula with lambda = 1."""
    import fmus.controller.law as law_module
    from dmservo.studies import closed_loop

    p = AcacParameters()
    checked = {"paper": 0, "guard": 0}

    class Checked(Rls):
        __slots__ = ()

        def update(self, phi, y, lam, trace_max=math.inf, eta=0.0, pole_max=math.inf, dy_min=0.0, du_min=0.0):
            theta0, P0 = list(self.theta), [self.P[4 * i:4 * i + 4] for i in range(4)]
            before = self.n_unexcited
            super().update(phi, y, lam, trace_max, eta, pole_max, dy_min, du_min)
            acted = self.n_unexcited > before
            theta, P = paper_rls(theta0, P0, phi, y, 1.0 if acted else p.lambda_rls)
            theta = project(theta, self.box, eta, pole_max)
            scale = max(abs(v) for row in P for v in row)
            assert self.theta == pytest.approx(theta, rel=1e-9, abs=1e-15)
            assert max(abs(self.P[4 * i + j] - P[i][j]) for i in range(4) for j in range(4)) <= 1e-9 * scale
            checked["guard" if acted else "paper"] += 1

    original = law_module.Rls
    law_module.Rls = Checked
    try:
        closed_loop.run("sine_facac", base_step=0.01, pure=True)  # the source, whose Rls is replaced
        sine = dict(checked)
        closed_loop.run("step_acac", base_step=0.01, pure=True)
    finally:
        law_module.Rls = original
    assert sine["guard"] == 0 and sine["paper"] > 900  # the sine: the paper's update throughout
    assert checked["guard"] > 500  # the step at rest: the guard holds the forgetting off


def test_the_excitation_guard_acts_only_when_both_differences_are_below_their_thresholds():
    p = AcacParameters()
    args = (p.lambda_rls, math.inf, p.eta, p.gs_pole_max, p.excitation_dy, p.excitation_du)
    for phi, acts in (([1.0, 1.0, 5.0, 5.0], True),
                      ([1.0, 1.0 - 0.5 * p.excitation_dy, 5.0, 5.0 + 0.5 * p.excitation_du], True),
                      ([1.0, 1.0 - 2 * p.excitation_dy, 5.0, 5.0], False),
                      ([1.0, 1.0, 5.0, 5.0 + 2 * p.excitation_du], False)):
        rls = Rls(p.theta0(), p.P0(), p.box())
        rls.update(phi, 1.0, *args)
        assert rls.n_unexcited == int(acts), phi


# ---------------------------------------------------------------------------------------------
# The control law (15)-(17)
# ---------------------------------------------------------------------------------------------
HAND = dict(eta=2e-4, k_i_plus=80.0, k_i_minus=40.0, c_i=0.9, k_f=100.0, u_max=1e6, feedforward=True,
            f1_0=1.8, f2_0=-0.8, g0_0=5e-4, g1_0=3e-4)


def test_one_step_of_15_to_17_matches_a_hand_computation():
    p = replace(AcacParameters(), **HAND)
    law = AcacLaw(p)
    f1, f2, g0, g1 = 1.8, -0.8, 5e-4, 3e-4  # no RLS update before k = 2: the initial estimates
    l1, l2 = 0.3819660112501051, 0.6180339887498949
    assert (L1, L2) == pytest.approx((l1, l2), rel=1e-15)

    # k = 0: rest history y(-1) = y(0) = 0.1, r(-1) = y(0), e(-1) = 0, u_gs(-1) = u_i(-1) = 0
    u0 = law.sample(0.3, 0.1)
    e0 = 0.1 - 0.3
    ugs0 = -(l1 * f1 * e0) / (g0 + 2e-4)
    ui0 = -80.0 * e0  # e0 * (e0 - 0) > 0: |e| grows, k_i+
    uf0 = 100.0 * (0.3 - 0.1)
    assert (law.e, law.u_gs, law.u_i, law.u_f) == pytest.approx((e0, ugs0, ui0, uf0), rel=HAND_COMPUTATION_RTOL)
    assert u0 == pytest.approx(ugs0 + ui0 + uf0, rel=HAND_COMPUTATION_RTOL)
    # the same numbers worked out on paper: 0.381966*1.8*0.2/7e-4 + 16 + 20 = 196.440 + 36
    assert u0 == pytest.approx(232.440, abs=1e-3)

    # k = 1: |e| shrinks, k_i-
    u1 = law.sample(0.35, 0.2)
    e1 = 0.2 - 0.35
    ugs1 = -(l1 * f1 * e1 + l2 * f2 * e0 + g1 * ugs0) / (g0 + 2e-4)
    ui1 = 0.9 * ui0 - 40.0 * e1
    uf1 = 100.0 * (0.35 - 0.3)
    assert (law.e, law.u_gs, law.u_i, law.u_f) == pytest.approx((e1, ugs1, ui1, uf1), rel=HAND_COMPUTATION_RTOL)
    assert u1 == pytest.approx(ugs1 + ui1 + uf1, rel=HAND_COMPUTATION_RTOL)
    # ACAC: the same without u_f
    acac = AcacLaw(replace(p, feedforward=False))
    acac.sample(0.3, 0.1)
    assert acac.u_f == 0.0 and acac.u == pytest.approx(ugs0 + ui0, rel=HAND_COMPUTATION_RTOL)


def _integral_after(p, samples):
    law = AcacLaw(p)
    for r, y in samples:
        law.sample(r, y)
    return law


def test_logical_integral_switches_its_gain_with_the_error_trend():
    p = replace(AcacParameters(), k_i_plus=100.0, k_i_minus=10.0, ui_reset=False, u_max=1e6)
    grow = _integral_after(p, [(0.0, 0.0), (0.0, 0.1), (0.0, 0.3)])  # e = 0, 0.1, 0.3: growing
    assert grow.u_i == pytest.approx(-100.0 * 0.1 - 100.0 * 0.3)
    shrink = _integral_after(p, [(0.0, 0.0), (0.0, 0.3), (0.0, 0.1)])  # 0.3 then 0.1: shrinking
    assert shrink.u_i == pytest.approx(-100.0 * 0.3 - 10.0 * 0.1)
    # c < 1 forgets: u_i(k) = c u_i(k-1) - k_i e(k)
    leaky = _integral_after(replace(p, c_i=0.5), [(0.0, 0.0), (0.0, 0.1), (0.0, 0.3)])
    assert leaky.u_i == pytest.approx(0.5 * (-10.0) - 30.0)


def test_paper_reset_rule_zeroes_the_integral_while_the_reference_is_constant():
    samples = [(0.0, 0.0), (1.0, 0.0), (1.0, 0.1), (1.0, 0.2), (1.5, 0.4)]
    on = AcacLaw(replace(AcacParameters(), ui_reset=True, u_max=1e6))
    off = AcacLaw(replace(AcacParameters(), ui_reset=False, u_max=1e6))
    ui_on, ui_off = [], []
    for r, y in samples:
        on.sample(r, y)
        off.sample(r, y)
        ui_on.append(on.u_i)
        ui_off.append(off.u_i)
    # k=0: r(-1) = y(0) = r(0): constant reference, reset; k=1: the step, integrates; k=2, 3: reset;
    # k=4: the reference moves again and the integral restarts from 0 (its memory was reset)
    assert ui_on[0] == 0.0 and ui_on[2] == 0.0 and ui_on[3] == 0.0
    assert ui_on[1] == pytest.approx(-85.0 * (0.0 - 1.0))
    assert ui_on[4] == pytest.approx(-85.0 * (0.4 - 1.5))
    assert ui_off[3] == pytest.approx(85.0 * (1.0 + 0.9 + 0.8))  # without the rule it integrates
    assert ui_off[0] == 0.0  # e(0) = 0


def test_the_other_reading_of_16_integrates_while_the_reference_holds_and_resets_where_it_moves():
    samples = [(0.0, 0.0), (1.0, 0.0), (1.0, 0.1), (1.0, 0.2), (1.5, 0.4), (1.5, 0.5)]
    law = AcacLaw(replace(AcacParameters(), ui_literal=False, u_max=1e6))
    ui = []
    for r, y in samples:
        law.sample(r, y)
        ui.append(law.u_i)
    # k=0: r(-1) = r(0), integrates (e(0) = 0); k=1: the step, reset; k=2, 3: integrates; k=4: the
    # reference moves, reset; k=5: integrates from 0
    assert ui[0] == 0.0 and ui[1] == 0.0 and ui[4] == 0.0
    assert ui[3] == pytest.approx(85.0 * (0.9 + 0.8))
    assert ui[5] == pytest.approx(-85.0 * (0.5 - 1.5))


@pytest.mark.parametrize("ui_literal, final_error", [(True, -6.8e-3), (False, 1.5e-4)])
def test_the_reading_of_16_decides_the_steps_final_error(ui_literal, final_error):
    """Fig. 4 with the pure plant: literally, no integral acts after k = 0 and the 5 N.m load leaves
    a steady error; with the integral acting while the reference holds, the error returns to zero."""
    from dmservo.studies import closed_loop

    r = closed_loop.run("step_acac", controller={"ui_literal": ui_literal}, base_step=0.01)
    assert r["e"][-1] == pytest.approx(final_error, abs=1e-4)


def test_saturation_and_anti_windup():
    # the integral's anti-windup, on the literal (15), whose wound-up u_gs lets u_i reach the limit
    p = replace(AcacParameters(), u_max=50.0, ui_reset=False, gs_literal=True)
    law = AcacLaw(p)
    for k in range(200):
        u = law.sample(1.0, 0.0)  # a large error held: the loop is open, u saturates
        assert abs(u) <= 50.0
        assert abs(law.u_i) <= 50.0
    assert u == 50.0 and law.saturated
    # conditional integration: saturated and pushing further out, u_i stops growing
    before = law.u_i
    law.sample(1.0, 0.0)
    assert law.u_i == before
    # overshoot: e > 0 and the sum saturates at -u_max, yet the integral may unwind towards 0
    law.sample(1.0, 1.2)
    assert law.v < -50.0 and law.u_i == pytest.approx(before - 85.0 * 0.2)
    # ... but not beyond 0 while the sum stays saturated in that direction
    for _ in range(20):
        law.sample(1.0, 1.2)
        assert law.u_i >= 0.0 or law.v >= -50.0


def test_conditional_integration_holds_u_i_while_u_gs_alone_saturates():
    law = AcacLaw(replace(AcacParameters(), u_max=50.0, ui_reset=False))  # (15) with anti-windup
    for _ in range(50):
        law.sample(1.0, 0.0)
        assert law.saturated and law.u_gs > 50.0 and law.u_i == 0.0


def test_u_is_bounded_from_the_first_sample():
    law = AcacLaw()
    u = law.sample(1.0, 0.0)  # a unit step: u_gs alone asks for about 1700 V
    assert abs(law.v) > 1000.0 and abs(u) == AcacParameters().u_max


# ---------------------------------------------------------------------------------------------
# Parameters, state, cost
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("change, names", [
    (dict(f1_min=1.9, f1_max=1.8), ("f1_min", "f1_max")),
    (dict(g0_min=0.0), ("g0_min",)),
    (dict(g1_0=5e-3), ("g1_0", "g1_max")),
    (dict(lambda_rls=1.5), ("lambda_rls",)),
    (dict(lambda_rls=0.0), ("lambda_rls",)),
    (dict(Ts=0.0), ("Ts",)),
    (dict(eta=-1e-4), ("eta",)),
    (dict(u_max=math.nan), ("u_max",)),
])
def test_parameter_problems_name_the_variables_and_values(change, names):
    p = replace(AcacParameters(), **change)
    problems = "; ".join(p.problems())
    for name in names:
        assert name in problems
        assert repr(getattr(p, name)) in problems
    with pytest.raises(ValueError):
        AcacLaw(p)


def test_defaults_are_consistent():
    assert AcacParameters().problems() == []
    assert AcacParameters.from_variables(AcacParameters().__dict__) == AcacParameters()
    assert AcacParameters.from_variables({"Ts": 0.02}) == replace(AcacParameters(), Ts=0.02)
    with pytest.raises(ValueError, match="unknown AcacController parameter.*'T_s'"):
        AcacParameters.from_variables({"T_s": 0.02})


def _drive(law, k0, k1):
    out = []
    for k in range(k0, k1):
        t = 0.01 * k
        out.append(law.sample(math.sin(2 * math.pi * t), 0.9 * math.sin(2 * math.pi * (t - 0.02))))
        out.append(tuple(law.theta) + (law.u_i, law.u_gs))
    return out


def test_saved_state_continues_bit_identically_after_json():
    law = AcacLaw(replace(AcacParameters(), feedforward=True))
    _drive(law, 0, 150)
    blob = json.dumps(law.save())
    first = _drive(law, 150, 300)
    other = AcacLaw(replace(AcacParameters(), feedforward=True))
    other.load(json.loads(blob))
    assert _drive(other, 150, 300) == first
    # save() returns fresh objects: a later sample must not change a saved state
    s = law.save()
    copy = json.dumps(s)
    law.sample(0.3, 0.1)
    assert json.dumps(s) == copy


# ---------------------------------------------------------------------------------------------
# Closed loops
# ---------------------------------------------------------------------------------------------
def linear_plant(Ts, J=0.398, B=5.7, K=2.0):
    """K/(s (J s + B)), exactly discretised with a zero-order hold: (f1, f2, g0, g1)."""
    tau = J / B
    a = math.exp(-Ts / tau)
    gain = K / B
    return 1.0 + a, -a, gain * (Ts - tau * (1.0 - a)), gain * (tau * (1.0 - a) - a * Ts)


def run_linear(p, reference, T=5.0):
    f1, f2, g0, g1 = linear_plant(p.Ts)
    law = AcacLaw(p)
    y = y1 = u1 = 0.0
    ts, es = [], []
    for k in range(round(T / p.Ts) + 1):
        t = k * p.Ts
        r = reference(t)
        u = law.sample(r, y)
        ts.append(t)
        es.append(y - r)
        y, y1, u1 = f1 * y + f2 * y1 + g0 * u + g1 * u1, y, u
    return ts, es


@pytest.mark.parametrize("ui_reset", [True, False])
@pytest.mark.parametrize("feedforward", [False, True])
def test_linear_plant_tracks_a_unit_step_to_2_percent(ui_reset, feedforward):
    p = replace(AcacParameters(), ui_reset=ui_reset, feedforward=feedforward)
    ts, es = run_linear(p, lambda t: 1.0)
    late = [abs(e) for t, e in zip(ts, es) if t >= 1.0]
    assert max(late) < STEP_BAND


@pytest.mark.parametrize("feedforward", [False, True])
def test_linear_plant_tracks_the_paper_sine_with_bounded_error(feedforward):
    p = replace(AcacParameters(), feedforward=feedforward)
    ts, es = run_linear(p, lambda t: math.sin(2 * math.pi * t) + math.sin(0.5 * math.pi * t), T=10.0)
    late = [abs(e) for t, e in zip(ts, es) if t >= 1.0]
    assert max(late) < LINEAR_SINE_PEAK


# ---------------------------------------------------------------------------------------------
# Anti-windup of the golden-section recursion (15): what u_gs(k-1) is
# ---------------------------------------------------------------------------------------------
def test_15_is_fed_with_the_applied_share_of_a_saturated_command():
    law = AcacLaw(replace(AcacParameters(), feedforward=True))
    u0 = law.sample(1.0, 0.0)  # a unit step: u_gs(0) ~ 1650 V, clamped to 50 V
    assert law.saturated and u0 == law.p.u_max
    assert law.ugs1 == pytest.approx(u0 - law.u_i - law.u_f, rel=HAND_COMPUTATION_RTOL)
    literal = AcacLaw(replace(AcacParameters(), feedforward=True, gs_literal=True))
    literal.sample(1.0, 0.0)
    assert literal.ugs1 == literal.u_gs > 1000.0  # the paper read literally: the unsaturated value


def test_both_readings_of_15_agree_while_nothing_saturates():
    p = replace(AcacParameters(), u_max=1e6)
    a, b = AcacLaw(p), AcacLaw(replace(p, gs_literal=True))
    rng = random.Random(7)
    for k in range(200):
        r, y = math.sin(0.05 * k), math.sin(0.05 * k) + rng.uniform(-0.01, 0.01)
        assert a.sample(r, y) == pytest.approx(b.sample(r, y), rel=1e-12, abs=1e-9)


def test_anti_windup_removes_the_alternating_first_commands_and_settles_sooner():
    """The unit step on the preloaded plant: with (15) fed by its unsaturated value the first
    three commands are +50, -50, +50 V; fed by what was applied they stay at +50 V and the
    step settles sooner (measured 0.141 s against 0.166 s)."""
    from dmservo.studies import closed_loop
    from dmservo.studies.metrics import step_metrics

    def run(gs_literal):
        r = closed_loop.run("step_acac_preloaded", controller={"gs_literal": gs_literal}, base_step=0.01)
        return r["u"][:3], step_metrics(r["time"], r["theta_m"], r["u"])["settling_time"]

    (u_aw, settle_aw), (u_lit, settle_lit) = run(False), run(True)
    assert list(u_aw) == [50.0, 50.0, 50.0]
    assert list(u_lit) == [50.0, -50.0, 50.0]
    assert settle_aw == pytest.approx(0.141, abs=0.002) and settle_lit == pytest.approx(0.166, abs=0.002)
