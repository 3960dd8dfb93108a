"""The dual-motor driving servo with backlash and friction: the paper's equations, once, no FMI.

State vector ``x`` (SI units), in this order everywhere::

    x = [theta_1, omega_1, theta_2, omega_2, theta_m, omega_m, i_1, i_2]
          rad      rad/s    rad      rad/s    rad      rad/s    A    A

The equations and the decisions the paper leaves open are in ``README.md``. The arithmetic is in
:mod:`fmus.plant.kernel`; this module is its documented Python face, which the reference
simulator and the tests run.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

from . import kernel as _K  # the source: these functions are the reference, called from Python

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
    w: float = 5.0  # N.m, bias torque of each motor, chosen for Assumption 1's regime (README)
    R: float = 2.0  # Ohm, chosen (README, "The regime of Assumption 1")
    L: float = 0.01  # H, chosen: L/R = 5 ms
    C_e: float = 2.0  # V.s/rad, chosen (= k_d in SI for a DC motor)
    k_d: float = 2.0  # N.m/A, chosen: k_d/R = 1 N.m/V at stall, the controller's command scale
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

    def packed(self) -> list[float]:
        """The parameters as the kernel's container (``kernel.PARAM_NAMES`` order, floats)."""
        return [float(getattr(self, name)) for name in _K.PARAM_NAMES]

    def stiffness(self, t: float) -> float:
        """k(t) = k_0 + k_a sin(k_w t), N.m/rad."""
        return _K.stiffness(float(t), self.packed())

    def damping(self, t: float) -> float:
        """c(t) = c_0 + c_a sin(c_w t), N.m.s/rad (Table 1 prints N.m/rad: a damping
        coefficient is N.m.s/rad)."""
        return _K.damping(float(t), self.packed())

    @property
    def U_bias(self) -> float:
        """Bias voltage R w / k_d that makes each motor hold the bias torque w at standstill, V."""
        return _K.bias_voltage(self.packed())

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


# The plant's parameter sets (PRELOADED, REGIMES) are data without the kernel, in regimes.py, so that
# the systems' catalogue reads them without loading the kernel.
from .regimes import PRELOADED, REGIMES  # noqa: E402,F401

if PlantParameters.names() != _K.PARAM_NAMES:  # the kernel reads P by position
    raise ImportError("PlantParameters fields and kernel.PARAM_NAMES differ: "
                      f"{PlantParameters.names()} != {_K.PARAM_NAMES}")


def _x(x) -> list[float]:
    return [float(v) for v in x]


def _modes(modes) -> list[int]:
    return [int(m) for m in modes]


# ----------------------------------------------------------------------------------------------
# Elements
# ----------------------------------------------------------------------------------------------
def contact_torque(z: float, z_dot: float, k: float, c: float, p: PlantParameters, mode: int) -> float:
    """Gear contact torque tau_i through the backlash, N.m (positive drives the load forward).

    Exact model (default): the dead zone of eq. (2) for the spring, and damping c*z_dot that acts
    only in contact.  The paper's ``c f(z_dot)`` applies the dead zone to a velocity, which is
    dimensionally meaningless; like Modelica's ElastoBacklash we let damping act in contact
    only and never pull: contact ends when k(z - alpha) + c z_dot reaches zero, which the
    mode switch enforces (see :func:`event_values`).  So, in mode +1 (forward flank),
    k (z - alpha) + c z_dot; in mode -1, k (z + alpha) + c z_dot; in the gap (mode 0), 0.

    Paper's smooth model (backlash_model = 1): eq. (9) literally,
    k (z - 4 alpha tanh(r z / 2)) + c z_dot (1 - 2 r alpha sech^2(r z / 2)).  As written it tends
    to k (z - 4 alpha) for large |z| (not z - alpha), and has negative slope near 0 when
    2 r alpha > 1: it is the paper's device for its derivation, kept for comparison only.
    """
    return _K.contact_torque(float(z), float(z_dot), float(k), float(c), p.packed(), int(mode))


def stribeck_level(omega: float, p: PlantParameters) -> float:
    """F_c + (F_s - F_c) exp(-(|omega|/omega_s)^delta), N.m (eq. 3 without sgn and viscous part)."""
    return _K.stribeck_level(float(omega), p.packed())


def friction_torque(omega: float, p: PlantParameters, slip: int) -> float:
    """Stribeck friction tau_f of a motor, N.m, in slip mode ``slip`` (+1/-1).

    The viscous term ``b theta_dot`` of eq. (3) is the motor's b_i of eq. (4): it is counted
    once, in the motor equation.  Exact model: sgn(omega) is the slip mode, so tau_f =
    slip * :func:`stribeck_level` (a stick mode holds omega = 0 while |k_d i - tau| <= F_s, see
    :func:`switch_mode`).  Paper's smooth model (friction_model = 1, eq. 10): sgn replaced by
    (2/pi) arctan(k_b omega); the paper writes arctan(k_b theta_i), a typo for the velocity.
    """
    return _K.friction_torque(float(omega), p.packed(), int(slip))


def drive_voltages(u: float, p: PlantParameters) -> tuple[float, float]:
    """U_1, U_2: the common command u plus and minus the bias voltage, clamped to +-U_max, V.

    Assumption 1 (bias): motor 1 is preloaded forward and motor 2 backward by equal and opposite
    torques w, so that at rest gear 1 touches the load on its forward flank and gear 2 on its
    backward flank.  With voltage-driven motors the bias is a voltage R w / k_d on each drive.
    """
    return _K.drive_voltages(float(u), p.packed())


# ----------------------------------------------------------------------------------------------
# Right-hand side, outputs, events
# ----------------------------------------------------------------------------------------------
def make_rhs(p: PlantParameters, modes, u: float, T_d: float):
    """The right-hand side f(t, x) -> dx/dt in mode ``modes`` with inputs u (V), T_d (N.m) held.

    The equations (``kernel.rhs``), for each driving motor i = 1, 2::

        di_i/dt     = (U_i - R i_i - C_e omega_i) / L
        domega_i/dt = (k_d i_i - tau_i - tau_f(omega_i) - b_i omega_i) / J_i   (0 while stuck)
        domega_m/dt = (tau_1 + tau_2 - b_m omega_m - T_d) / J_m

    with U_i from :func:`drive_voltages`, tau_i from :func:`contact_torque` (k(t), c(t) of
    :class:`PlantParameters`) and tau_f from :func:`friction_torque`; a motor in stick mode
    (exact friction, slip 0) has dtheta_i/dt = domega_i/dt = 0.

    The parameters, mode and inputs are packed once; f returns a fresh list of 8 floats.
    """
    P = p.packed()
    m = _modes(modes)
    u, T_d = float(u), float(T_d)
    rhs = _K.rhs

    def f(t, x):
        out = [0.0] * 8
        rhs(float(t), _x(x), 0, out, 0, u, T_d, P, m)
        return out

    return f


def derivatives(t: float, x, u: float, T_d: float, p: PlantParameters, modes) -> list[float]:
    """dx/dt for state ``x`` in mode ``modes`` with drive command ``u`` (V) and load torque T_d (N.m)."""
    return list(map(float, make_rhs(p, modes, u, T_d)(t, x)))


def contact_torques(t: float, x, p: PlantParameters, modes) -> tuple[float, float]:
    """tau_1, tau_2 (N.m) at state x."""
    return _K.contact_torques(float(t), _x(x), 0, p.packed(), _modes(modes))


def make_event_values(p: PlantParameters, modes):
    """g(t, x) -> :func:`event_values` in mode ``modes``, with the parameters packed once."""
    P = p.packed()
    m = _modes(modes)
    event_values_ = _K.event_values

    def g(t, x):
        out = [0.0] * 4
        event_values_(float(t), _x(x), 0, P, m, out, 0)
        return [float(v) for v in out]

    return g


def event_values(t: float, x, p: PlantParameters, modes) -> list[float]:
    """Event functions of the current mode: a mode must switch when one of them becomes <= 0.
    They depend on the state and k(t), c(t) only (the inputs act through the state).

    Four functions, all > 0 while the mode stays valid (and 1.0 where an element is smooth):
    [contact_1, contact_2, stick/slip_1, stick/slip_2] with, for gear i,
    mode +1: g+ ; mode -1: g- ; mode 0: -max(g+, g-) (the gap closes on either flank), where
    g+ = min(z - alpha, (k (z - alpha) + c z_dot) / k) is positive iff the gear is on its
    forward flank and pushing (damping never pulls), g- its mirror image;
    for motor i, slip s: s*omega_i ; stick: F_s - |k_d i_i - tau_i|.
    A slip mode entered at omega_i = 0 (breakaway, reversal) starts with its function at 0:
    it switches only when the speed comes back to 0 after leaving it (``kernel.locate``).
    """
    return make_event_values(p, modes)(t, x)


def switch_mode(t: float, x, p: PlantParameters, modes, which: int):
    """New (modes, x) after event function ``which`` of :func:`event_values` reached zero.

    Contact: the gear enters the flank it reached or leaves contact.  Friction (Karnopp):
    a sliding motor whose speed reaches zero sticks if the torque on it, |k_d i - tau|, is
    below F_s (so never without friction, F_s = 0), otherwise it slides on in the direction of
    that torque (it reverses); a sticking motor breaks away in the direction of that torque
    when it reaches F_s.  omega_i is set to exactly 0 at these events (it is 0 to the root-finding tolerance),
    so that the new mode starts consistently.
    """
    if which not in (0, 1, 2, 3):
        raise ValueError(f"event index {which} is not one of 0..3")
    m = _modes(modes)
    xs = _x(x)
    _K.switch_mode(float(t), xs, 0, p.packed(), m, int(which))
    return tuple(int(v) for v in m), [float(v) for v in xs]


def initial_modes(t: float, x, p: PlantParameters):
    """The mode consistent with state x at time t (used at initialisation).

    A gear is in contact on the flank whose gap function (see :func:`event_values`) is
    positive; a moving motor slips in its direction of motion, a motor at rest sticks unless
    the torque on it exceeds F_s.
    """
    m = [0, 0, 0, 0]
    _K.initial_modes(float(t), _x(x), 0, p.packed(), m)
    return tuple(int(v) for v in m)


def preloaded_state(theta_m0: float, p: PlantParameters, t: float = 0.0) -> list[float]:
    """The biased equilibrium at rest with u = 0, T_d = 0 (Assumption 1), load at theta_m0.

    Each motor carries its bias current w/k_d and presses its gear on the flank the bias points
    to, compressed so that the contact torque is w; the two contact torques cancel on the load.
    With the exact dead zone this is an exact equilibrium (z = alpha + w/k(t)); with the paper's
    smooth model it is solved for.
    """
    i_b = p.w / p.k_d
    k = p.stiffness(t)
    if p.backlash_model == EXACT:
        z = p.alpha + p.w / k
    else:
        z = _solve_smooth_deflection(p.w, k, p)
    return [theta_m0 + z, 0.0, theta_m0 - z, 0.0, theta_m0, 0.0, i_b, -i_b]


@dataclass(frozen=True)
class StartState:
    """Where the plant starts: the FMU's parameters ``theta_m_0`` and ``preload_at_start``.

    Preloaded (the default): :func:`preloaded_state` with the load at theta_m_0; otherwise all
    wheels at theta_m_0 at rest without current, the gears centred in the gap."""

    theta_m_0: float = 0.0  # rad, initial load angle
    preload_at_start: bool = True

    def state(self, p: PlantParameters, t0: float = 0.0) -> list[float]:
        """The state x at the start time t0 (s), in the order of :data:`STATE_NAMES`."""
        th = float(self.theta_m_0)
        if self.preload_at_start:
            return preloaded_state(th, p, t0)
        return [th, 0.0, th, 0.0, th, 0.0, 0.0, 0.0]


def _solve_smooth_deflection(torque: float, k: float, p: PlantParameters) -> float:
    """z > 0 with contact_torque(z, 0) = torque (the largest root), by bisection."""
    P = p.packed()
    contact = _K.contact_torque

    def f(z):
        return contact(z, 0.0, k, 0.0, P, 1) - torque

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
