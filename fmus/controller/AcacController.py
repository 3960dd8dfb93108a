"""AcacController: the ACAC / FACAC law of ``dmservo_controller.law`` as an FMI 2.0 co-simulation slave.

Thin glue: the law is in :mod:`dmservo_controller.law`.  Sampling (README.md, "Sampling"):

* the sample period ``Ts`` is fixed; a communication step must be Ts/N for an integer N >= 1
  (relative tolerance 1e-9), and may not straddle a sample instant;
* the position inside the sample period is an exact fraction of integers, the sample count an
  integer: time is never accumulated in floats;
* a step that starts on a sample instant t_k takes theta_ref and theta_m as set for t_k,
  computes u(k) and publishes it at once, held until the next sample (zero-order hold), so a
  Gauss-Seidel master that steps the controller before the plant adds no delay.
"""
from __future__ import annotations

# first, before anything imports them: a missing package is named with the command that installs it
from dmservo_fmu_common.requirements import require

require("AcacController", "pythonfmu")

import math
from typing import Any

from dmservo_controller.law import RLS_GUARDS, AcacLaw, AcacParameters
from dmservo_fmu_common.slave import FmuInputError, SpecSlave
from dmservo_fmu_common.spec import Var, parameter, real

#: |Ts/h - N| <= STEP_RTOL * Ts/h: the communication step h is accepted as Ts/N
STEP_RTOL = 1e-9
#: currentCommunicationPoint must match start + (samples + fraction)*Ts to this, relative to Ts
TIME_RTOL = 1e-6

_D = AcacParameters()


def _p(name: str, unit: str, description: str, tunable: bool, **kw) -> Var:
    return parameter(name, getattr(_D, name), unit, description, tunable=tunable, **kw)


def _bool(name: str, description: str) -> Var:
    return Var(name, "Boolean", "parameter", "tunable", getattr(_D, name), None, description)


def _out(name: str, start: float, unit: str, description: str) -> Var:
    return real(name, "output", "discrete", start, unit, description)


def _box(name: str, unit: str, what: str) -> tuple[Var, Var]:
    return (_p(f"{name}_min", unit, f"lower bound of {what} (projection box)", False),
            _p(f"{name}_max", unit, f"upper bound of {what} (projection box)", False))


VARIABLES: tuple[Var, ...] = (
    # inputs
    real("theta_ref", "input", "continuous", 0.0, "rad", "reference angle theta_r, sampled at t_k"),
    real("theta_m", "input", "continuous", 0.0, "rad", "measured load angle theta_m, sampled at t_k"),
    # outputs (change only at sample instants)
    _out("u", 0.0, "V", "command u(k) = sat(u_gs + u_i [+ u_f]), held over [t_k, t_k+Ts)"),
    _out("e", 0.0, "rad", "tracking error e(k) = theta_m(k) - theta_ref(k)"),
    _out("f1_hat", _D.f1_0, "1", "RLS estimate of f1 used for u(k)"),
    _out("f2_hat", _D.f2_0, "1", "RLS estimate of f2 used for u(k)"),
    _out("g0_hat", _D.g0_0, "rad/V", "RLS estimate of g0 used for u(k)"),
    _out("g1_hat", _D.g1_0, "rad/V", "RLS estimate of g1 used for u(k)"),
    _out("u_gs", 0.0, "V", "golden-section control u_gs(k), eq. (15), before the saturation"),
    _out("u_i", 0.0, "V", "logical integral u_i(k), eq. (16), after anti-windup"),
    _out("u_f", 0.0, "V", "feedforward u_f(k) = k_f (theta_ref(k) - theta_ref(k-1)), eq. (17); 0 for ACAC"),
    Var("saturated", "Boolean", "output", "discrete", False, None, "u(k) is at the saturation +-u_max"),
    Var("n_samples", "Integer", "output", "discrete", 0, None, "number of samples taken so far", min=0),
    # parameters
    _p("Ts", "s", "sample period (fixed); communication steps must be Ts/N, N integer", False,
       min=0.0, min_open=True),
    _p("eta", "rad/V", "golden-section regularisation eta in (15) (paper: 1.8e-4)", True, min=0.0),
    _p("k_i_plus", "V/rad", "logical-integral gain while e*(e - e_prev) > 0 (paper: k_i = 85)", True, min=0.0),
    _p("k_i_minus", "V/rad", "logical-integral gain otherwise (paper: k_i = 85)", True, min=0.0),
    _p("c_i", "1", "logical-integral factor c in u_i(k) = c u_i(k-1) - k_i e(k) (paper: 1)", True,
       min=0.0, max=1.0),
    _p("k_f", "V/rad", "feedforward gain k_f (paper: 115)", True, min=0.0),
    _bool("feedforward", "true: FACAC u = u_gs + u_i + u_f (17); false: ACAC u = u_gs + u_i (14)"),
    _bool("ui_reset", "the reset rule of (16) applies (read as ui_literal says); false: a plain logical integral"),
    _bool("ui_literal", "reading of (16)'s rule: true: u_i(k) = 0 while theta_ref(k) = theta_ref(k-1) (paper "
          "literally); false: the integral acts while theta_ref holds still and u_i(k) = 0 where it moves"),
    _bool("gs_literal", "true: (15) fed with its unsaturated u_gs(k-1) (paper literally); "
          "false: with the applied share u(k-1) - u_i(k-1) - u_f(k-1) (anti-windup)"),
    _p("lambda_rls", "1", "RLS forgetting factor (paper: 0.97)", True, min=0.0, min_open=True, max=1.0),
    _p("u_max", "V", "saturation |u| <= u_max, with anti-windup of u_i", True, min=0.0, min_open=True),
    *_box("f1", "1", "f1"),
    *_box("f2", "1", "f2"),
    *_box("g0", "rad/V", "g0 (g0_min > 0)"),
    *_box("g1", "rad/V", "g1"),
    _p("f1_0", "1", "initial estimate of f1", False),
    _p("f2_0", "1", "initial estimate of f2", False),
    _p("g0_0", "rad/V", "initial estimate of g0", False),
    _p("g1_0", "rad/V", "initial estimate of g1", False),
    _p("P0_f", "1", "initial RLS covariance, diagonal entries for f1, f2", False, min=0.0, min_open=True),
    _p("P0_g", "rad2/V2", "initial RLS covariance, diagonal entries for g0, g1", False, min=0.0, min_open=True),
    Var("rls_guard", "Integer", "parameter", "tunable", _D.rls_guard, None,
        "guard against RLS covariance windup: " + "; ".join(f"{k} {v}" for k, v in RLS_GUARDS.items())
        + " (1: lambda = 1 in updates whose regressor did not move, else the paper's RLS; "
        "2: trace(P) <= P_trace_max)", min=min(RLS_GUARDS), max=max(RLS_GUARDS)),
    _p("excitation_dy", "rad", "rls_guard = 1: an update is unexcited when |theta_m(k-1) - theta_m(k-2)| < this "
       "and |u(k-1) - u(k-2)| < excitation_du", True, min=0.0),
    _p("excitation_du", "V", "rls_guard = 1: the command's part of the excitation test", True, min=0.0),
    _p("P_trace_max", "1", "rls_guard = 2: bound on trace(P), P scaled down when it exceeds it (mixed units)",
       True, min=0.0, min_open=True),
    _p("gs_pole_max", "1", "projection also keeps |g1_hat| <= gs_pole_max*(g0_hat + eta)", True,
       min=0.0, min_open=True),
)

_PARAM_NAMES = AcacParameters.names()


class AcacController(SpecSlave):
    """All-coefficient adaptive controller (ACAC/FACAC), sampled at Ts, zero-order hold."""

    VARIABLES = VARIABLES

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.author = "dmservo"
        self.description = "All-coefficient adaptive control (ACAC/FACAC) of a servo, sampled, zero-order hold"
        self._law: AcacLaw | None = None
        self._pos = (0, 1)  # position inside the current sample period, as num/den of Ts
        self._fit = (None, None, 0)  # (Ts, h, N) of the last step size checked: steps repeat it

    # -- parameters -------------------------------------------------------------------------------
    def _parameters(self) -> AcacParameters:
        return AcacParameters.from_variables({name: getattr(self, name) for name in _PARAM_NAMES})

    def check_parameters(self) -> list[str]:
        return self._parameters().problems()

    def parameters_changed(self) -> None:
        if self._law is not None:
            self._law.p = self._parameters()

    def initialize(self, start_time: float) -> None:
        self._law = AcacLaw(self._parameters())
        self._pos = (0, 1)
        self.n_samples = 0

    # -- stepping ---------------------------------------------------------------------------------
    def _substeps(self, h: float) -> int:
        ratio = self.Ts / h
        if not math.isfinite(ratio):  # h so small that Ts/h overflows (h = 5e-324): no integer N
            raise FmuInputError(f"communicationStepSize = {h!r} s is too small for the sample period Ts = "
                                f"{self.Ts!r} s: Ts/h = {ratio!r}, expected Ts/N for an integer N >= 1")
        n = round(ratio)
        if n < 1 or abs(ratio - n) > STEP_RTOL * ratio:
            raise FmuInputError(
                f"communicationStepSize = {h!r} s does not fit the sample period Ts = {self.Ts!r} s: "
                f"expected Ts/N for an integer N >= 1 (Ts/h = {ratio!r})"
            )
        return n

    def step(self, current_time: float, step_size: float) -> bool:
        law = self._law
        ts, h, n = self._fit
        if step_size != h or self.Ts != ts:
            n = self._substeps(step_size)
            self._fit = (self.Ts, step_size, n)
        num, den = self._pos
        periods = self.n_samples if num == 0 else self.n_samples - 1  # sample periods completed
        expected = self.start_time + (periods + num / den) * self.Ts
        if abs(current_time - expected) > TIME_RTOL * self.Ts + 1e-12 * abs(expected):
            raise FmuInputError(
                f"currentCommunicationPoint = {current_time!r} s: expected {expected!r} s "
                f"(startTime {self.start_time!r} s + {periods} sample periods Ts = {self.Ts!r} s + {num}/{den} Ts)"
            )
        # new position num/den + 1/n, reduced
        new_num, new_den = num * n + den, den * n
        g = math.gcd(new_num, new_den)
        new_num, new_den = new_num // g, new_den // g
        if new_num > new_den:
            raise FmuInputError(
                f"communication step [{current_time!r}, {current_time + step_size!r}] s crosses the sample "
                f"instant at {self.start_time + (periods + 1) * self.Ts!r} s (at {num}/{den} of Ts = "
                f"{self.Ts!r} s a step of Ts/{n} does not end on the sample instant)"
            )
        if num == 0:
            u = law.sample(self.theta_ref, self.theta_m)
            f1, f2, g0, g1 = law.rls.theta
            self.u, self.e, self.u_gs, self.u_i, self.u_f = u, law.e, law.u_gs, law.u_i, law.u_f
            self.f1_hat, self.f2_hat, self.g0_hat, self.g1_hat = f1, f2, g0, g1
            self.saturated = law.saturated
            self.n_samples += 1
            if not math.isfinite(u):  # cannot happen with finite inputs and valid parameters
                raise FmuInputError(f"u = {u!r} at sample {self.n_samples - 1}: the law produced a non-finite value")
        self._pos = (0, 1) if new_num == new_den else (new_num, new_den)
        return True

    # -- FMU state --------------------------------------------------------------------------------
    def save_internal(self) -> dict[str, Any]:
        return {"pos": list(self._pos), "law": None if self._law is None else self._law.save()}

    def load_internal(self, internal: dict[str, Any]) -> None:
        num, den = (int(v) for v in internal["pos"])
        self._pos = (num, den)
        if internal["law"] is None:
            self._law = None
        else:
            self._law = AcacLaw(self._parameters())
            self._law.load(internal["law"])
