"""The sample-period study of the ACAC/FACAC loop with the pure plant model.

Run ``python -m dmservo_controller.ts_study`` (about a minute) to print the table that
``README.md`` records; ``--help`` for options.  The loop is closed in-process, Gauss-Seidel
and without extra delay, the way the FMU is meant to be coupled: at t_k the controller
reads theta_ref(t_k) and theta_m(t_k), computes u(k) and the plant integrates [t_k, t_k+Ts]
with u(k) and T_d held.

Scenarios of the paper (section 4): ``step``, a unit step of theta_ref at t = 0 with a 5 N.m
load torque from 5 s; ``sine``, theta_ref = sin(2 pi t) + sin(0.5 pi t) with 8 N.m from 5 s.
"""
from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass, replace

from dmservo_plant.integrator import IntegrationError, PlantIntegrator
from dmservo_plant.model import REGIMES, THM, PlantParameters, preloaded_state

from .law import AcacLaw, AcacParameters

#: the plant regime and the reading of (15) the study runs with (``--regime``, ``--gs-literal``):
#: the tables of README.md were made with ``--regime preloaded --gs-literal`` (before issue 16)
SETTINGS = {"regime": "alternating", "gs_literal": False}


def default_plant() -> PlantParameters:
    return PlantParameters(**REGIMES[SETTINGS["regime"]])


def default_law() -> AcacParameters:
    return AcacParameters(gs_literal=SETTINGS["gs_literal"])

#: |theta_m| beyond this (rad) counts as divergence and stops the run
DIVERGED_RAD = 100.0
STEP_BAND = 0.02  # 2 % of the unit step
SCENARIOS = ("step", "sine")


def reference(scenario: str, t: float) -> tuple[float, float]:
    """(theta_ref in rad, T_d in N.m) of a scenario at time t."""
    if scenario == "step":
        return 1.0, (5.0 if t >= 5.0 else 0.0)
    if scenario == "sine":
        return math.sin(2.0 * math.pi * t) + math.sin(0.5 * math.pi * t), (8.0 if t >= 5.0 else 0.0)
    raise ValueError(f"scenario = {scenario!r}: expected one of {SCENARIOS}")


#: the defaults of :class:`AcacParameters` (box, initial estimates) are for this period, s
TS_REF = 0.01
COUPLINGS = ("gauss-seidel", "jacobi")


def parameters_for(Ts: float, base: AcacParameters | None = None, scale_box: bool = True) -> AcacParameters:
    """``base`` (default: the defaults) at sample period Ts.

    With ``scale_box`` the g bounds and initial g estimates are scaled by (Ts/TS_REF)^2 (the
    plant's identified g0 + g1 is 4.0e-6, 1.6e-5, 1.1e-4, 4.5e-4, 1.8e-3 rad/V at 1, 2, 5, 10,
    20 ms: proportional to Ts^2 within 12 %) and the initial f1 = 1 + a, f2 = -a follow the
    discrete pole a = exp(-Ts/tau), a(Ts) = a(TS_REF)^(Ts/TS_REF); at TS_REF this is the
    defaults.  The gains (eta, k_i, k_f) are kept, as the paper gives them.
    """
    p = base if base is not None else default_law()
    p = replace(p, Ts=Ts)
    if not scale_box:
        return p
    s = (Ts / TS_REF) ** 2
    # f1 = 1 + a, f2 = -a with the discrete pole a = exp(-Ts/tau): a(Ts) = a(TS_REF)^(Ts/TS_REF)
    f1 = 1.0 + (p.f1_0 - 1.0) ** (Ts / TS_REF) if p.f1_0 > 1.0 else p.f1_0
    f2 = -((-p.f2_0) ** (Ts / TS_REF)) if p.f2_0 < 0.0 else p.f2_0
    return replace(p, g0_min=p.g0_min * s, g0_max=p.g0_max * s, g1_min=p.g1_min * s, g1_max=p.g1_max * s,
                   g0_0=p.g0_0 * s, g1_0=p.g1_0 * s, f1_0=min(max(f1, p.f1_min), p.f1_max),
                   f2_0=min(max(f2, p.f2_min), p.f2_max))


@dataclass
class Run:
    """Samples of one closed-loop run (lists indexed by sample k, t = k*Ts)."""

    Ts: float
    t: list[float]
    r: list[float]
    y: list[float]
    u: list[float]
    theta: list[list[float]]
    diverged: bool
    law: AcacLaw


def closed_loop(Ts: float, feedforward: bool, scenario: str, stop_time: float = 10.0,
                law: AcacParameters | None = None, plant: PlantParameters | None = None,
                substeps: int = 1, coupling: str = "gauss-seidel",
                rtol: float = 1e-8, atol: float = 1e-10) -> Run:
    """Run the law (parameters ``law``, default :func:`parameters_for(Ts)`) and the pure plant
    from the preloaded rest state at theta_m = 0.

    ``substeps`` communication steps of Ts/substeps per sample.  ``coupling="gauss-seidel"``:
    the controller is stepped first, the plant integrates each step with the controller's new
    output (no delay beyond the zero-order hold).  ``"jacobi"``: the plant integrates each step
    with the controller's output of the previous communication point (what fmpy's
    simulate_ssp, libcosim and Ecos do), one communication step of extra delay.
    """
    if coupling not in COUPLINGS:
        raise ValueError(f"coupling = {coupling!r}: expected one of {COUPLINGS}")
    if substeps < 1:
        raise ValueError(f"substeps = {substeps!r}: expected an integer >= 1")
    lp = replace(law if law is not None else parameters_for(Ts), Ts=Ts, feedforward=feedforward)
    pp = plant if plant is not None else default_plant()
    integ = PlantIntegrator(pp, preloaded_state(0.0, pp), 0.0, rtol=rtol, atol=atol)
    ctrl = AcacLaw(lp)
    n = round(stop_time / Ts)
    run = Run(Ts, [], [], [], [], [], False, ctrl)
    u_out = 0.0  # the controller's output, as an FMU holds it (0 before the first step)
    for j in range(n * substeps + 1):
        k, i = divmod(j, substeps)
        t = (k + i / substeps) * Ts
        r, T_d = reference(scenario, t)
        y = integ.x[THM]
        u_prev = u_out
        if i == 0:
            u_out = ctrl.sample(r, y)
            run.t.append(t)
            run.r.append(r)
            run.y.append(y)
            run.u.append(u_out)
            run.theta.append(ctrl.theta)
        if not math.isfinite(y) or abs(y) > DIVERGED_RAD:
            run.diverged = True
            break
        if k == n:
            break
        try:
            integ.advance((k + (i + 1) / substeps) * Ts, u_out if coupling == "gauss-seidel" else u_prev, T_d)
        except IntegrationError:
            run.diverged = True
            break
    return run


def _window(run: Run, t0: float, t1: float) -> list[float]:
    return [y - r for t, r, y in zip(run.t, run.r, run.y) if t0 <= t < t1]


def step_metrics(run: Run) -> dict[str, float]:
    """Settling time to 2 % (s), overshoot (%), error at 5 s and at 10 s, peak error after the
    disturbance (rad), peak |u| (V)."""
    if run.diverged:
        return {"diverged": 1.0}
    before = [(t, y - r) for t, r, y in zip(run.t, run.r, run.y) if t < 5.0]
    outside = [t for t, e in before if abs(e) > STEP_BAND]
    settle = (outside[-1] + run.Ts) if outside else 0.0
    overshoot = max(0.0, max(y for t, y in zip(run.t, run.y) if t < 5.0) - 1.0) * 100.0
    after = _window(run, 5.0, 10.0 + run.Ts)
    return {
        "settle_s": settle if settle < 5.0 else math.inf,
        "overshoot_pct": overshoot,
        "e_5s": before[-1][1],
        "e_peak_dist": max(after, key=abs),
        "e_end": after[-1],
        "u_peak": max(abs(u) for u in run.u),
        "sat_pct": _saturated_pct(run),
    }


def sine_metrics(run: Run) -> dict[str, float]:
    """RMS error over [1, 10) s, peak |e| over [1, 5) and [5, 10] s (rad), peak |u| (V)."""
    if run.diverged:
        return {"diverged": 1.0}
    errs = _window(run, 1.0, 10.0 + run.Ts)
    return {
        "rms_1_10": math.sqrt(sum(e * e for e in errs) / len(errs)),
        "peak_1_5": max(abs(e) for e in _window(run, 1.0, 5.0)),
        "peak_5_10": max(abs(e) for e in _window(run, 5.0, 10.0 + run.Ts)),
        "u_peak": max(abs(u) for u in run.u),
        "sat_pct": _saturated_pct(run),
    }


def _saturated_pct(run: Run) -> float:
    """Share of the samples after 1 s with |u| at the saturation, %."""
    u_max = run.law.p.u_max
    us = [u for t, u in zip(run.t, run.u) if t >= 1.0]
    return 100.0 * sum(1 for u in us if abs(u) >= u_max) / max(1, len(us))


def study(periods, stop_time: float = 10.0, law: AcacParameters | None = None, scale_box: bool = True,
          substeps: int = 1, coupling: str = "gauss-seidel"):
    """Yield (Ts, mode, scenario, metrics, seconds) for every combination."""
    for Ts in periods:
        p = parameters_for(Ts, law, scale_box)
        for ff in (False, True):
            for scenario in SCENARIOS:
                t0 = time.perf_counter()
                run = closed_loop(Ts, ff, scenario, stop_time, p, substeps=substeps, coupling=coupling)
                m = step_metrics(run) if scenario == "step" else sine_metrics(run)
                yield Ts, ("FACAC" if ff else "ACAC"), scenario, m, time.perf_counter() - t0


def _fmt(v: float, spec: str) -> str:
    return "inf" if v == math.inf else format(v, spec)


def format_table(rows) -> str:
    """Markdown table: one line per (Ts, mode) with the step and the sine metrics."""
    lines = [
        "| Ts (ms) | law | step: settle 2 % (s) | overshoot (%) | e(5 s) (rad) | peak e after 5 s (rad) "
        "| e(10 s) (rad) | sine: RMS e 1-10 s (rad) | peak e 1-5 s | peak e 5-10 s | peak abs u step/sine (V) "
        "| saturated after 1 s step/sine (%) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    table: dict[tuple[float, str], dict[str, dict[str, float]]] = {}
    for Ts, mode, scenario, m, _ in rows:
        table.setdefault((Ts, mode), {})[scenario] = m
    for (Ts, mode), res in table.items():
        s, q = res["step"], res["sine"]
        step_cols = (["diverged"] + [""] * 4 if "diverged" in s else
                     [_fmt(s["settle_s"], ".2f"), _fmt(s["overshoot_pct"], ".1f"), _fmt(s["e_5s"], ".4f"),
                      _fmt(s["e_peak_dist"], ".4f"), _fmt(s["e_end"], ".4f")])
        sine_cols = (["diverged", "", ""] if "diverged" in q else
                     [_fmt(q["rms_1_10"], ".4f"), _fmt(q["peak_1_5"], ".4f"), _fmt(q["peak_5_10"], ".4f")])
        peaks = "/".join("-" if "diverged" in m else _fmt(m["u_peak"], ".0f") for m in (s, q))
        sats = "/".join("-" if "diverged" in m else _fmt(m["sat_pct"], ".0f") for m in (s, q))
        lines.append(f"| {Ts * 1e3:g} | {mode} | " + " | ".join(step_cols + sine_cols) + f" | {peaks} | {sats} |")
    return "\n".join(lines)


#: the variants behind the decisions of README.md, at Ts = 10 ms (label, parameter overrides)
DECISIONS: tuple[tuple[str, dict], ...] = (
    ("defaults", {}),
    ("no reset rule", dict(ui_reset=False)),
    ("u_max = 350 V", dict(u_max=350.0)),
    ("no saturation", dict(u_max=1e6)),
    ("g0_max = 3e-3", dict(g0_max=3e-3)),
    ("loose g box, no pole bound", dict(g0_min=1e-5, g0_max=1e-2, g1_max=1e-2, gs_pole_max=1e9)),
    ("loose g box, pole bound", dict(g0_min=1e-5, g0_max=1e-2, g1_max=1e-2)),
    ("P_trace_max = 1e4, loose g box, no pole bound",
     dict(P_trace_max=1e4, g0_min=1e-5, g0_max=1e-2, g1_max=1e-2, gs_pole_max=1e9)),
    ("P_trace_max = 1e4, loose g box, pole bound", dict(P_trace_max=1e4, g0_min=1e-5, g0_max=1e-2, g1_max=1e-2)),
    ("P_trace_max = 1e4, g0_max = 3e-3", dict(P_trace_max=1e4, g0_max=3e-3)),
    ("P_trace_max = 3", dict(P_trace_max=3.0)),
    ("P_trace_max = 1e4", dict(P_trace_max=1e4)),
    ("P_trace_max = 1e8", dict(P_trace_max=1e8)),
    ("P0_f = 1e-2, P0_g = 1e-8", dict(P0_f=1e-2, P0_g=1e-8)),
    ("P0_f = 1e2, P0_g = 1e-4", dict(P0_f=1e2, P0_g=1e-4)),
    ("theta0 = [1.8, -0.8, 5e-4, 2e-4]", dict(f1_0=1.8, f2_0=-0.8, g0_0=5e-4, g1_0=2e-4)),
    ("lambda_rls = 0.99", dict(lambda_rls=0.99)),
)


def decisions(stop_time: float = 10.0) -> str:
    """Markdown table of the DECISIONS variants at the default Ts (ACAC / FACAC per cell)."""
    lines = ["| variant (Ts = 10 ms) | step: settle (s) | overshoot (%) | peak e after 5 s | e(10 s) "
             "| sine: RMS e 1-10 s | peak e 1-5 s | peak e 5-10 s |", "|---|---|---|---|---|---|---|---|"]
    for label, change in DECISIONS:
        p = replace(default_law(), **change)
        cells: list[list[str]] = [[] for _ in range(7)]
        for ff in (False, True):
            s = step_metrics(closed_loop(p.Ts, ff, "step", stop_time, p))
            q = sine_metrics(closed_loop(p.Ts, ff, "sine", stop_time, p))
            vals = (["div"] * 4 if "diverged" in s else
                    [_fmt(s["settle_s"], ".2f"), _fmt(s["overshoot_pct"], ".1f"), _fmt(s["e_peak_dist"], ".4f"),
                     _fmt(s["e_end"], ".4f")])
            vals += (["div"] * 3 if "diverged" in q else
                     [_fmt(q["rms_1_10"], ".4f"), _fmt(q["peak_1_5"], ".4f"), _fmt(q["peak_5_10"], ".4f")])
            for c, v in zip(cells, vals):
                c.append(v)
        lines.append(f"| {label} | " + " | ".join(a if a == b else f"{a} / {b}" for a, b in cells) + " |")
    return "\n".join(lines)


def identify(periods, duration: float = 6.0, seed: int = 1) -> str:
    """Least-squares fit of the characteristic model to open-loop data of the pure plant.

    u: +-20 V held for 50 ms in random order, plus a weak position feedback (-10 V/rad) that
    keeps theta_m near 0 (the gears stay preloaded).  Returns a markdown table.
    """
    import random

    import numpy as np

    pp = default_plant()
    lines = ["| Ts (ms) | f1 | f2 | f1 + f2 | g0 (rad/V) | g1 (rad/V) | g0 + g1 (rad/V) | RMS residual (rad) |",
             "|---|---|---|---|---|---|---|---|"]
    for Ts in periods:
        rng = random.Random(seed)
        integ = PlantIntegrator(pp, preloaded_state(0.0, pp), 0.0, rtol=1e-8, atol=1e-10)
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
    ap = argparse.ArgumentParser(prog="python -m dmservo_controller.ts_study", description=__doc__,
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
    ap.add_argument("--coupling", choices=COUPLINGS, default="gauss-seidel", help="default: %(default)s")
    ap.add_argument("--decisions", action="store_true",
                    help="instead of the Ts table, run the variants behind README's decisions at the default Ts")
    ap.add_argument("--identify", action="store_true",
                    help="instead of the Ts table, fit the characteristic model to open-loop plant data at each Ts")
    ap.add_argument("--regime", choices=sorted(REGIMES), default=SETTINGS["regime"],
                    help="plant parameter set (default: %(default)s; README's tables: preloaded)")
    ap.add_argument("--gs-literal", action="store_true",
                    help="feed (15) with its unsaturated u_gs(k-1), the paper read literally (README's tables)")
    args = ap.parse_args(argv)
    SETTINGS.update(regime=args.regime, gs_literal=args.gs_literal)
    periods = [float(s) for s in args.periods.split(",") if s]
    if args.identify:
        print(identify(periods))
        return 0
    if args.decisions:
        t0 = time.perf_counter()
        print(decisions(args.stop_time))
        print(f"\n{4 * len(DECISIONS)} runs in {time.perf_counter() - t0:.0f} s; a cell 'a / b' is ACAC / FACAC")
        return 0
    law = default_law()
    if args.u_max is not None:
        law = replace(law, u_max=args.u_max)
    if args.no_reset:
        law = replace(law, ui_reset=False)
    rows = []
    t0 = time.perf_counter()
    for row in study(periods, args.stop_time, law, not args.fixed_box, args.substeps, args.coupling):
        rows.append(row)
    print(format_table(rows))
    print(f"\n{len(rows)} runs in {time.perf_counter() - t0:.0f} s; law: u_max = {law.u_max} V, "
          f"ui_reset = {law.ui_reset}, box {'fixed' if args.fixed_box else 'scaled by (Ts/10 ms)^2'}, "
          f"{args.coupling} with {args.substeps} communication step(s) per sample, paper gains eta = {law.eta}, k_i = {law.k_i_plus}, k_f = {law.k_f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
