"""The sample-period study of the ACAC/FACAC loop with the pure plant model.

Run ``dmservo ts-study`` (about a minute) to print the table that the controller's
README (``fmus/controller/README.md``) records; ``--help`` for options.  Each run is a system of
the catalogue (``ssp.catalogue``: the paper's step and sine scenarios, ACAC or FACAC,
in the plant regime of ``--regime``) through the in-process loop (:func:`dmservo.studies.closed_loop.run`),
with the controller's parameters of :func:`parameters_for` at the period under study, and its
metrics are those of :mod:`dmservo.studies.metrics` (the settling time, for one, is the time from which
the response stays in the 2 % band, interpolated between samples).
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import time
from dataclasses import replace

import numpy as np

from dmservo.studies import closed_loop
from dmservo.studies.metrics import step_metrics, tracking_metrics
from fmus.controller.law import RLS_GUARD_NONE, RLS_GUARD_TRACE, RLS_GUARDS, AcacParameters
from fmus.plant.integrator import PlantSetup
from fmus.plant.model import REGIMES, THM, PlantParameters
from fmus.scenario.signals import SINES, STEP, ScenarioParameters
from ssp.catalogue import CONTROLLERS, SCENARIOS, variant

#: |theta_m| beyond this (rad) counts as divergence and stops the run
DIVERGED_RAD = 100.0
#: the defaults of :class:`AcacParameters` (box, initial estimates) are for its default period, s
TS_REF = AcacParameters.Ts
#: the share of saturated samples is counted from this time on, s (the start-up saturates)
SATURATION_FROM = 1.0


def parameters_for(Ts: float, base: AcacParameters | None = None, scale_box: bool = True) -> AcacParameters:
    """``base`` (default: the defaults) at sample period Ts.

    With ``scale_box`` the g bounds and initial g estimates are scaled by (Ts/TS_REF)^2 (the
    plant's identified g0 + g1 is 4.0e-6, 1.6e-5, 1.1e-4, 4.5e-4, 1.8e-3 rad/V at 1, 2, 5, 10,
    20 ms: proportional to Ts^2 within 12 %) and the initial f1 = 1 + a, f2 = -a follow the
    discrete pole a = exp(-Ts/tau), a(Ts) = a(TS_REF)^(Ts/TS_REF); at TS_REF this is the
    defaults.  The gains (eta, k_i, k_f) are kept, as the paper gives them.
    """
    p = base if base is not None else AcacParameters()
    p = replace(p, Ts=Ts)
    if not scale_box:
        return p
    s = (Ts / TS_REF) ** 2
    f1 = 1.0 + (p.f1_0 - 1.0) ** (Ts / TS_REF) if p.f1_0 > 1.0 else p.f1_0
    f2 = -((-p.f2_0) ** (Ts / TS_REF)) if p.f2_0 < 0.0 else p.f2_0
    return replace(p, g0_min=p.g0_min * s, g0_max=p.g0_max * s, g1_min=p.g1_min * s, g1_max=p.g1_max * s,
                   g0_0=p.g0_0 * s, g1_0=p.g1_0 * s, f1_0=min(max(f1, p.f1_min), p.f1_max),
                   f2_0=min(max(f2, p.f2_min), p.f2_max))


def run_case(scenario: str, controller: str, law: AcacParameters, regime: str = "alternating",
             stop_time: float = 10.0, substeps: int = 1, coupling: str = "gauss-seidel") -> dict[str, float]:
    """The metrics of one run: the catalogue system (scenario, controller) in ``regime`` with the
    controller's parameters ``law`` (its ``feedforward`` is the system's), ``substeps``
    communication steps per sample.

    A step reference gets :func:`dmservo.studies.metrics.step_metrics`, the sines
    :func:`dmservo.studies.metrics.tracking_metrics`, both with the scenario's own times; besides them
    ``e_end``, the error at the last sample (rad; the run ends at the last sample instant up to
    ``stop_time``), and ``saturated_pct``, the share of samples from
    1 s on with the command at the saturation (%).  A run that diverged is ``{"diverged": 1.0}``.
    """
    if substeps < 1:
        raise ValueError(f"substeps = {substeps!r}: expected an integer >= 1")
    values = {k: v for k, v in dataclasses.asdict(law).items() if k != "feedforward"}
    stop_time = round(stop_time / law.Ts) * law.Ts  # the last sample instant (9.999 s at Ts = 3 ms)
    r = closed_loop.run(variant(f"{scenario}_{controller}", regime), controller=values, stop_time=stop_time,
                        base_step=law.Ts / substeps, coupling=coupling, divergence=DIVERGED_RAD)
    if r.diverged:
        return {"diverged": 1.0}
    sp = ScenarioParameters.from_variables(r.parameters["scenario"])
    t, y, u = r["time"], r["theta_m"], r["u"]
    if sp.reference == STEP:
        m = step_metrics(t, y, u, reference=sp.theta_0 + sp.step_amplitude, t_step=sp.step_time,
                         t_disturbance=sp.disturbance_time)
    elif sp.reference == SINES:
        m = tracking_metrics(t, r["e"], t_disturbance=sp.disturbance_time, t_end=stop_time, u=u)
    else:
        raise ValueError(f"scenario {scenario!r}: reference = {sp.reference!r} has no metrics here")
    samples = slice(None, None, substeps)
    late = t[samples] >= SATURATION_FROM
    m["e_end"] = float(r["e"][-1])
    m["saturated_pct"] = 100.0 * float(np.mean(r["saturated"][samples][late])) if np.any(late) else math.nan
    return m


def study(periods, stop_time: float = 10.0, law: AcacParameters | None = None, scale_box: bool = True,
          substeps: int = 1, coupling: str = "gauss-seidel", regime: str = "alternating"):
    """Yield (Ts, law name, scenario, metrics, seconds) for every period, controller and scenario."""
    for Ts in periods:
        p = parameters_for(Ts, law, scale_box)
        for controller in CONTROLLERS:
            for scenario in SCENARIOS:
                t0 = time.perf_counter()
                m = run_case(scenario, controller, p, regime, stop_time, substeps, coupling)
                yield Ts, controller.upper(), scenario, m, time.perf_counter() - t0


def _fmt(v: float, spec: str) -> str:
    return "–" if math.isnan(v) else format(v, spec)


_STEP_COLUMNS = (("settling_time", ".2f"), ("overshoot", ".1f"), ("steady_state_error", ".4f"),
                 ("disturbance_deviation", ".4f"), ("recovery_time", ".2f"), ("e_end", ".4f"))
_SINE_COLUMNS = (("rms_error_before", ".4f"), ("max_error_before", ".4f"), ("rms_error_after", ".4f"),
                 ("max_error_after", ".4f"))
_HEADER = ("step: settling (s) | overshoot (%) | steady-state error (rad) | max abs e after 5 s (rad) "
           "| recovery (s) | e(10 s) (rad) | sine: RMS e 1–5 s (rad) | max abs e 1–5 s | RMS e 5–10 s "
           "| max abs e 5–10 s")


def _cells(m: dict[str, float], columns) -> list[str]:
    if "diverged" in m:
        return ["diverged"] + [""] * (len(columns) - 1)
    return [_fmt(m[key], spec) for key, spec in columns]


def format_table(rows) -> str:
    """Markdown table: one line per (Ts, law) with the step and the sine metrics."""
    lines = [f"| Ts (ms) | law | {_HEADER} | peak abs u step/sine (V) | saturated after 1 s step/sine (%) |",
             "|---|---|" + "---|" * (len(_STEP_COLUMNS) + len(_SINE_COLUMNS) + 2)]
    table: dict[tuple[float, str], dict[str, dict[str, float]]] = {}
    for Ts, mode, scenario, m, _ in rows:
        table.setdefault((Ts, mode), {})[scenario] = m
    for (Ts, mode), res in table.items():
        s, q = res["step"], res["sine"]
        peaks = "/".join("-" if "diverged" in m else _fmt(m["u_max_abs"], ".0f") for m in (s, q))
        sats = "/".join("-" if "diverged" in m else _fmt(m["saturated_pct"], ".0f") for m in (s, q))
        cells = _cells(s, _STEP_COLUMNS) + _cells(q, _SINE_COLUMNS)
        lines.append(f"| {Ts * 1e3:g} | {mode} | " + " | ".join(cells) + f" | {peaks} | {sats} |")
    return "\n".join(lines)


#: the variants behind the decisions of the controller's README, at the default Ts (label, parameter overrides)
DECISIONS: tuple[tuple[str, dict], ...] = (
    ("defaults", {}),
    ("no reset rule", dict(ui_reset=False)),
    ("(16) reset where the reference moves", dict(ui_literal=False)),
    ("u_max = 350 V", dict(u_max=350.0)),
    ("no saturation", dict(u_max=1e6)),
    ("g0_max = 3e-3", dict(g0_max=3e-3)),
    ("loose g box, no pole bound", dict(g0_min=1e-5, g0_max=1e-2, g1_max=1e-2, gs_pole_max=1e9)),
    ("loose g box, pole bound", dict(g0_min=1e-5, g0_max=1e-2, g1_max=1e-2)),
    ("RLS without covariance guard", dict(rls_guard=RLS_GUARD_NONE)),
    ("RLS without guard, loose g box, no pole bound",
     dict(rls_guard=RLS_GUARD_NONE, g0_min=1e-5, g0_max=1e-2, g1_max=1e-2, gs_pole_max=1e9)),
    # the constant-trace form (rls_guard = 2), the estimator before the paper's RLS became the default
    ("P_trace_max = 10", dict(rls_guard=RLS_GUARD_TRACE, P_trace_max=10.0)),
    ("P_trace_max = 1e4, loose g box, no pole bound",
     dict(rls_guard=RLS_GUARD_TRACE, P_trace_max=1e4, g0_min=1e-5, g0_max=1e-2, g1_max=1e-2, gs_pole_max=1e9)),
    ("P_trace_max = 1e4, loose g box, pole bound",
     dict(rls_guard=RLS_GUARD_TRACE, P_trace_max=1e4, g0_min=1e-5, g0_max=1e-2, g1_max=1e-2)),
    ("P_trace_max = 1e4, g0_max = 3e-3", dict(rls_guard=RLS_GUARD_TRACE, P_trace_max=1e4, g0_max=3e-3)),
    ("P_trace_max = 3", dict(rls_guard=RLS_GUARD_TRACE, P_trace_max=3.0)),
    ("P_trace_max = 1e4", dict(rls_guard=RLS_GUARD_TRACE, P_trace_max=1e4)),
    ("P_trace_max = 1e8", dict(rls_guard=RLS_GUARD_TRACE, P_trace_max=1e8)),
    ("P0_f = 1e-2, P0_g = 1e-8", dict(P0_f=1e-2, P0_g=1e-8)),
    ("P0_f = 1e2, P0_g = 1e-4", dict(P0_f=1e2, P0_g=1e-4)),
    ("theta0 = [1.8, -0.8, 5e-4, 2e-4]", dict(f1_0=1.8, f2_0=-0.8, g0_0=5e-4, g1_0=2e-4)),
    ("lambda_rls = 0.99", dict(lambda_rls=0.99)),
    ("lambda_rls = 0.99, P_trace_max = 10", dict(lambda_rls=0.99, rls_guard=RLS_GUARD_TRACE, P_trace_max=10.0)),
)
_DECISION_STEP = (("settling_time", ".2f"), ("overshoot", ".1f"), ("disturbance_deviation", ".4f"),
                  ("recovery_time", ".2f"), ("e_end", ".4f"))


def decisions(stop_time: float = 10.0, law: AcacParameters | None = None, regime: str = "alternating") -> str:
    """Markdown table of the DECISIONS variants of ``law`` (default: the defaults) at its Ts,
    ACAC / FACAC per cell where they differ."""
    base = law if law is not None else AcacParameters()
    lines = [f"| variant (Ts = {base.Ts * 1e3:g} ms) | step: settling (s) | overshoot (%) | max abs e after 5 s | recovery (s) "
             "| e(10 s) | sine: RMS e 1–5 s | max abs e 1–5 s | RMS e 5–10 s | max abs e 5–10 s |",
             "|---|" + "---|" * (len(_DECISION_STEP) + len(_SINE_COLUMNS))]
    for label, change in DECISIONS:
        p = replace(base, **change)
        cells: list[list[str]] = [[] for _ in range(len(_DECISION_STEP) + len(_SINE_COLUMNS))]
        for controller in CONTROLLERS:
            s = run_case("step", controller, p, regime, stop_time)
            q = run_case("sine", controller, p, regime, stop_time)
            vals = [v if "diverged" not in m else "div"
                    for m, columns in ((s, _DECISION_STEP), (q, _SINE_COLUMNS)) for v in _cells(m, columns)]
            for c, v in zip(cells, vals):
                c.append(v)
        lines.append(f"| {label} | " + " | ".join(a if a == b else f"{a} / {b}" for a, b in cells) + " |")
    return "\n".join(lines)


def identify(periods, duration: float = 6.0, seed: int = 1, regime: str = "alternating") -> str:
    """Least-squares fit of the characteristic model to open-loop data of the pure plant.

    u: +-20 V held for 50 ms in random order, plus a weak position feedback (-10 V/rad) that
    keeps theta_m near 0 (the gears stay near their flanks).  Returns a markdown table.
    """
    import random

    setup = PlantSetup(PlantParameters(**REGIMES[regime]))
    lines = ["| Ts (ms) | f1 | f2 | f1 + f2 | g0 (rad/V) | g1 (rad/V) | g0 + g1 (rad/V) | RMS residual (rad) |",
             "|---|---|---|---|---|---|---|---|"]
    for Ts in periods:
        rng = random.Random(seed)
        integ = setup.integrator()
        hold = max(1, round(0.05 / Ts))
        ys, us, u = [], [], 0.0
        for k in range(round(duration / Ts)):
            if k % hold == 0:
                u = rng.choice((-20.0, 20.0)) - 10.0 * integ.x[THM]
            ys.append(integ.x[THM])
            us.append(u)
            integ.advance((k + 1) * Ts, u, 0.0)
        y, uu = np.array(ys), np.array(us)
        phi = np.column_stack([y[1:-1], y[:-2], uu[1:-1], uu[:-2]])
        th, *_ = np.linalg.lstsq(phi, y[2:], rcond=None)
        res = float(np.sqrt(np.mean((y[2:] - phi @ th) ** 2)))
        lines.append(f"| {Ts * 1e3:g} | {th[0]:.5f} | {th[1]:.5f} | {th[0] + th[1]:.6f} | {th[2]:.3e} | {th[3]:.3e} "
                     f"| {th[2] + th[3]:.3e} | {res:.1e} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="dmservo ts-study", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--periods", default="0.001,0.002,0.005,0.01,0.02",
                    help="comma-separated sample periods in s (default: %(default)s)")
    ap.add_argument("--stop-time", type=float, default=10.0, help="s (default: %(default)s)")
    ap.add_argument("--u-max", type=float, default=None, help="override the saturation u_max (V)")
    ap.add_argument("--no-reset", action="store_true", help="switch the paper's u_i reset rule off")
    ap.add_argument("--fixed-box", action="store_true",
                    help="keep the default g box and initial estimates (made for 10 ms) at every Ts "
                         "instead of scaling them by (Ts/10 ms)^2")
    ap.add_argument("--substeps", type=int, default=1, help="communication steps per sample (default: 1)")
    ap.add_argument("--coupling", choices=closed_loop.COUPLINGS, default="gauss-seidel", help="default: %(default)s")
    ap.add_argument("--decisions", action="store_true",
                    help="instead of the Ts table, run the variants behind README's decisions at the default Ts")
    ap.add_argument("--identify", action="store_true",
                    help="instead of the Ts table, fit the characteristic model to open-loop plant data at each Ts")
    ap.add_argument("--regime", choices=sorted(REGIMES), default="alternating",
                    help="plant parameter set (default: %(default)s)")
    ap.add_argument("--gs-literal", action="store_true",
                    help="feed (15) with its unsaturated u_gs(k-1), the paper read literally")
    guards = {v.replace(" ", "-"): k for k, v in RLS_GUARDS.items()}
    ap.add_argument("--rls-guard", choices=sorted(guards), default=None,
                    help="the estimator's covariance guard (default: the controller's, excitation); "
                         "constant-trace repeats the tables measured before the paper's RLS became the default")
    args = ap.parse_args(argv)
    periods = [float(s) for s in args.periods.split(",") if s]
    if args.identify:
        print(identify(periods, regime=args.regime))
        return 0
    law = AcacParameters(gs_literal=args.gs_literal)
    if args.rls_guard is not None:
        law = replace(law, rls_guard=guards[args.rls_guard])
    if args.decisions:
        t0 = time.perf_counter()
        print(decisions(args.stop_time, law, args.regime))
        print(f"\n{4 * len(DECISIONS)} runs in {time.perf_counter() - t0:.0f} s; a cell 'a / b' is ACAC / FACAC")
        return 0
    if args.u_max is not None:
        law = replace(law, u_max=args.u_max)
    if args.no_reset:
        law = replace(law, ui_reset=False)
    t0 = time.perf_counter()
    rows = list(study(periods, args.stop_time, law, not args.fixed_box, args.substeps, args.coupling, args.regime))
    print(format_table(rows))
    print(f"\n{len(rows)} runs in {time.perf_counter() - t0:.0f} s; law: u_max = {law.u_max} V, "
          f"ui_reset = {law.ui_reset}, box {'fixed' if args.fixed_box else 'scaled by (Ts/10 ms)^2'}, "
          f"{args.coupling} with {args.substeps} communication step(s) per sample, paper gains eta = {law.eta}, "
          f"k_i = {law.k_i_plus}, k_f = {law.k_f}; regime {args.regime}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
