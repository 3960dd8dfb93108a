"""Stick/slip switching of the plant's motors (Karnopp) where the torque is within a hair of F_s.

Before the fix, a motor that reversed with its net torque just above F_s, the torque then
falling below F_s, made the integrator switch slip +1/-1 at one instant until it gave up with
"more than 10000 mode switches (chattering)" (``fmus/plant/README.md``, "Stick/slip at a
reversal").  The rules tested here: a motor whose speed reaches 0 sticks if |net| < F_s, else
slides (on) in the direction of net; a motor that starts sliding at omega = 0 switches again
only when its speed comes back to 0.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fmus.plant import reference
from fmus.plant.integrator import PlantIntegrator
from fmus.plant.model import I1, TH1, W1, PlantParameters, event_values, switch_mode

#: rad, FMU's integrator against the reference simulator (the plant's accuracy requirement)
ACCURACY_VS_REFERENCE = 1e-6
S1 = 2  # index of motor 1's slip mode in the mode tuple, and of its event function

GAP = (0, 0)  # both gears in the gap: the torque on motor 1 is its own k_d i_1 only


def gap_plant(**changes) -> PlantParameters:
    """Gears far from their flanks (alpha = 5 rad), so that net = k_d i_1 on motor 1."""
    return dataclasses.replace(PlantParameters(), alpha=5.0, **changes)


def motor_1_at_zero_speed(p: PlantParameters, net: float) -> list[float]:
    return [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, net / p.k_d, 0.0]


# ------------------------------------------------------------------------------------------
# switch_mode: the Karnopp decision at the instant the speed reaches 0
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("s", [1, -1])
@pytest.mark.parametrize("fraction, expected", [
    (1 - 1e-9, "stick"),  # friction holds it
    (1.0, "net"),  # |net| = F_s: friction cannot hold more than F_s, the motor slides on
    (1 + 1e-9, "net"),
    (2.0, "net"),
])
def test_a_sliding_motor_reaching_zero_speed_sticks_or_slides_in_the_direction_of_net(s, fraction, expected):
    p = gap_plant()
    for sign in (1, -1):  # net against the motion (a genuine reversal) and along it (a tangent touch)
        net = sign * fraction * p.F_s
        x = motor_1_at_zero_speed(p, net)
        x[W1] = -s * 1e-15  # just past zero, as located
        modes, x_new = switch_mode(0.0, x, p, (*GAP, s, 0), S1)
        assert x_new[W1] == 0.0
        want = 0 if expected == "stick" else (1 if net > 0 else -1)
        assert modes[S1] == want, (s, net)


@pytest.mark.parametrize("fraction", [1.0, 1 + 1e-9, 2.0])
def test_a_stuck_motor_breaks_away_in_the_direction_of_net(fraction):
    p = gap_plant()
    for sign in (1, -1):
        net = sign * fraction * p.F_s
        x = motor_1_at_zero_speed(p, net)
        assert event_values(0.0, x, p, (*GAP, 0, 0))[S1] <= 0.0  # at or through F_s
        modes, _ = switch_mode(0.0, x, p, (*GAP, 0, 0), S1)
        assert modes[S1] == sign


# ------------------------------------------------------------------------------------------
# The integrator through a reversal
# ------------------------------------------------------------------------------------------
def integrate(p, x0, u, T, H=0.01):
    """The FMU's integrator and the reference simulator from x0 with u held, states at k*H."""
    n = int(round(T / H))
    times = np.arange(n + 1) * H
    integ = PlantIntegrator(p, x0, 0.0, rtol=1e-8, atol=1e-10)
    X = [list(x0)]
    for k in range(n):
        integ.advance(times[k + 1], u, 0.0)
        X.append(integ.x)
    X_ref, events = reference.simulate(p, x0, times, [u] * n, [0.0] * n, return_events=True)
    return np.array(X), integ, X_ref, events


def reversal_start(p: PlantParameters, net: float, omega_0: float = -1e-3) -> tuple[list[float], float]:
    """Motor 1 sliding backward at omega_0, its current held so that k_d i_1 = net (no back
    e.m.f., C_e = 0); motor 2 unpowered and stuck.  Returns x0 and the command u."""
    # U_1 = u + R w / k_d = R i_1 and U_2 = u - R w / k_d = 0: u = R w / k_d = R i_1 / 2
    x0 = motor_1_at_zero_speed(p, net)
    x0[W1] = omega_0
    return x0, p.R * x0[I1] / 2


@pytest.mark.parametrize("fraction", [1 - 1e-6, 1 + 1e-6])
def test_a_reversal_with_net_a_hair_from_F_s(fraction):
    p0 = gap_plant(C_e=0.0)
    x0, u = reversal_start(p0, fraction * p0.F_s)
    p = dataclasses.replace(p0, w=p0.k_d * u / p0.R)
    X, integ, X_ref, events = integrate(p, x0, u, T=0.2)
    assert events[0][1] == S1  # motor 1's speed reached 0 first
    if fraction < 1:  # it sticks there and stays stuck
        assert integ.modes[S1] == 0 and [m[S1] for _, _, m in events] == [0]
        assert X[-1, W1] == 0.0
    else:  # it reverses and accelerates forward, with one switch
        assert integ.modes[S1] == 1 and [m[S1] for _, _, m in events] == [1]
        assert X[-1, W1] > 0.0
    assert integ.n_events == len(events)
    assert np.abs(X[:, TH1] - X_ref[:, TH1]).max() < ACCURACY_VS_REFERENCE


# (omega_0 rad/s, net - F_s at the start N.m, current the drive settles at A): cases that chattered
# before the fix (the speed's return to 0 fell inside the first step after the reversal)
FALLING = [(-1e-4, 0.005, 0.5), (-1e-3, 0.02, 0.0), (-10 ** -2.5, 0.1, 0.0)]


@pytest.mark.parametrize("omega_0, above, i_final", FALLING)
def test_a_reversal_with_net_falling_through_F_s_just_after_it_sticks_once(omega_0, above, i_final):
    """The chattering case: the motor reverses with net just above F_s, net then falls below
    F_s (the current decays, L/R = 5 ms), the motor's forward speed comes back to 0 and it
    sticks.  Two switches of motor 1, no more."""
    p0 = gap_plant()
    x0, _ = reversal_start(p0, p0.F_s + above, omega_0=omega_0)
    u = p0.R * i_final / 2
    p = dataclasses.replace(p0, w=p0.k_d * u / p0.R)
    X, integ, X_ref, events = integrate(p, x0, u, T=0.2)
    assert [(w, m[S1]) for _, w, m in events] == [(S1, 1), (S1, 0)]
    assert events[1][0] - events[0][0] > 1e-9  # forward for a moment, not at one instant
    assert integ.n_events == 2 and integ.modes[S1] == 0
    assert np.all(X[1:, W1] == 0.0)  # stuck from the first communication point on
    assert np.abs(X[:, TH1] - X_ref[:, TH1]).max() < ACCURACY_VS_REFERENCE


