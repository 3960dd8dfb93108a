"""The all-coefficient adaptive control law (ACAC / FACAC), pure: no FMI in here.

Paper: characteristic model (13), recursive least squares with forgetting, golden-section control
(15), logical integral (16), feedforward (17). The index convention, the history before the first
sample, every parameter and the decisions are in ``README.md``. Written in the subset of Python
that compiles to C: ``dmservo/build/aot.py`` compiles this file with the types of ``law.pxd``
(``docs/plant-kernel.md``); compiled, :class:`Sampler` is the FMU's ``fmi2DoStep``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping

try:  # True only in the module compiled from this file (law.pxd)
    import cython
except ImportError:  # plain Python without Cython: the reference
    from types import SimpleNamespace

    cython = SimpleNamespace(compiled=False)

#: True in the compiled module; "python" or the build's record (dmservo/build/aot.py appends BACKEND)
COMPILED = bool(cython.compiled)
BACKEND = "aot" if COMPILED else "python"
_INF = float("inf")

#: the estimator's guard against covariance windup (``AcacParameters.rls_guard``): none (the
#: paper's RLS as written), forgetting held off in updates without excitation (the default), or
#: the constant-trace form (P scaled down to trace P_trace_max)
RLS_GUARD_NONE, RLS_GUARD_EXCITATION, RLS_GUARD_TRACE = 0, 1, 2
RLS_GUARDS = {RLS_GUARD_NONE: "none", RLS_GUARD_EXCITATION: "excitation", RLS_GUARD_TRACE: "constant trace"}

#: golden-section constants l1 = (3 - sqrt 5)/2 = 0.382, l2 = (sqrt 5 - 1)/2 = 0.618
L1 = (3.0 - math.sqrt(5.0)) / 2.0
L2 = (math.sqrt(5.0) - 1.0) / 2.0

N_THETA = 4
F1, F2, G0, G1 = range(N_THETA)
THETA_NAMES = ("f1", "f2", "g0", "g1")


@dataclass
class AcacParameters:
    """Parameters of the law (units: rad for angles, V for the command).

    Defaults: the paper's gains (eta, k_i, k_f, lambda), characteristic-model theory for the
    box of f1, f2 (Wu Hongxin), and our choices for everything the paper leaves open (see
    ``README.md`` for the evidence behind each)."""

    Ts: float = 0.01  # s, sample period (chosen by the Ts study, README.md)
    eta: float = 1.8e-4  # rad/V, golden-section regularisation, paper
    k_i_plus: float = 85.0  # V/rad, logical-integral gain while |e| grows, paper (k_i)
    k_i_minus: float = 85.0  # V/rad, logical-integral gain while |e| shrinks, paper (k_i)
    c_i: float = 1.0  # 1, logical-integral forgetting c, paper
    k_f: float = 115.0  # V/rad, feedforward gain, paper
    feedforward: bool = False  # False: ACAC (14); True: FACAC (17)
    ui_reset: bool = True  # paper: the reset rule of (16) applies
    # which reading of the reset rule of (16) (README, "The two readings of (16)"): True (default)
    # the paper literally, u_i(k) = 0 while r(k) - r(k-1) = 0; False: the integral acts while r
    # holds still and is reset, u_i(k) = 0, in every sample where r moves
    ui_literal: bool = True
    lambda_rls: float = 0.97  # 1, RLS forgetting factor, paper
    u_max: float = 50.0  # V, |u| <= u_max (chosen: the plant's bias voltage, README)
    # box of admissible coefficients (projection after every RLS update); f: characteristic-
    # model theory, g: around the plant's identified g0 + g1 = 4.5e-4 rad/V at Ts = 10 ms
    f1_min: float = 1.4331  # 1
    f1_max: float = 2.0  # 1
    f2_min: float = -1.0  # 1
    f2_max: float = -0.5134  # 1
    g0_min: float = 1e-4  # rad/V, > 0
    g0_max: float = 1e-3  # rad/V
    g1_min: float = 0.0  # rad/V
    g1_max: float = 1e-3  # rad/V
    # initial estimates (the plant's characteristic model at Ts = 10 ms) and covariance
    f1_0: float = 1.86  # 1, identified 1.862 (dmservo.studies.ts_study --identify), rounded
    f2_0: float = -0.86  # 1, identified -0.862, f1_0 + f2_0 = 1
    g0_0: float = 2.5e-4  # rad/V
    g1_0: float = 2e-4  # rad/V
    P0_f: float = 1.0  # 1, P(0) diagonal for f1, f2
    P0_g: float = 1e-6  # (rad/V)^2, P(0) diagonal for g0, g1
    # the guard against covariance windup (README, "The estimator"): RLS_GUARD_EXCITATION
    # (default) holds the forgetting off (lambda = 1) in an update whose regressor did not move,
    # |y(k-1) - y(k-2)| < excitation_dy and |u(k-1) - u(k-2)| < excitation_du; elsewhere the
    # update is the paper's, exactly.  RLS_GUARD_TRACE: the constant-trace form, P scaled down to
    # trace P_trace_max after every update that exceeds it; RLS_GUARD_NONE: the paper as written
    rls_guard: int = RLS_GUARD_EXCITATION
    excitation_dy: float = 1e-5  # rad, about a 20-bit encoder's resolution (2 pi / 2^20 = 6e-6)
    excitation_du: float = 1e-3  # V, about a 16-bit command's resolution on +-50 V (1.5e-3)
    P_trace_max: float = 10.0  # bound on trace(P) with RLS_GUARD_TRACE (mixed units, see README)
    gs_pole_max: float = 0.9  # 1, |g1_hat| <= gs_pole_max*(g0_hat + eta) (README)
    # what the golden-section recursion (15) is fed as u_gs(k-1) (README, "Anti-windup"):
    # False (default) the share of the *applied* command, u(k-1) - u_i(k-1) - u_f(k-1);
    # True the paper read literally, its own unsaturated u_gs(k-1)
    gs_literal: bool = False

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The fields, which are also AcacController's parameters by FMU variable name."""
        return tuple(f.name for f in fields(cls))

    @classmethod
    def from_variables(cls, values: Mapping[str, Any]) -> "AcacParameters":
        """The parameters from values by AcacController's variable names (any subset: the others
        keep the defaults).  The one reading of those names: the FMU and the in-process loop both
        call it.  An unknown name is a ValueError naming it and the known ones."""
        known = cls.names()
        unknown = [name for name in values if name not in known]
        if unknown:
            raise ValueError(f"unknown AcacController parameter(s) {', '.join(map(repr, unknown))}; "
                             f"expected some of {', '.join(known)}")
        return cls(**values)

    def box(self) -> tuple[tuple[float, float], ...]:
        return ((self.f1_min, self.f1_max), (self.f2_min, self.f2_max),
                (self.g0_min, self.g0_max), (self.g1_min, self.g1_max))

    def theta0(self) -> list[float]:
        return [self.f1_0, self.f2_0, self.g0_0, self.g1_0]

    def P0(self) -> list[float]:
        """P(0) as a row-major 4x4 list."""
        d = (self.P0_f, self.P0_f, self.P0_g, self.P0_g)
        return [d[i] if i == j else 0.0 for i in range(N_THETA) for j in range(N_THETA)]

    def problems(self) -> list[str]:
        """Every problem of the parameter set, each naming the variables, values and rule."""
        out: list[str] = []

        def finite(name: str) -> bool:
            v = getattr(self, name)
            if isinstance(v, bool):
                return True
            if not math.isfinite(v):
                out.append(f"{name} = {v!r} is not a finite number")
                return False
            return True

        ok = {n: finite(n) for n in self.names()}

        def need(names: tuple[str, ...], cond: bool, rule: str) -> None:
            if all(ok[n] for n in names) and not cond:
                values = ", ".join(f"{n} = {getattr(self, n)!r}" for n in names)
                out.append(f"{values}: expected {rule}")

        need(("Ts",), self.Ts > 0.0, "Ts > 0 s")
        need(("eta",), self.eta >= 0.0, "eta >= 0")
        need(("k_i_plus",), self.k_i_plus >= 0.0, "k_i_plus >= 0")
        need(("k_i_minus",), self.k_i_minus >= 0.0, "k_i_minus >= 0")
        need(("c_i",), 0.0 <= self.c_i <= 1.0, "0 <= c_i <= 1")
        need(("k_f",), self.k_f >= 0.0, "k_f >= 0")
        need(("lambda_rls",), 0.0 < self.lambda_rls <= 1.0, "lambda_rls in (0, 1]")
        need(("u_max",), self.u_max > 0.0, "u_max > 0 V")
        need(("P0_f",), self.P0_f > 0.0, "P0_f > 0")
        need(("P0_g",), self.P0_g > 0.0, "P0_g > 0")
        need(("P_trace_max",), self.P_trace_max > 0.0, "P_trace_max > 0")
        need(("excitation_dy",), self.excitation_dy >= 0.0, "excitation_dy >= 0 rad")
        need(("excitation_du",), self.excitation_du >= 0.0, "excitation_du >= 0 V")
        if isinstance(self.rls_guard, bool) or self.rls_guard not in RLS_GUARDS:
            out.append(f"rls_guard = {self.rls_guard!r}: expected one of "
                       + ", ".join(f"{k} ({v})" for k, v in RLS_GUARDS.items()))
        need(("gs_pole_max",), self.gs_pole_max > 0.0, "gs_pole_max > 0")
        need(("g0_min",), self.g0_min > 0.0, "g0_min > 0 (the golden-section law divides by g0 + eta)")
        for name in THETA_NAMES:
            lo, hi, x0 = f"{name}_min", f"{name}_max", f"{name}_0"
            need((lo, hi), getattr(self, lo) <= getattr(self, hi), f"{lo} <= {hi}")
            need((lo, x0, hi), getattr(self, lo) <= getattr(self, x0) <= getattr(self, hi),
                 f"the initial estimate inside its box, {lo} <= {x0} <= {hi}")
        return out

    def check(self) -> None:
        problems = self.problems()
        if problems:
            raise ValueError("; ".join(problems))


def floats(n):
    """``n`` zeros: a C array (owned by the caller) in the compiled module, a list as Python."""
    if cython.compiled:
        return _new_doubles(n)
    return [0.0] * n


def project(theta, box, eta=0.0, pole_max=_INF):
    """Projection onto the admissible set, a new list: each estimate clipped to its box [lo, hi], then
    |g1| <= pole_max*(g0 + eta) (the pole -g1/(g0 + eta) of the golden-section recursion (15)
    inside the circle of radius pole_max), then the box again (the box wins a conflict).  What
    :meth:`Rls.project` does to the estimates in place."""
    rls = Rls(theta, [0.0] * (N_THETA * N_THETA), box, False)
    rls.project(eta, pole_max)
    return rls.theta


class Rls:
    """Recursive least squares with forgetting (the paper's, after eq. 13), box projection and a
    guard against covariance windup.

    With forgetting and a regressor that does not excite every direction (the loop at rest), P
    grows like lambda^-k in the unexcited directions and the next disturbance throws the
    estimates.  Two guards, each off by default in this class (the law chooses, ``rls_guard``):

    * excitation (``dy_min``, ``du_min`` > 0): an update whose regressor did not move,
      |y(k-1) - y(k-2)| < dy_min and |u(k-1) - u(k-2)| < du_min, is made with lambda = 1 (no
      forgetting: P cannot grow there); every other update is the paper's, exactly.
      ``n_unexcited`` counts the updates where it acted;
    * constant trace (``trace_max`` finite): after every update P is scaled down to
      trace(P) = trace_max when it exceeds it (the direction of P is kept); ``n_trace_limits``.

    ``P`` is kept exactly symmetric (the upper triangle is computed and mirrored).  Should P ever
    lose positivity through rounding (d = lambda + phi^T P phi < lambda/2, or a non-finite
    value), it is reset to P(0) and the update skipped; ``n_resets`` counts that.

    The estimates, P, P(0) and the box are flat arrays (``theta``, ``P``, ``P0``, ``box`` give
    copies: a list, a list, a list and a tuple of (lo, hi) pairs).
    """

    def __init__(self, theta0, P0, box, projected=True):
        box = tuple((float(lo), float(hi)) for lo, hi in box)
        if len(theta0) != N_THETA or len(P0) != N_THETA * N_THETA or len(box) != N_THETA:
            raise ValueError(f"Rls needs {N_THETA} estimates, {N_THETA * N_THETA} covariance entries and "
                             f"{N_THETA} bounds, got {len(theta0)}, {len(P0)} and {len(box)}")
        self._theta = floats(N_THETA)
        self._P = floats(N_THETA * N_THETA)
        self._P0 = floats(N_THETA * N_THETA)
        self._box = floats(2 * N_THETA)
        self._w = floats(N_THETA)
        self._newP = floats(N_THETA * N_THETA)
        for i in range(N_THETA):
            self._theta[i] = float(theta0[i])
            self._box[2 * i] = box[i][0]
            self._box[2 * i + 1] = box[i][1]
        for i in range(N_THETA * N_THETA):
            self._P0[i] = float(P0[i])
            self._P[i] = self._P0[i]
        if projected:
            self.project(0.0, _INF)
        self.n_updates = 0
        self.n_resets = 0
        self.n_trace_limits = 0
        self.n_unexcited = 0
        self.last_error = 0.0

    def __dealloc__(self):  # the compiled Rls only
        _free(self._theta)
        _free(self._P)
        _free(self._P0)
        _free(self._box)
        _free(self._w)
        _free(self._newP)

    @property
    def theta(self):
        return [self._theta[i] for i in range(N_THETA)]

    @property
    def P(self):
        return [self._P[i] for i in range(N_THETA * N_THETA)]

    @property
    def P0(self):
        return [self._P0[i] for i in range(N_THETA * N_THETA)]

    @property
    def box(self):
        return tuple((self._box[2 * i], self._box[2 * i + 1]) for i in range(N_THETA))

    def estimate(self, i):
        """theta[i] (F1, F2, G0, G1)."""
        if not 0 <= i < N_THETA:
            raise IndexError(f"estimate {i!r} is not in 0..{N_THETA - 1}")
        return self._theta[i]

    def project(self, eta, pole_max):
        """The estimates onto the admissible set, in place (see :func:`project`)."""
        th = self._theta
        box = self._box
        for i in range(N_THETA):
            v = th[i]
            lo = box[2 * i]
            hi = box[2 * i + 1]
            th[i] = lo if v < lo else (hi if v > hi else v)
        lim = pole_max * (th[G0] + eta)
        g1 = th[G1]
        if g1 > lim or g1 < -lim:
            g1 = lim if g1 > 0.0 else -lim
            lo = box[2 * G1]
            hi = box[2 * G1 + 1]
            th[G1] = lo if g1 < lo else (hi if g1 > hi else g1)

    def update(self, phi, y, lam, trace_max=_INF, eta=0.0, pole_max=_INF, dy_min=0.0, du_min=0.0):
        """One update with regressor phi = [y(k-1), y(k-2), u(k-1), u(k-2)] and measurement y:
        forgetting factor lam, trace bound trace_max, pole bound |g1| <= pole_max*(g0 + eta) in
        the projection, and the excitation guard dy_min (rad), du_min (V) (0: off)."""
        P = self._P
        th = self._theta
        w = self._w
        p0 = phi[0]
        p1 = phi[1]
        p2 = phi[2]
        p3 = phi[3]
        dy = p0 - p1
        du = p2 - p3
        if -dy_min < dy < dy_min and -du_min < du < du_min:
            lam = 1.0  # no new direction in the data: keep what is known, do not forget
            self.n_unexcited += 1
        # w = P phi
        for i in range(N_THETA):
            w[i] = P[4 * i] * p0 + P[4 * i + 1] * p1 + P[4 * i + 2] * p2 + P[4 * i + 3] * p3
        d = lam + (p0 * w[0] + p1 * w[1] + p2 * w[2] + p3 * w[3])
        eps = y - (th[0] * p0 + th[1] * p1 + th[2] * p2 + th[3] * p3)
        self.last_error = eps
        if not (math.isfinite(d) and d >= 0.5 * lam and math.isfinite(eps)):
            for i in range(N_THETA * N_THETA):
                P[i] = self._P0[i]
            self.n_resets += 1
            return
        # theta += K eps, K = w / d
        g = eps / d
        for i in range(N_THETA):
            th[i] = th[i] + w[i] * g
        self.project(eta, pole_max)
        inv_lam = 1.0 / lam
        newP = self._newP
        trace = 0.0
        for i in range(N_THETA):
            for j in range(i, N_THETA):
                # P is symmetric: compute the upper triangle and mirror it
                v = (P[4 * i + j] - w[i] * w[j] / d) * inv_lam
                newP[4 * i + j] = v
                newP[4 * j + i] = v
            trace += newP[5 * i]
        if trace > trace_max:
            s = trace_max / trace
            for i in range(N_THETA * N_THETA):
                newP[i] = newP[i] * s
            self.n_trace_limits += 1
        for i in range(N_THETA * N_THETA):
            P[i] = newP[i]
        self.n_updates += 1

    def save(self):
        return {"theta": self.theta, "P": self.P, "n_updates": self.n_updates,
                "n_resets": self.n_resets, "n_trace_limits": self.n_trace_limits,
                "n_unexcited": self.n_unexcited, "last_error": self.last_error}

    def load(self, s):
        theta = [float(v) for v in s["theta"]]
        P = [float(v) for v in s["P"]]
        if len(theta) != N_THETA or len(P) != N_THETA * N_THETA:
            raise ValueError(f"RLS state needs 4 estimates and 16 covariance entries, got {len(theta)} and {len(P)}")
        for i in range(N_THETA):
            self._theta[i] = theta[i]
        for i in range(N_THETA * N_THETA):
            self._P[i] = P[i]
        self.n_updates = int(s["n_updates"])
        self.n_resets = int(s["n_resets"])
        self.n_trace_limits = int(s["n_trace_limits"])
        self.n_unexcited = int(s.get("n_unexcited", 0))  # absent from states saved before the guard
        self.last_error = float(s["last_error"])


#: the law's memory, saved and restored as is (names follow the index convention above)
_HISTORY = ("y1", "y2", "u1", "u2", "e1", "ugs1", "ui1", "r1")


class AcacLaw:
    """One ACAC/FACAC controller: call :meth:`sample` once per sample period.

    ``p`` may be replaced between samples (the FMU does that for its tunable parameters); the
    box, the initial estimates and P(0) are taken by :meth:`reset` only.  The diagnostic values of
    the last sample are attributes: ``e``, ``u_gs``, ``u_i``, ``u_f``, ``v`` (the unsaturated sum), ``u`` and ``saturated``.
    """

    def __init__(self, p=None):
        self._phi = floats(N_THETA)
        self.p = p if p is not None else AcacParameters()
        self._p.check()
        self.reset()

    def __dealloc__(self):  # the compiled law only
        _free(self._phi)

    @property
    def p(self):
        """The parameters (an :class:`AcacParameters`); setting them takes their values for the next
        samples (the sample computes with these copies)."""
        return self._p

    @p.setter
    def p(self, p):
        self._p = p
        self.eta = p.eta
        self.k_i_plus = p.k_i_plus
        self.k_i_minus = p.k_i_minus
        self.c_i = p.c_i
        self.k_f = p.k_f
        self.feedforward = bool(p.feedforward)
        self.ui_reset = bool(p.ui_reset)
        self.ui_literal = bool(p.ui_literal)
        self.gs_literal = bool(p.gs_literal)
        self.lambda_rls = p.lambda_rls
        self.u_max = p.u_max
        self.rls_guard = int(p.rls_guard)
        self.excitation_dy = p.excitation_dy
        self.excitation_du = p.excitation_du
        self.P_trace_max = p.P_trace_max
        self.gs_pole_max = p.gs_pole_max

    def reset(self):
        """Back to the state before the first sample."""
        p = self._p
        self.rls = Rls(p.theta0(), p.P0(), p.box())
        self.k = 0
        self.y1 = self.y2 = self.u1 = self.u2 = self.e1 = self.ugs1 = self.ui1 = self.r1 = 0.0
        self.e = self.u_gs = self.u_i = self.u_f = self.v = self.u = 0.0
        self.saturated = False

    @property
    def theta(self):
        """Current estimates [f1, f2, g0, g1] (a copy)."""
        return self.rls.theta

    def sample(self, theta_ref, theta_m):
        """Sample k: measure r(k) = theta_ref, y(k) = theta_m (rad); return u(k) (V)."""
        r = float(theta_ref)
        y = float(theta_m)
        if self.k == 0:
            self.y1 = self.y2 = y
            self.r1 = y
        elif self.k >= 2:
            phi = self._phi
            phi[0] = self.y1
            phi[1] = self.y2
            phi[2] = self.u1
            phi[3] = self.u2
            guard = self.rls_guard
            if guard == RLS_GUARD_EXCITATION:
                self.rls.update(phi, y, self.lambda_rls, _INF, self.eta, self.gs_pole_max, self.excitation_dy,
                                self.excitation_du)
            else:
                self.rls.update(phi, y, self.lambda_rls, self.P_trace_max if guard == RLS_GUARD_TRACE else _INF,
                                self.eta, self.gs_pole_max, 0.0, 0.0)
        th = self.rls._theta
        f1 = th[F1]
        f2 = th[F2]
        g0 = th[G0]
        g1 = th[G1]

        e = y - r
        dr = r - self.r1
        de = e - self.e1
        # golden-section control (15)
        u_gs = -(L1 * f1 * e + L2 * f2 * self.e1 + g1 * self.ugs1) / (g0 + self.eta)
        # logical integral (16) with switching gain; the paper's reset rule in either reading:
        # literally no integral while r holds still, or the integral reset where r moves
        if self.ui_reset and (dr == 0.0) == self.ui_literal:
            held = u_i = 0.0
            increment = 0.0
        else:
            k_i = self.k_i_plus if e * de > 0.0 else self.k_i_minus
            increment = -k_i * e
            held = self.c_i * self.ui1
            u_i = held + increment
        # feedforward (17)
        u_f = self.k_f * dr if self.feedforward else 0.0
        v = u_gs + u_i + u_f
        # saturation with anti-windup (conditional integration): while the sum is saturated,
        # the integral may not move deeper into that limit than max(held value, 0) -- it stops,
        # or unwinds towards 0 when it is on the other side; and |u_i| <= u_max always.
        u_max = self.u_max
        if v > u_max and increment > 0.0:
            cap = held if held > 0.0 else 0.0
            if u_i > cap:
                u_i = cap
        elif v < -u_max and increment < 0.0:
            cap = held if held < 0.0 else 0.0
            if u_i < cap:
                u_i = cap
        if u_i > u_max:
            u_i = u_max
        elif u_i < -u_max:
            u_i = -u_max
        v = u_gs + u_i + u_f
        u = u_max if v > u_max else (-u_max if v < -u_max else v)

        self.y2 = self.y1
        self.y1 = y
        self.u2 = self.u1
        self.u1 = u
        # anti-windup of (15): the recursion remembers the part of u(k) that reached the plant
        # (equal to u_gs when nothing saturates); the literal reading winds up in saturation and
        # makes the first step samples go +u_max, -u_max, +u_max
        ugs_fed = u_gs if self.gs_literal else u - u_i - u_f
        self.e1 = e
        self.ugs1 = ugs_fed
        self.ui1 = u_i
        self.r1 = r
        self.e = e
        self.u_gs = u_gs
        self.u_i = u_i
        self.u_f = u_f
        self.v = v
        self.u = u
        self.saturated = v > u_max or v < -u_max
        self.k += 1
        return u

    # -- state ------------------------------------------------------------------------------
    def save(self):
        """Everything but the parameters, as fresh JSON-compatible values."""
        s = {name: getattr(self, name) for name in _HISTORY}
        s.update(k=self.k, rls=self.rls.save(), e=self.e, u_gs=self.u_gs, u_i=self.u_i,
                 u_f=self.u_f, v=self.v, u=self.u, saturated=self.saturated)
        return s

    def load(self, s):
        try:
            for name in _HISTORY + ("e", "u_gs", "u_i", "u_f", "v", "u"):
                setattr(self, name, float(s[name]))
            self.k = int(s["k"])
            self.saturated = bool(s["saturated"])
            self.rls.load(s["rls"])
        except (KeyError, TypeError) as exc:
            raise ValueError(f"not a state of AcacLaw: {exc!r}") from None


# ----------------------------------------------------------------------------------------------
# The controller FMU's step
# ----------------------------------------------------------------------------------------------
#: Sampler.fmu_step's codes (AcacController words each as its message)
OK, ERR_STEP_SIZE, ERR_OFF_GRID, ERR_CROSSES_SAMPLE, ERR_U_NOT_FINITE, ERR_OUTPUT_NOT_FINITE, ERR_POSITION = range(7)
#: |Ts/h - N| <= STEP_RTOL * Ts/h: the communication step h is accepted as Ts/N
STEP_RTOL = 1e-9
#: currentCommunicationPoint must match start + (samples + fraction)*Ts to this, relative to Ts
TIME_RTOL = 1e-6
#: the largest denominator of the position inside a sample period: beyond, den * N could overflow
POSITION_DEN_MAX = 2 ** 31
#: the controller's outputs, in the order Sampler.bind takes their value references (Reals, then
#: saturated and n_samples)
OUTPUT_NAMES = ("u", "e", "f1_hat", "f2_hat", "g0_hat", "g1_hat", "u_gs", "u_i", "u_f", "saturated", "n_samples")


def gcd(a, b):
    """The greatest common divisor of two integers >= 0 (Euclid)."""
    while b:
        a, b = b, a % b
    return a


class Sampler:
    """The controller FMU's step on its values: the sample clock around an :class:`AcacLaw`.

    The sample period ``Ts`` and the start time are fixed; a communication step must be Ts/N for an
    integer N >= 1 (checked once per new step size, :meth:`substeps`); the position
    inside the sample period is the exact fraction ``num``/``den`` of Ts, the sample count the
    FMU's ``n_samples``: time is never accumulated in floats.  A step that starts on a sample
    instant takes theta_ref and theta_m as the values hold them, computes u(k) and publishes it at
    once, held until the next sample (zero-order hold).  Compiled, the native wrapper calls
    :meth:`fmu_step` without the interpreter."""

    def __init__(self, law, Ts, start_time):
        self.law = law
        self.Ts = Ts
        self.start_time = start_time
        self.num = 0
        self.den = 1
        self.fit_Ts = _INF
        self.fit_h = _INF
        self.fit_n = 0
        self.vr_out = _new_int64s_or_list(len(OUTPUT_NAMES))
        if not cython.compiled:
            self.V = None
            self.VI = None
        self.vr_theta_ref = -1
        self.vr_theta_m = -1

    def __dealloc__(self):  # the compiled Sampler only
        _free(self.vr_out)

    def substeps(self, h):
        """N with h = Ts/N (relative tolerance :data:`STEP_RTOL`), or 0 when there is none; Ts/h
        rounded half to even, as Python's round."""
        ratio = self.Ts / h
        if not (math.isfinite(ratio) and ratio <= POSITION_DEN_MAX):
            return 0
        f = int(math.floor(ratio))
        d = ratio - f
        n = f + 1 if d > 0.5 or (d == 0.5 and f % 2 == 1) else f
        if n < 1 or abs(ratio - n) > STEP_RTOL * ratio:
            return 0
        return n

    def bind(self, values, inputs, outputs):
        """Step on an FMU's values (``fmus.common.values.Values``): read theta_ref and theta_m at
        the value references ``inputs``, write the outputs of :data:`OUTPUT_NAMES` at ``outputs``."""
        n_out = len(OUTPUT_NAMES)
        if len(inputs) != 2 or len(outputs) != n_out:
            raise ValueError(f"Sampler.bind: expected 2 inputs and {n_out} outputs, got {len(inputs)} and "
                             f"{len(outputs)}")
        for vr in (*inputs, *outputs[:n_out - 2]):
            values.real_value(vr)  # IndexError unless it holds a Real
        for vr in outputs[n_out - 2:]:
            values.integer_value(vr)  # ... an Integer or a Boolean
        self.vr_theta_ref = inputs[0]
        self.vr_theta_m = inputs[1]
        for i in range(n_out):
            self.vr_out[i] = outputs[i]
        if cython.compiled:
            fast = cython.cast(cython.pointer(dmservo_fast),
                               PyCapsule_GetPointer(values.capsule, DMSERVO_FAST_CAPSULE))
            if fast.version != DMSERVO_FAST_VERSION:
                raise ValueError(f"Sampler.bind: the values are of version {fast.version}, this law steps on "
                                 f"version {DMSERVO_FAST_VERSION}")
            self.V = fast.real
            self.VI = fast.integer
            fast.model = cython.cast(cython.p_void, self)
            fast.do_step = _sampler_step
        else:
            self.V = values.real
            self.VI = values.integer
        values.model = self

    def expected_time(self, n_samples):
        """The communication point the position gives (s): start + (periods + num/den) Ts."""
        periods = n_samples if self.num == 0 else n_samples - 1  # sample periods completed
        return self.start_time + (periods + self.num / float(self.den)) * self.Ts

    def fmu_step(self, t, h):
        """The FMU's step from t by h (s): 0 or a code (ERR_...: AcacController words each)."""
        if h != self.fit_h or self.Ts != self.fit_Ts:  # a new step size: checked once
            n = self.substeps(h)
            if n == 0:
                return ERR_STEP_SIZE
            self.fit_Ts = self.Ts
            self.fit_h = h
            self.fit_n = n
        V = self.V
        VI = self.VI
        out = self.vr_out
        n_samples = VI[out[10]]
        num = self.num
        den = self.den
        n = self.fit_n
        expected = self.expected_time(n_samples)
        if abs(t - expected) > TIME_RTOL * self.Ts + 1e-12 * abs(expected):
            return ERR_OFF_GRID
        if den > POSITION_DEN_MAX or n > POSITION_DEN_MAX:
            return ERR_POSITION
        # new position num/den + 1/n, reduced
        new_num = num * n + den
        new_den = den * n
        g = gcd(new_num, new_den)
        new_num = new_num // g
        new_den = new_den // g
        if new_num > new_den:
            return ERR_CROSSES_SAMPLE
        if num == 0:
            u = self.law.sample(V[self.vr_theta_ref], V[self.vr_theta_m])
            th = self.law.rls._theta
            V[out[0]] = u
            V[out[1]] = self.law.e
            V[out[2]] = th[F1]
            V[out[3]] = th[F2]
            V[out[4]] = th[G0]
            V[out[5]] = th[G1]
            V[out[6]] = self.law.u_gs
            V[out[7]] = self.law.u_i
            V[out[8]] = self.law.u_f
            VI[out[9]] = 1 if self.law.saturated else 0
            VI[out[10]] = n_samples + 1
            if not math.isfinite(u):  # cannot happen with finite inputs and valid parameters
                return ERR_U_NOT_FINITE
        if new_num == new_den:
            self.num = 0
            self.den = 1
        else:
            self.num = new_num
            self.den = new_den
        if num == 0:
            for i in range(9):
                if not math.isfinite(V[out[i]]):
                    return ERR_OUTPUT_NOT_FINITE
        return OK


def _new_int64s_or_list(n):
    if cython.compiled:
        return _new_int64s(n)
    return [0] * n


def _sampler_step(model, t, h):
    # the wrapper's fmi2DoStep (compiled only): what SpecSlave.do_step refuses goes to Python
    if not (0.0 < h < _INF and -_INF < t < _INF):
        return DMSERVO_DECLINED
    return cython.cast(Sampler, model).fmu_step(t, h)
