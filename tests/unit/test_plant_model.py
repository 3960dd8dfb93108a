"""Unit tests of the pure plant model, its integrator and the reference simulator (no FMI)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.linalg import expm

from fmus.plant import reference
from fmus.plant.integrator import PlantIntegrator
from fmus.plant.model import (
    I1,
    I2,
    TH1,
    TH2,
    THM,
    W1,
    W2,
    WM,
    PlantParameters,
    derivatives,
    initial_modes,
    preloaded_state,
)

# Tolerances, named once (errors in rad unless stated)
ACCURACY_VS_REFERENCE = 1e-6
LINEAR_VS_EXPM = 1e-8
RIGID_LIMIT = 2e-3


def run(p, x0, u_of_t, T_d=0.0, T=1.0, H=0.01, **kw):
    """Integrate with the FMU's integrator, u held over H; returns the states at k*H."""
    integ = PlantIntegrator(p, x0, 0.0, **kw)
    out = [list(x0)]
    n = int(round(T / H))
    for k in range(n):
        integ.advance((k + 1) * H, u_of_t(k * H), T_d)
        out.append(list(integ.x))
    return np.array(out), integ


def no_friction(**changes):
    return dataclasses.replace(PlantParameters(), F_c=0.0, F_s=0.0, **changes)


def test_preloaded_state_is_an_equilibrium():
    p = PlantParameters()
    x0 = preloaded_state(0.3, p)
    modes = initial_modes(0.0, x0, p)
    assert modes == (1, -1, 0, 0)  # gear 1 on its forward flank, gear 2 backward, both stuck
    assert max(abs(v) for v in derivatives(0.0, x0, 0.0, 0.0, p, modes)) < 1e-9
    X, _ = run(p, x0, lambda t: 0.0, T=0.5)
    assert np.abs(X[:, THM] - 0.3).max() < 1e-9


def test_inside_the_gap_the_load_does_not_move():
    # No bias, gears centred in the gap; motor 1 is driven but never reaches a flank.
    p = dataclasses.replace(PlantParameters(), w=0.0, alpha=0.5)
    x0 = [0.0] * 8
    X, integ = run(p, x0, lambda t: 5.0 if t < 0.1 else -5.0, T=0.3)
    assert np.abs(X[:, TH1]).max() > 0.05  # the motors did move ...
    assert np.abs(X[:, TH1] - X[:, THM]).max() < p.alpha  # ... inside the gap ...
    assert np.all(X[:, THM] == 0.0) and np.all(X[:, WM] == 0.0)  # ... and the load stayed put
    assert integ.modes[0] == 0 and integ.modes[1] == 0


def test_positive_u_drives_theta_m_positive():
    X, _ = run(PlantParameters(), preloaded_state(0.0, PlantParameters()), lambda t: 20.0, T=0.5)
    assert X[-1, THM] > 0.1 and X[-1, WM] > 0


def _linear_matrices(p, k):
    """x' = A x + B [u1, u2] of the plant with alpha = 0, c = 0, no friction, k constant."""
    A = np.zeros((8, 8))
    A[TH1, W1] = A[TH2, W2] = A[THM, WM] = 1.0
    for th, w, i, J, b in ((TH1, W1, I1, p.J_1, p.b_1), (TH2, W2, I2, p.J_2, p.b_2)):
        A[w, th] -= k / J
        A[w, THM] += k / J
        A[w, w] -= b / J
        A[w, i] += p.k_d / J
        A[WM, th] += k / p.J_m
        A[WM, THM] -= k / p.J_m
        A[i, i] = -p.R / p.L
        A[i, w] = -p.C_e / p.L
    A[WM, WM] = -p.b_m / p.J_m
    B = np.zeros((8, 2))
    B[I1, 0] = B[I2, 1] = 1.0 / p.L
    return A, B


def _expm_response(A, B, U, x0, T):
    n = A.shape[0]
    M = np.zeros((n + 2, n + 2))
    M[:n, :n], M[:n, n:] = A * T, B * T
    E = expm(M)
    return E[:n, :n] @ x0 + E[:n, n:] @ U


def test_two_inertia_linear_limit_matches_the_matrix_exponential():
    # alpha = 0 and c = 0: the contact is a linear spring k z across both flanks.
    p = no_friction(alpha=0.0, c_0=0.0, c_a=0.0, k_a=0.0, w=10.0)
    x0 = np.array(preloaded_state(0.0, p))
    X, _ = run(p, list(x0), lambda t: 30.0, T=0.5)
    A, B = _linear_matrices(p, p.k_0)
    U = np.array(drive := [30.0 + p.U_bias, 30.0 - p.U_bias])
    for n in (10, 25, 50):
        exact = _expm_response(A, B, U, x0, n * 0.01)
        assert np.abs(X[n, [TH1, TH2, THM]] - exact[[TH1, TH2, THM]]).max() < LINEAR_VS_EXPM, drive


def test_rigid_contact_limit_matches_the_one_inertia_response():
    # With a very stiff gear and the bias keeping both flanks closed, the drive is one rigid
    # inertia J_1 + J_2 + J_m driven by both motors.
    p = no_friction(k_0=2e5, k_a=0.0, c_0=0.0, c_a=0.0)
    X, _ = run(p, preloaded_state(0.0, p), lambda t: 20.0, T=0.5, h_max=0.001)
    J = p.J_1 + p.J_2 + p.J_m
    # states [theta, omega, i1, i2]
    A = np.array([
        [0, 1, 0, 0],
        [0, -(p.b_1 + p.b_2 + p.b_m) / J, p.k_d / J, p.k_d / J],
        [0, -p.C_e / p.L, -p.R / p.L, 0],
        [0, -p.C_e / p.L, 0, -p.R / p.L],
    ])
    B = np.array([[0, 0], [0, 0], [1 / p.L, 0], [0, 1 / p.L]])
    x0 = np.array([0.0, 0.0, p.w / p.k_d, -p.w / p.k_d])
    exact = _expm_response(A, B, np.array([20.0 + p.U_bias, 20.0 - p.U_bias]), x0, 0.5)
    assert X[-1, THM] > 0.5
    assert abs(X[-1, THM] - exact[0]) < RIGID_LIMIT


@pytest.mark.parametrize("fraction, sticks", [(0.9, True), (1.1, False)])
def test_friction_holds_a_torque_below_F_s(fraction, sticks):
    # Gear in the gap, no bias: motor 1 feels only its own torque k_d i -> fraction * F_s.
    p = dataclasses.replace(PlantParameters(), w=0.0, alpha=5.0)
    u = fraction * p.F_s * p.R / p.k_d
    X, integ = run(p, [0.0] * 8, lambda t: u, T=0.5)
    if sticks:
        assert abs(X[-1, I1] * p.k_d - fraction * p.F_s) < 1e-6  # the current has settled
        assert np.all(X[:, W1] == 0.0) and np.all(X[:, TH1] == 0.0)
        assert integ.modes[2] == 0
    else:
        assert X[-1, W1] > 0.0 and integ.modes[2] == 1


def accuracy_scenario(T=10.0, H=0.01):
    """Inputs of the accuracy check: u far beyond the bias, so that the gears separate, cross the
    gap and re-engage twice per second, and a 5 N.m load step at 5 s."""
    n = int(round(T / H))
    u = [250.0 * math.sin(2 * math.pi * k * H) for k in range(n)]
    T_d = [5.0 if k * H >= 5.0 else 0.0 for k in range(n)]
    return np.arange(n + 1) * H, u, T_d


def test_integrator_agrees_with_the_reference_simulator():
    p = PlantParameters()
    x0 = preloaded_state(0.0, p)
    times, u, T_d = accuracy_scenario(T=1.5)
    X_ref, events = reference.simulate(p, x0, times, u, T_d, return_events=True)
    assert {w for _, w, _ in events} >= {0, 1, 2, 3}  # contacts opened and closed, sticks
    X, integ = run(p, x0, lambda t: u[int(round(t / 0.01))], T=1.5)
    assert np.abs(X[:, THM] - X_ref[:, THM]).max() < ACCURACY_VS_REFERENCE
    assert integ.n_events == len(events)


@pytest.mark.parametrize("backlash_model, friction_model", [(1, 0), (0, 1), (1, 1)])
def test_paper_smooth_variants_run_and_start_at_rest(backlash_model, friction_model):
    p = dataclasses.replace(PlantParameters(), backlash_model=backlash_model, friction_model=friction_model)
    x0 = preloaded_state(0.0, p)
    modes = initial_modes(0.0, x0, p)
    assert max(abs(v) for v in derivatives(0.0, x0, 0.0, 0.0, p, modes)[:6]) < 1e-6
    X, _ = run(p, x0, lambda t: 60.0 * math.sin(2 * math.pi * t), T=1.0)
    assert np.all(np.isfinite(X)) and np.abs(X[:, THM]).max() > 0.1


def test_integrator_state_round_trip_continues_bit_identically():
    p = PlantParameters()
    x0 = preloaded_state(0.0, p)
    times, u, T_d = accuracy_scenario(T=1.0)
    a = PlantIntegrator(p, x0, 0.0)
    for k in range(50):
        a.advance((k + 1) * 0.01, u[k], 0.0)
    saved = a.save()
    for k in range(50, 100):
        a.advance((k + 1) * 0.01, u[k], 0.0)
    b = PlantIntegrator(p, [0.0] * 8, 0.0)
    b.load(saved)
    for k in range(50, 100):
        b.advance((k + 1) * 0.01, u[k], 0.0)
    assert a.x == b.x and a.modes == b.modes and a.h == b.h


def test_parameter_problems_are_named():
    problems = dataclasses.replace(PlantParameters(), F_s=0.5, k_a=600.0).problems()
    assert any("F_s" in m and "F_c" in m for m in problems)
    assert any("k_0" in m for m in problems)
    with pytest.raises(ValueError, match="times"):
        reference.simulate(PlantParameters(), [0.0] * 8, [0.0], [], [])


def test_the_readme_documents_every_parameter_of_the_fmu():
    from pathlib import Path

    from fmus.plant.DualMotorPlant import PLANT_VARIABLES

    readme = (Path(__file__).resolve().parents[2] / "fmus" / "plant" / "README.md").read_text()
    table = readme[readme.index("## Parameters"):]
    for var in PLANT_VARIABLES:
        if var.causality == "parameter":
            assert f"`{var.name}`" in table, var.name


# -- the paper's smooth variants, eqs. (8)-(10), against their limits ---------------------------
def test_the_smooth_spring_tends_to_its_sharp_limit_as_r_grows():
    """Eq. (9) as written, k (z - 4 alpha tanh(r z/2)) + c z_dot (1 - 2 r alpha sech^2(r z/2)),
    tends to k (z - 4 alpha sgn z) + c z_dot as r grows (for z != 0): the exact model's contact
    torque on the flank sgn z, with the half backlash 4 alpha where the exact model has alpha (the
    paper's device, see contact_torque).  The gap to that limit is the analytic one and vanishes
    exponentially in r |z|."""
    from fmus.plant.model import contact_torque

    k, c = 560.0, 0.15
    for z, z_dot in ((1.5, 0.3), (2.5, -2.0), (-2.2, 0.7), (-3.0, -1.0), (0.1, 4.0)):
        exact = dataclasses.replace(PlantParameters(), alpha=4 * PlantParameters().alpha)
        limit = contact_torque(z, z_dot, k, c, exact, 1 if z > 0 else -1) if abs(z) > exact.alpha else None
        gaps = []
        for r in (5.0, 20.0, 100.0, 1000.0):
            p = dataclasses.replace(PlantParameters(), backlash_model=1, r=r)
            smooth = contact_torque(z, z_dot, k, c, p, 0)
            sharp = k * (z - 4 * p.alpha * math.copysign(1.0, z)) + c * z_dot
            th = math.tanh(r * z / 2)
            bound = k * 4 * p.alpha * (1 - abs(th)) + abs(c * z_dot) * 2 * r * p.alpha * (1 - th * th)
            assert abs(smooth - sharp) <= bound * (1 + 1e-9) + 1e-12, (z, r)
            assert contact_torque(-z, -z_dot, k, c, p, 0) == pytest.approx(-smooth, rel=1e-12)  # odd
            gaps.append(abs(smooth - sharp))
        assert gaps[-1] < 1e-9 and all(b <= a for a, b in zip(gaps, gaps[1:])), (z, gaps)
        if limit is not None:  # beyond 4 alpha the limit is the exact contact torque with 4 alpha
            assert sharp == pytest.approx(limit, rel=1e-12)


def test_the_smooth_friction_tends_to_the_exact_level_as_k_b_grows():
    """Eq. (10), tau_f = stribeck_level(omega) (2/pi) arctan(k_b omega): far above omega_s the
    level is F_c, and the smooth sign tends to sgn(omega) with the gap 2/(pi k_b |omega|) of the
    arctangent: it shrinks tenfold per decade of k_b and meets the exact model's Coulomb level."""
    from fmus.plant.model import friction_torque

    base = PlantParameters()
    for omega in (20 * base.omega_s, -40 * base.omega_s, 5.0):
        exact = friction_torque(omega, base, 1 if omega > 0 else -1)
        assert exact == pytest.approx(math.copysign(base.F_c, omega), rel=1e-12)  # exp(-(20)^2) = 0
        gaps = []
        for k_b in (1e2, 1e3, 1e4, 1e5):
            p = dataclasses.replace(base, friction_model=1, k_b=k_b)
            gap = abs(friction_torque(omega, p, 0) - exact)
            assert gap == pytest.approx(base.F_c * (1 - 2 / math.pi * math.atan(k_b * abs(omega))), rel=1e-6)
            assert gap <= 2 * base.F_c / (math.pi * k_b * abs(omega))
            gaps.append(gap)
        assert all(b == pytest.approx(a / 10, rel=1e-2) for a, b in zip(gaps, gaps[1:])), (omega, gaps)
