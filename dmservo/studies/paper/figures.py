"""The figures of ``dmservo paper``: the paper's Figures 4-8 and the studies' plots (PNG and SVG)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from dmservo.studies import margins
from dmservo.studies.paper.claims import STEP_VARIANTS
from dmservo.studies.paper.run import FMU_LAYER_TOLERANCE, system_name
from ssp import catalogue
from ssp.catalogue import REGIME_LABELS, REGIMES


def _mark(ax, t_d, label=True):
    """The disturbance's instant, a dotted line."""
    ax.axvline(t_d, color="0.4", ls=":", lw=1)
    if label:
        ymin, ymax = ax.get_ylim()
        ax.text(t_d, ymax, " disturbance", va="top", ha="left", fontsize=7, color="0.3")


def _zoom(ax, t, ys, lo, hi, title):
    """A panel of the series ``ys`` ((values, plot keywords), ...) over [lo, hi]."""
    w = (t >= lo) & (t <= hi)
    for y, kw in ys:
        ax.plot(t[w], y[w], **kw)
    ax.set_xlim(lo, hi)
    ax.set_title(title, fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(alpha=0.3)


def _shade_free(ax, run, lo, hi):
    """Grey where both gears are out of contact (the load free in the gap)."""
    t = run["time"]
    free = (run["tau_1"] == 0.0) & (run["tau_2"] == 0.0) & (t >= lo) & (t <= hi)
    if free.any():
        ax.fill_between(t, 0, 1, where=free, transform=ax.get_xaxis_transform(), color="0.85", lw=0,
                        label="both gears out")


def _tag(regime: str) -> str:
    return f" — {REGIME_LABELS[regime]} regime"


def step_figure(plt, runs, regime: str):
    """Fig. 4: the unit step, ACAC against FACAC, with the rise and the disturbance."""
    t_d = catalogue.STEP["disturbance_time"]
    tag = _tag(regime)
    na, nf = system_name("step_acac", regime), system_name("step_facac", regime)
    sa, sf = runs[na], runs[nf]
    identical = bool(np.array_equal(sa["u"], sf["u"]))
    fig = plt.figure(figsize=(8, 6.2), layout="constrained")
    gs = fig.add_gridspec(2, 2, height_ratios=(1.2, 1))
    ax = fig.add_subplot(gs[0, :])
    t = sa["time"]
    ax.plot(t, sa["theta_ref"], "k--", lw=1, label="reference θr")
    ax.plot(t, sa["theta_m"], lw=1.6, label=f"{na} (ACAC)")
    ax.plot(t, sf["theta_m"], lw=1, ls=(0, (4, 3)), label=f"{nf} (FACAC)")
    ax.set(xlabel="time t (s)", ylabel="load angle θm (rad)",
           title=f"Fig. 4: unit-step response, 5 N·m load disturbance at 5 s{tag}")
    _mark(ax, t_d)
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    if identical:
        ax.text(0.5, 0.35, "ACAC and FACAC commands are bit-identical:\nthe two curves are one",
                transform=ax.transAxes, ha="center", fontsize=8, color="0.25",
                bbox=dict(fc="white", ec="0.7", alpha=0.9))
    series = [(sa["theta_ref"], dict(color="k", ls="--", lw=1)), (sa["theta_m"], dict(lw=1.6, color="C0")),
              (sf["theta_m"], dict(lw=1, ls=(0, (4, 3)), color="C1"))]
    _zoom(fig.add_subplot(gs[1, 0]), t, series, 0.0, 0.4, "the rise, 0-0.4 s")
    ax2 = fig.add_subplot(gs[1, 1])
    _zoom(ax2, t, series[1:], t_d - 0.05, t_d + 1.0, "the second after the disturbance")
    _mark(ax2, t_d, label=False)
    return fig


def sine_response_figure(plt, runs, regime: str, variant: str):
    """Fig. 5 (ACAC) or Fig. 7 (FACAC): the sine's tracking, with the start-up and the disturbance."""
    t_d = catalogue.STEP["disturbance_time"]
    tag = _tag(regime)
    sine = system_name(f"sine_{variant}", regime)
    run = runs[sine]
    label = variant.upper()
    t = run["time"]
    fig = plt.figure(figsize=(8, 5.6), layout="constrained")
    gs = fig.add_gridspec(2, 2, height_ratios=(1.2, 1))
    ax = fig.add_subplot(gs[0, :])
    ax.plot(t, run["theta_ref"], "k--", lw=1, label="reference θr = sin 2πt + sin 0.5πt")
    ax.plot(t, run["theta_m"], label=f"θm, {sine} ({label})")
    ax.set(xlabel="time t (s)", ylabel="angle (rad)",
           title=f"{'Fig. 5' if variant == 'acac' else 'Fig. 7'}: tracking ({label}), 8 N·m at 5 s{tag}")
    _mark(ax, t_d)
    ax.legend(loc="lower left", fontsize=8)
    ax.grid(alpha=0.3)
    series = [(run["theta_ref"], dict(color="k", ls="--", lw=1)), (run["theta_m"], dict(color="C0"))]
    _zoom(fig.add_subplot(gs[1, 0]), t, series, 0.0, 1.0, "the start-up, 0-1 s")
    ax2 = fig.add_subplot(gs[1, 1])
    _zoom(ax2, t, series, t_d - 0.05, t_d + 1.0, "the second after the disturbance")
    _mark(ax2, t_d, label=False)
    return fig


def sine_error_figure(plt, runs, regime: str, variant: str, largest: dict):
    """Fig. 6 (ACAC) or Fig. 8 (FACAC): the tracking error, its start-up, the disturbance and its largest."""
    t_d = catalogue.STEP["disturbance_time"]
    tag = _tag(regime)
    sine = system_name(f"sine_{variant}", regime)
    run = runs[sine]
    label = variant.upper()
    t = run["time"]
    le = largest[sine]
    fig = plt.figure(figsize=(8, 5.6), layout="constrained")
    gs = fig.add_gridspec(2, 3, height_ratios=(1.2, 1))
    ax = fig.add_subplot(gs[0, :])
    ax.plot(t, run["e"], color="C3", lw=0.8, label=f"e, {sine}")
    ax.plot([le["time"]], [le["e"]], "kv", ms=6, label=f"largest after 1 s: {abs(le['e']):.3g} rad")
    ax.set(xlabel="time t (s)", ylabel="tracking error e = θm − θr (rad)",
           title=f"{'Fig. 6' if variant == 'acac' else 'Fig. 8'}: tracking error ({label}){tag}")
    _mark(ax, t_d)
    ax.legend(loc="upper left", fontsize=7)
    ax.grid(alpha=0.3)
    series = [(run["e"], dict(color="C3", lw=1))]
    _zoom(fig.add_subplot(gs[1, 0]), t, series, 0.0, 1.0, "the start-up, 0-1 s")
    ax2 = fig.add_subplot(gs[1, 1])
    _zoom(ax2, t, series, t_d - 0.05, t_d + 1.0, "the second after the disturbance")
    _mark(ax2, t_d, label=False)
    ax3 = fig.add_subplot(gs[1, 2])
    lo, hi = le["time"] - 0.15, le["time"] + 0.15
    _zoom(ax3, t, series, lo, hi, "the largest error (grey: both gears out)")
    _shade_free(ax3, run, lo, hi)
    return fig


def step_variants_figure(plt, pairs: dict):
    """The step variants where the feedforward acts: ACAC against FACAC, angle and command."""
    fig, axes = plt.subplots(2, len(STEP_VARIANTS), figsize=(9.5, 5.2), layout="constrained", squeeze=False)
    for j, label in enumerate(STEP_VARIANTS):
        a, f, *_ = pairs[REGIMES[0], "literal"][label]
        t = np.asarray(a["time"])
        w = t <= 0.6
        ax = axes[0, j]
        ax.plot(t[w], np.asarray(a["theta_ref"])[w], "k--", lw=1, label="θr")
        ax.plot(t[w], np.asarray(a["theta_m"])[w], lw=1.6, label="ACAC")
        ax.plot(t[w], np.asarray(f["theta_m"])[w], lw=1, ls=(0, (4, 3)), label="FACAC")
        ax.set_title(label, fontsize=8)
        ax.set_ylabel("θm (rad)", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        ax = axes[1, j]
        ax.plot(t[w], np.asarray(a["u"])[w], lw=1.4, label="ACAC")
        ax.plot(t[w], np.asarray(f["u"])[w], lw=1, ls=(0, (4, 3)), label="FACAC")
        ax.set(xlabel="time t (s)")
        ax.set_ylabel("command u (V)", fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle("Step variants where the feedforward acts (Assumption 1 regime, (16) literally)", fontsize=9)
    return fig


def limit_cycles_figure(plt, robust: dict):
    """The two known limit cycles of the step, and the nominal step that settles."""
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True, layout="constrained")
    rb = robust[REGIMES[0], "literal"]
    for case, color in (("bias w x 0.5", "C3"), ("J_m x 1.5", "C4"), ("nominal", "C0")):
        run = rb[case]["runs"]["acac"]
        t = run["time"]
        w = (t >= 1.5) & (t <= 3.0)
        per = rb[case]["acac_step_cycle_period"]
        lab = f"{case}: " + (f"limit cycle, period {per:.3f} s" if rb[case]["acac_step_cycles"] else "settles")
        axes[0].plot(t[w], run["e"][w], color=color, lw=1, label=lab)
        axes[1].plot(t[w], run["u"][w], color=color, lw=0.8)
    axes[0].set(ylabel="e (rad)", title="step_acac: two variants that limit-cycle and the nominal (Assumption 1)")
    axes[0].legend(fontsize=7, loc="upper right")
    axes[1].set(xlabel="time t (s)", ylabel="command u (V)")
    for ax in axes:
        ax.grid(alpha=0.3)
    return fig


def margin_figure(plt, margin: dict):
    """Where the loops limit-cycle over (w, J_m) at three u_max, ACAC and FACAC."""
    g = margin["grid"]
    n_u = len(g["u_max"])
    fig, axes = plt.subplots(n_u, 2, figsize=(8.5, 3.1 * n_u), layout="constrained", squeeze=False)
    defaults = margins.FREE_CHOICES["defaults"]
    alt = margins.FREE_CHOICES["alternative"]
    w0, j0, u0 = (defaults.nominal(k) for k in ("w", "J_m", "u_max"))
    colours = {(): "#d8ecd8", ("step",): "#f4b6b6", ("sine",): "#f6d49a", ("step", "sine"): "#d46a6a"}
    from matplotlib.patches import Patch

    for i, fu in enumerate(g["u_max"]):
        for j, controller in enumerate(catalogue.CONTROLLERS):
            ax = axes[i, j]
            cells = g["cells"][f"{fu:g}/{controller}"]
            for yi, fj in enumerate(g["J_m"]):
                for xi, fw in enumerate(g["w"]):
                    ax.add_patch(plt.Rectangle((xi - 0.5, yi - 0.5), 1, 1, color=colours[tuple(cells[yi][xi])], lw=0))
            ax.set_xticks(range(len(g["w"])), [f"{w0 * f:g}" for f in g["w"]], fontsize=7)
            ax.set_yticks(range(len(g["J_m"])), [f"{j0 * f:.3g}" for f in g["J_m"]], fontsize=7)
            ax.set_xlim(-0.5, len(g["w"]) - 0.5)
            ax.set_ylim(-0.5, len(g["J_m"]) - 0.5)
            ax.set_xlabel("bias w (N·m)", fontsize=8)
            ax.set_ylabel("load inertia J_m (kg·m²)", fontsize=8)
            ax.set_title(f"{controller.upper()}, u_max = {u0 * fu:g} V", fontsize=9)
            if fu == 1.0:
                ax.plot(g["w"].index(1.0), g["J_m"].index(1.0), "k*", ms=12, label="nominal (defaults)")
                ax.legend(fontsize=7, loc="upper right")
            if abs(u0 * fu - alt.nominal("u_max")) < 1e-9:
                ax.plot(g["w"].index(1.0), g["J_m"].index(1.0), "b*", ms=12, label=alt.label)
                ax.legend(fontsize=7, loc="upper right")
    fig.legend(handles=[Patch(color=c, label={(): "no limit cycle", ("step",): "the step cycles",
                                              ("sine",): "the sine cycles", ("step", "sine"): "both cycle"}[k])
                        for k, c in colours.items()], loc="outside lower center", ncol=4, fontsize=8)
    fig.suptitle("Where the loops limit-cycle (Assumption 1 regime, in-process on the 10 ms grid)", fontsize=10)
    return fig


def contact_figure(plt, runs):
    """The gear torques of sine_facac: where the backlash opens (tau_i = 0), in the two regimes."""
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for ax, regime in zip(axes, REGIMES):
        run = runs[system_name("sine_facac", regime)]
        ax.plot(run["time"], run["tau_1"], lw=0.8, label="τ1 (gear 1, biased forward)")
        ax.plot(run["time"], run["tau_2"], lw=0.8, label="τ2 (gear 2, biased backward)")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set(ylabel="contact torque (N·m)", title=f"sine_facac, {REGIME_LABELS[regime]} regime")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    axes[-1].set(xlabel="time t (s)")
    return fig


def fmu_layer_figure(plt, runs):
    """|theta_m| of the co-simulation against the in-process loop, per system."""
    fig, ax = plt.subplots(figsize=(7, 3.2))
    for name, run in runs.items():
        if "theta_m_in_process" in run:
            diff = np.abs(run["theta_m"] - run["theta_m_in_process"])
            ax.semilogy(run["time"], np.maximum(diff, 1e-18), label=name, lw=1)
    ax.axhline(FMU_LAYER_TOLERANCE, color="k", ls="--", lw=1, label="1e-9 rad")
    ax.set(xlabel="time t (s)", ylabel="|θm FMU − θm in-process| (rad)",
           title="The FMU layer adds nothing: co-simulation vs pure modules (1e-18 = identical)")
    ax.legend(fontsize=7, ncol=3)
    ax.grid(alpha=0.3)
    return fig


def figures(runs, out_dir: Path, extra: dict) -> list[str]:
    """Every figure into ``out_dir`` as PNG and SVG; returns their names in the order written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []

    def save(fig, stem):
        for ext in ("png", "svg"):
            fig.savefig(out_dir / f"{stem}.{ext}", dpi=120, bbox_inches="tight")
        plt.close(fig)
        written.append(stem)

    for regime in REGIMES:
        sfx = "" if regime == "alternating" else f"_{regime}"
        save(step_figure(plt, runs, regime), f"fig4{sfx}")
        for variant, (f_resp, f_err) in (("acac", ("fig5", "fig6")), ("facac", ("fig7", "fig8"))):
            save(sine_response_figure(plt, runs, regime, variant), f"{f_resp}{sfx}")
            save(sine_error_figure(plt, runs, regime, variant, extra["largest"]), f"{f_err}{sfx}")
    save(step_variants_figure(plt, extra["pairs"]), "fig_step_variants")
    save(limit_cycles_figure(plt, extra["robust"]), "fig_limit_cycles")
    save(margin_figure(plt, extra["margins"]), "fig_margin")
    save(contact_figure(plt, runs), "fig_contact")
    save(fmu_layer_figure(plt, runs), "fig_fmu_vs_inprocess")
    return written
