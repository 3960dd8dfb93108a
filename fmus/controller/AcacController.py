"""AcacController: the ACAC / FACAC law of ``fmus.controller.law`` as an FMI 2.0 co-simulation slave.

Thin glue: the law is in :mod:`fmus.controller.law`.  Sampling (README.md, "Sampling"):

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
from fmus.common.requirements import require

require("AcacController", "pythonfmu")

import math
from typing import Any

from pythonfmu.enums import Fmi2Status

from fmus.common.compiled import fmu_modules
from fmus.common.metadata import default_experiment
from fmus.common.slave import FmuInputError, SpecSlave
from fmus.common.spec import Var, parameter, quoted, real
from fmus.controller import law as _law_source
from fmus.controller.law import OUTPUT_NAMES, POSITION_DEN_MAX, RLS_GUARDS, AcacParameters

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
    _p("eta", "rad/V", f"golden-section regularisation eta in (15) (paper: {quoted(_D.eta)})", True, min=0.0),
    _p("k_i_plus", "V/rad", f"logical-integral gain while e*(e - e_prev) > 0 (paper: k_i = {quoted(_D.k_i_plus)})", True, min=0.0),
    _p("k_i_minus", "V/rad", f"logical-integral gain otherwise (paper: k_i = {quoted(_D.k_i_minus)})", True, min=0.0),
    _p("c_i", "1", f"logical-integral factor c in u_i(k) = c u_i(k-1) - k_i e(k) (paper: {quoted(_D.c_i)})", True,
       min=0.0, max=1.0),
    _p("k_f", "V/rad", f"feedforward gain k_f (paper: {quoted(_D.k_f)})", True, min=0.0),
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
_VR = {v.name: vr for vr, v in enumerate(VARIABLES)}
#: what the law's Sampler reads and writes (Sampler.bind)
_INPUT_VRS = (_VR["theta_ref"], _VR["theta_m"])
_OUTPUT_VRS = tuple(_VR[name] for name in OUTPUT_NAMES)


class AcacController(SpecSlave):
    """All-coefficient adaptive controller (ACAC/FACAC), sampled at Ts, zero-order hold."""

    VARIABLES = VARIABLES
    #: the law compiled ahead of time with the value store, or both as their sources
    MODULES = fmu_modules("AcacController", ("fmus.common.values", "fmus.controller.law"))
    description = "All-coefficient adaptive control (ACAC/FACAC) of a servo, sampled, zero-order hold"
    default_experiment = default_experiment("AcacController")

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        # the law's sample clock and its law (law.Sampler), made at initialisation and kept: the
        # native wrapper steps on it; None before
        self._sampler = None
        if self.MODULES.warning:  # a host that would silently run slower must hear it
            self.log(self.MODULES.warning, status=Fmi2Status.warning)

    @property
    def _law(self):
        return None if self._sampler is None else self._sampler.law

    def _new_sampler(self, law) -> None:
        """The sample clock at the start of a sample period, on this slave's values."""
        self._sampler = self.MODULES["fmus.controller.law"].Sampler(law, float(self.Ts), float(self.start_time))
        self._sampler.bind(self._values, _INPUT_VRS, _OUTPUT_VRS)

    # -- parameters -------------------------------------------------------------------------------
    def _parameters(self) -> AcacParameters:
        return AcacParameters.from_variables({name: getattr(self, name) for name in _PARAM_NAMES})

    def check_parameters(self) -> list[str]:
        return self._parameters().problems()

    def parameters_changed(self) -> None:
        if self._law is not None:
            self._law.p = self._parameters()

    def initialize(self, start_time: float) -> None:
        self._new_sampler(self.MODULES["fmus.controller.law"].AcacLaw(self._parameters()))
        self.n_samples = 0

    # -- stepping ---------------------------------------------------------------------------------
    def _refuse_step_size(self, h: float) -> None:
        """The error of a step size that is not Ts/N (what ``Sampler.substeps`` finds)."""
        ratio = self.Ts / h
        if not math.isfinite(ratio):  # h so small that Ts/h overflows (h = 5e-324): no integer N
            raise FmuInputError(f"communicationStepSize = {h!r} s is too small for the sample period Ts = "
                                f"{self.Ts!r} s: Ts/h = {ratio!r}, expected Ts/N for an integer N >= 1")
        if ratio > POSITION_DEN_MAX:  # the position in the sample period is an exact fraction of such N
            raise FmuInputError(f"communicationStepSize = {h!r} s is too small for the sample period Ts = "
                                f"{self.Ts!r} s: Ts/h = {ratio!r}, expected Ts/N for an integer N <= {POSITION_DEN_MAX}")
        raise FmuInputError(
            f"communicationStepSize = {h!r} s does not fit the sample period Ts = {self.Ts!r} s: "
            f"expected Ts/N for an integer N >= 1 (Ts/h = {ratio!r})"
        )

    def step(self, current_time: float, step_size: float) -> bool:
        # the law's step (Sampler.fmu_step), which the wrapper calls itself when it is compiled
        code = self._sampler.fmu_step(current_time, step_size)
        if code:
            self.step_error(code, current_time, step_size)
        return True

    def step_error(self, code: int, current_time: float, step_size: float) -> None:
        sampler = self._sampler
        num, den = sampler.num, sampler.den
        periods = self.n_samples if num == 0 else self.n_samples - 1  # sample periods completed
        if code == _law_source.ERR_STEP_SIZE:
            self._refuse_step_size(step_size)
        if code == _law_source.ERR_OFF_GRID:
            raise FmuInputError(
                f"currentCommunicationPoint = {current_time!r} s: expected {sampler.expected_time(self.n_samples)!r} s "
                f"(startTime {self.start_time!r} s + {periods} sample periods Ts = {self.Ts!r} s + {num}/{den} Ts)"
            )
        if code == _law_source.ERR_CROSSES_SAMPLE:
            raise FmuInputError(
                f"communication step [{current_time!r}, {current_time + step_size!r}] s crosses the sample "
                f"instant at {self.start_time + (periods + 1) * self.Ts!r} s (at {num}/{den} of Ts = "
                f"{self.Ts!r} s a step of Ts/{sampler.fit_n} does not end on the sample instant)"
            )
        if code == _law_source.ERR_U_NOT_FINITE:  # cannot happen with finite inputs and valid parameters
            raise FmuInputError(f"u = {self.u!r} at sample {self.n_samples - 1}: the law produced a non-finite value")
        if code == _law_source.ERR_OUTPUT_NOT_FINITE:
            self._check_outputs(f"the step from t = {current_time!r} s by {step_size!r} s")
        if code == _law_source.ERR_POSITION:
            raise FmuInputError(
                f"communication step {step_size!r} s at {num}/{den} of Ts = {self.Ts!r} s: the steps within one sample "
                f"period are fractions of Ts whose denominators exceed {POSITION_DEN_MAX} (use fewer, coarser step sizes)")
        raise FmuInputError(f"the controller's step returned the unknown code {code}")

    # -- FMU state --------------------------------------------------------------------------------
    def save_internal(self) -> dict[str, Any]:
        law = self._law
        pos = [0, 1] if law is None else [self._sampler.num, self._sampler.den]
        return {"pos": pos, "law": None if law is None else law.save()}

    def load_internal(self, internal: dict[str, Any]) -> None:
        num, den = (int(v) for v in internal["pos"])
        if not 0 <= num < den <= POSITION_DEN_MAX:
            raise FmuInputError(f"not an FMU state of the controller: the position {num}/{den} in the sample period "
                                f"is not a fraction 0 <= num < den <= {POSITION_DEN_MAX}")
        if internal["law"] is None:
            self._sampler = None
            self._values.detach()
            return
        law = self.MODULES["fmus.controller.law"].AcacLaw(self._parameters())
        law.load(internal["law"])
        self._new_sampler(law)
        self._sampler.num, self._sampler.den = num, den
