"""The dual-motor driving servo with backlash and friction: the paper's equations, once.

No FMI in here.  The FMU (``DualMotorPlant.py``), the reference simulator (``reference.py``),
the in-process closed loops and the tests all call these functions.

State vector ``x`` (SI units), in this order everywhere::

    x = [theta_1, omega_1, theta_2, omega_2, theta_m, omega_m, i_1, i_2]
          rad      rad/s    rad      rad/s    rad      rad/s    A    A

Equations, for each driving motor i = 1, 2 (paper eq. 4, with the typos of eq. 12 corrected:
the motor torque is k_d*i_i, the load equation has tau_1 + tau_2 and b_m, theta_d is theta_m)::

    L di_i/dt       = U_i - R i_i - C_e omega_i
    J_i domega_i/dt = k_d i_i - tau_i - tau_f(omega_i) - b_i omega_i
    J_m domega_m/dt = tau_1 + tau_2 - b_m omega_m - T_d

with the gear contact torque tau_i through the backlash (eq. 1-2), z_i = theta_i - theta_m,
and Stribeck friction tau_f (eq. 3).  The decisions the paper leaves open are documented next
to the code they affect and in ``README.md``.

Hybrid structure.  With the exact dead zone and eq. (3) the right-hand side is only piecewise
smooth.  It is written as a *hybrid* system: a discrete mode per gear (contact -1/0/+1) and
per motor (slip -1/+1 or stick 0) is held constant while integrating, and switched at located
events (:func:`event_values`, :func:`switch_mode`).  Within a mode the right-hand side is
smooth, so the integrators keep their order and their error estimates stay honest.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

TH1, W1, TH2, W2, THM, WM, I1, I2 = range(8)
STATE_NAMES = ("theta_1", "omega_1", "theta_2", "omega_2", "theta_m", "omega_m", "i_1", "i_2")
N_STATES = 8

#: backlash_model / friction_model values
EXACT = 0
PAPER_SMOOTH = 1

# Mode tuple: (contact_1, contact_2, slip_1, slip_2)
#   contact_i: +1 gear i pushes the load forward (z_i > alpha), -1 backward, 0 in the gap
#   slip_i:    +1/-1 motor i slides forward/backward, 0 it sticks (omega_i held at 0)
C1, C2, S1, S2 = range(4)


@dataclass
class PlantParameters:
    """Physical parameters (SI units).  Defaults: Table 1 of the paper, or chosen (README.md)."""

    J_1: float = 0.185  # kg.m2, Table 1
    J_2: float = 0.185  # kg.m2, Table 1
    J_m: float = 0.028  # kg.m2, Table 1
    b_1: float = 1.2  # N.m.s/rad, Table 1
    b_2: float = 1.2  # N.m.s/rad, Table 1
    b_m: float = 1.3  # N.m.s/rad, Table 1
    k_0: float = 560.0  # N.m/rad, Table 1: k(t) = k_0 + k_a sin(k_w t)
    k_a: float = 2.0  # N.m/rad
    k_w: float = math.pi  # rad/s
    c_0: float = 0.15  # N.m.s/rad, Table 1: c(t) = c_0 + c_a sin(c_w t)
    c_a: float = 0.01  # N.m.s/rad
    c_w: float = math.pi  # rad/s
    alpha: float = 0.5  # rad, half of the backlash 2*alpha, Table 1
    w: float = 50.0  # N.m, bias (preload) torque of each motor, Table 1 "w"
    R: float = 1.0  # Ohm, chosen
    L: float = 0.005  # H, chosen
    C_e: float = 1.0  # V.s/rad, chosen (= k_d in SI for a DC motor)
    k_d: float = 1.0  # N.m/A, chosen
    F_c: float = 1.0  # N.m, chosen
    F_s: float = 1.5  # N.m, chosen
    omega_s: float = 0.05  # rad/s, paper: "usually 0.05"
    delta: float = 2.0  # 1, paper: "usually 2"
    U_max: float = 400.0  # V, chosen: drive voltage limit
    r: float = 20.0  # 1/rad, smoothness of eq. (8), only for backlash_model = 1
    k_b: float = 1000.0  # s/rad, speed amplification of eq. (10), only for friction_model = 1
    backlash_model: int = EXACT
    friction_model: int = EXACT

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))

    def stiffness(self, t: float) -> float:
        """k(t), N.m/rad."""
        return self.k_0 + self.k_a * math.sin(self.k_w * t)

    def damping(self, t: float) -> float:
        """c(t), N.m.s/rad (Table 1 prints N.m/rad: a damping coefficient is N.m.s/rad)."""
        return self.c_0 + self.c_a * math.sin(self.c_w * t)

    @property
    def U_bias(self) -> float:
        """Bias voltage that makes each motor hold the bias torque w at standstill, V."""
        return self.R * self.w / self.k_d

    def problems(self) -> list[str]:
        """Cross-parameter problems (single ranges are checked by the FMU spec)."""
        out = []
        if self.F_s < self.F_c:
            out.append(f"F_s = {self.F_s!r} must be >= F_c = {self.F_c!r} (static friction is the peak)")
        if self.k_0 - abs(self.k_a) <= 0:
            out.append(f"k(t) = k_0 + k_a sin(k_w t) must stay > 0: k_0 = {self.k_0!r}, k_a = {self.k_a!r}")
        if self.c_0 - abs(self.c_a) < 0:
            out.append(f"c(t) = c_0 + c_a sin(c_w t) must stay >= 0: c_0 = {self.c_0!r}, c_a = {self.c_a!r}")
        if self.U_bias > self.U_max:
            out.append(f"bias voltage R*w/k_d = {self.U_bias!r} V exceeds U_max = {self.U_max!r} V")
        return out


# ----------------------------------------------------------------------------------------------
# Elements
# ----------------------------------------------------------------------------------------------
def contact_torque(z: float, z_dot: float, k: float, c: float, p: PlantParameters, mode: int) -> float:
    """Gear contact torque tau_i through the backlash, N.m (positive drives the load forward).

    Exact model (default): the dead zone of eq. (2) for the spring, and damping c*z_dot that acts
    only in contact.  The paper's ``c f(z_dot)`` applies the dead zone to a velocity, which is
    dimensionally meaningless; like Modelica's ElastoBacklash we let damping act in contact
    only and never pull: contact ends when k(z - alpha) + c z_dot reaches zero, which the
    mode switch enforces (see :func:`event_values`).

    Paper's smooth model (backlash_model = 1): eq. (9) literally,
    k (z - 4 alpha tanh(r z / 2)) + c z_dot (1 - 2 r alpha sech^2(r z / 2)).  As written it tends
    to k (z - 4 alpha) for large |z| (not z - alpha), and has negative slope near 0 when
    2 r alpha > 1: it is the paper's device for its derivation, kept for comparison only.
    """
    if p.backlash_model == EXACT:
        if mode > 0:
            return k * (z - p.alpha) + c * z_dot
        if mode < 0:
            return k * (z + p.alpha) + c * z_dot
        return 0.0
    th = math.tanh(0.5 * p.r * z)
    return k * (z - 4.0 * p.alpha * th) + c * z_dot * (1.0 - 2.0 * p.r * p.alpha * (1.0 - th * th))


def stribeck_level(omega: float, p: PlantParameters) -> float:
    """F_c + (F_s - F_c) exp(-(|omega|/omega_s)^delta), N.m (eq. 3 without sgn and viscous part)."""
    return p.F_c + (p.F_s - p.F_c) * math.exp(-((abs(omega) / p.omega_s) ** p.delta))


def friction_torque(omega: float, p: PlantParameters, slip: int) -> float:
    """Stribeck friction tau_f of a motor, N.m, in slip mode ``slip`` (+1/-1).

    The viscous term ``b theta_dot`` of eq. (3) is the motor's b_i of eq. (4): it is counted
    once, in the motor equation.  Exact model: sgn(omega) is the slip mode (a stick mode holds
    omega = 0 while |k_d i - tau| <= F_s, see :func:`switch_mode`).  Paper's smooth model
    (friction_model = 1, eq. 10): sgn replaced by (2/pi) arctan(k_b omega); the paper writes
    arctan(k_b theta_i), a typo for the velocity.
    """
    if p.friction_model == EXACT:
        return slip * stribeck_level(omega, p)
    return stribeck_level(omega, p) * (2.0 / math.pi) * math.atan(p.k_b * omega)


def drive_voltages(u: float, p: PlantParameters) -> tuple[float, float]:
    """U_1, U_2: the common command u plus and minus the bias voltage, clamped to +-U_max, V.

    Assumption 1 (bias): motor 1 is preloaded forward and motor 2 backward by equal and opposite
    torques w, so that at rest gear 1 touches the load on its forward flank and gear 2 on its
    backward flank.  With voltage-driven motors the bias is a voltage R w / k_d on each drive.
    """
    ub = p.R * p.w / p.k_d
    return (min(p.U_max, max(-p.U_max, u + ub)), min(p.U_max, max(-p.U_max, u - ub)))


# ----------------------------------------------------------------------------------------------
# Right-hand side, outputs, events
# ----------------------------------------------------------------------------------------------
def make_rhs(p: PlantParameters, modes, u: float, T_d: float):
    """The right-hand side f(t, x) -> dx/dt in mode ``modes`` with inputs u (V), T_d (N.m) held.

    Built once per mode and input value, with the parameters bound as locals: f runs millions
    of times.  For the exact models the contact and friction torques of
    :func:`contact_torque` and :func:`friction_torque` are inlined (same expressions).
    """
    J_1, J_2, J_m, b_1, b_2, b_m = p.J_1, p.J_2, p.J_m, p.b_1, p.b_2, p.b_m
    R, L, C_e, k_d = p.R, p.L, p.C_e, p.k_d
    k_0, k_a, k_w, c_0, c_a, c_w = p.k_0, p.k_a, p.k_w, p.c_0, p.c_a, p.c_w
    same_w = k_w == c_w
    U1, U2 = drive_voltages(u, p)
    m1, m2, s1, s2 = modes
    exact_b = p.backlash_model == EXACT
    exact_f = p.friction_model == EXACT
    stuck1 = exact_f and s1 == 0
    stuck2 = exact_f and s2 == 0
    off1, off2 = m1 * p.alpha, m2 * p.alpha
    F_c, dF, omega_s, delta = p.F_c, p.F_s - p.F_c, p.omega_s, p.delta
    sin, exp = math.sin, math.exp

    def f(t, x):
        th1, w1, th2, w2, thm, wm, i1, i2 = x
        st = sin(k_w * t)
        k = k_0 + k_a * st
        c = c_0 + c_a * (st if same_w else sin(c_w * t))
        if exact_b:
            tau1 = k * (th1 - thm - off1) + c * (w1 - wm) if m1 else 0.0
            tau2 = k * (th2 - thm - off2) + c * (w2 - wm) if m2 else 0.0
        else:
            tau1 = contact_torque(th1 - thm, w1 - wm, k, c, p, m1)
            tau2 = contact_torque(th2 - thm, w2 - wm, k, c, p, m2)
        if stuck1:
            dth1 = dw1 = 0.0
        else:
            dth1 = w1
            tf1 = s1 * (F_c + dF * exp(-((abs(w1) / omega_s) ** delta))) if exact_f else friction_torque(w1, p, s1)
            dw1 = (k_d * i1 - tau1 - tf1 - b_1 * w1) / J_1
        if stuck2:
            dth2 = dw2 = 0.0
        else:
            dth2 = w2
            tf2 = s2 * (F_c + dF * exp(-((abs(w2) / omega_s) ** delta))) if exact_f else friction_torque(w2, p, s2)
            dw2 = (k_d * i2 - tau2 - tf2 - b_2 * w2) / J_2
        return [dth1, dw1, dth2, dw2, wm, (tau1 + tau2 - b_m * wm - T_d) / J_m,
                (U1 - R * i1 - C_e * w1) / L, (U2 - R * i2 - C_e * w2) / L]

    return f


def derivatives(t: float, x, u: float, T_d: float, p: PlantParameters, modes) -> list[float]:
    """dx/dt for state ``x`` in mode ``modes`` with drive command ``u`` (V) and load torque T_d (N.m)."""
    return make_rhs(p, modes, u, T_d)(t, x)


def contact_torques(t: float, x, p: PlantParameters, modes) -> tuple[float, float]:
    """tau_1, tau_2 (N.m) at state x."""
    k = p.stiffness(t)
    c = p.damping(t)
    return (
        contact_torque(x[TH1] - x[THM], x[W1] - x[WM], k, c, p, modes[C1]),
        contact_torque(x[TH2] - x[THM], x[W2] - x[WM], k, c, p, modes[C2]),
    )


def _contact_gaps(z: float, z_dot: float, k: float, c: float, alpha: float) -> tuple[float, float]:
    """(g+, g-): gear in forward contact iff g+ > 0, in backward contact iff g- > 0.

    g+ = min(z - alpha, (k (z - alpha) + c z_dot) / k): in contact and pushing, in rad.
    """
    cz = c * z_dot / k
    g_pos = z - alpha + (cz if cz < 0.0 else 0.0)
    g_neg = -(z + alpha) + (-cz if cz > 0.0 else 0.0)
    return g_pos, g_neg


def _motor_net_torque(i: float, tau: float, p: PlantParameters) -> float:
    return p.k_d * i - tau


def event_values(t: float, x, u: float, T_d: float, p: PlantParameters, modes) -> list[float]:
    """Event functions of the current mode: a mode must switch when one of them becomes <= 0.

    Six functions, all > 0 while the mode stays valid (and 1.0 where an element is smooth):
    [contact_1, contact_2, stick/slip_1, stick/slip_2, spare, spare] with, for gear i,
    mode +1: g+ ; mode -1: g- ; mode 0: -max(g+, g-) (the gap closes on either flank);
    for motor i, slip s: s*omega_i ; stick: F_s - |k_d i_i - tau_i|.
    """
    out = [1.0, 1.0, 1.0, 1.0]
    if p.backlash_model == EXACT:
        k = p.stiffness(t)
        c = p.damping(t)
        for j, (th, w) in enumerate(((x[TH1], x[W1]), (x[TH2], x[W2]))):
            g_pos, g_neg = _contact_gaps(th - x[THM], w - x[WM], k, c, p.alpha)
            m = modes[C1 + j]
            out[j] = g_pos if m > 0 else (g_neg if m < 0 else -max(g_pos, g_neg))
    if p.friction_model == EXACT:
        taus = None
        for j, (w, i) in enumerate(((x[W1], x[I1]), (x[W2], x[I2]))):
            s = modes[S1 + j]
            if s != 0:
                out[2 + j] = s * w
            else:
                if taus is None:
                    taus = contact_torques(t, x, p, modes)
                out[2 + j] = p.F_s - abs(_motor_net_torque(i, taus[j], p))
    return out


def switch_mode(t: float, x, u: float, T_d: float, p: PlantParameters, modes, which: int):
    """New (modes, x) after event function ``which`` of :func:`event_values` reached zero.

    Contact: the gear enters the flank it reached or leaves contact.  Friction (Karnopp):
    a sliding motor whose speed reaches zero sticks if the torque on it, |k_d i - tau|, is
    below F_s (so never without friction, F_s = 0), otherwise it slides on in the other direction; a sticking motor breaks away in the
    direction of that torque when it exceeds F_s.  omega_i is set to exactly 0 at these events
    (it is 0 to the root-finding tolerance), so that the new mode starts consistently.
    """
    modes = list(modes)
    x = list(x)
    if which in (0, 1):
        j = which
        k = p.stiffness(t)
        c = p.damping(t)
        th, w = (x[TH1], x[W1]) if j == 0 else (x[TH2], x[W2])
        z, z_dot = th - x[THM], w - x[WM]
        if modes[C1 + j] != 0:
            modes[C1 + j] = 0
        else:
            g_pos, g_neg = _contact_gaps(z, z_dot, k, c, p.alpha)
            modes[C1 + j] = 1 if g_pos >= g_neg else -1
    elif which in (2, 3):
        j = which - 2
        iw, ii = (W1, I1) if j == 0 else (W2, I2)
        taus = contact_torques(t, x, p, modes)
        net = _motor_net_torque(x[ii], taus[j], p)
        s = modes[S1 + j]
        x[iw] = 0.0
        if s != 0:
            modes[S1 + j] = 0 if abs(net) < p.F_s else -s
        else:
            modes[S1 + j] = 1 if net > 0.0 else -1
    else:
        raise ValueError(f"event index {which} is not one of 0..3")
    return tuple(modes), x


def initial_modes(t: float, x, u: float, T_d: float, p: PlantParameters):
    """The mode consistent with state x at time t (used at initialisation)."""
    k = p.stiffness(t)
    c = p.damping(t)
    modes = [0, 0, 0, 0]
    for j, (th, w) in enumerate(((x[TH1], x[W1]), (x[TH2], x[W2]))):
        g_pos, g_neg = _contact_gaps(th - x[THM], w - x[WM], k, c, p.alpha)
        modes[C1 + j] = 1 if g_pos > 0 else (-1 if g_neg > 0 else 0)
    taus = contact_torques(t, x, p, modes)
    for j, (w, i) in enumerate(((x[W1], x[I1]), (x[W2], x[I2]))):
        if w != 0.0:
            modes[S1 + j] = 1 if w > 0 else -1
        else:
            net = _motor_net_torque(i, taus[j], p)
            modes[S1 + j] = 0 if abs(net) < p.F_s else (1 if net >= 0 else -1)
    return tuple(modes)


def preloaded_state(theta_m0: float, p: PlantParameters, t: float = 0.0) -> list[float]:
    """The biased equilibrium at rest with u = 0, T_d = 0 (Assumption 1), load at theta_m0.

    Each motor carries its bias current w/k_d and presses its gear on the flank the bias points
    to, compressed by w/k(t); the two contact torques cancel on the load.  With the exact
    dead zone this is an exact equilibrium; with the paper's smooth model it is solved for.
    """
    i_b = p.w / p.k_d
    k = p.stiffness(t)
    if p.backlash_model == EXACT:
        z = p.alpha + p.w / k
    else:
        z = _solve_smooth_deflection(p.w, k, p)
    return [theta_m0 + z, 0.0, theta_m0 - z, 0.0, theta_m0, 0.0, i_b, -i_b]


def _solve_smooth_deflection(torque: float, k: float, p: PlantParameters) -> float:
    """z > 0 with k (z - 4 alpha tanh(r z/2)) = torque (the largest root), by bisection."""
    def f(z):
        return k * (z - 4.0 * p.alpha * math.tanh(0.5 * p.r * z)) - torque

    lo, hi = 0.0, 4.0 * p.alpha + torque / k + 1.0
    # f is increasing beyond its minimum; start the bracket at the last sign change.
    grid = [lo + (hi - lo) * n / 400 for n in range(401)]
    for a, b in zip(reversed(grid[:-1]), reversed(grid[1:])):
        if f(a) <= 0.0 <= f(b):
            lo, hi = a, b
            break
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if f(mid) > 0.0:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)
