"""The plant regime of Assumption 1: the gears leave their flanks in the paper's
scenarios by default, never in the preloaded regime; the bias follows from what goes through
the gears (fmus/plant/README.md, "The regime of Assumption 1").  In-process, no FMU."""
from __future__ import annotations

import math

import numpy as np
import pytest

from dmservo.studies import closed_loop
from dmservo.studies.metrics import contact_metrics
from fmus.plant.model import PRELOADED, PlantParameters
from ssp.catalogue import SCENARIOS, system

SHORT = 4.0  # s: the sine scenario before its disturbance, long enough for two separations per gear
H = 0.001  # s, the SSPs' communication step
SHARE_TOL = 0.003  # absolute, on the shares of samples (measured values below)


def _contact(name, **kw):
    r = closed_loop.run(name, stop_time=SHORT, base_step=H, **kw)
    return contact_metrics(r["time"], r["tau_1"], r["tau_2"], r["omega_1"], r["omega_2"])


def test_in_the_default_regime_each_gear_leaves_its_flank_in_the_sine_scenario():
    m = _contact("sine_facac")
    # measured: gear 1 out 1.1 %, gear 2 out 6.9 %, both 0.7 %, 2 and 3 contact changes over 4 s
    assert m["gear_1_out_share"] == pytest.approx(0.0110, abs=SHARE_TOL)
    assert m["gear_2_out_share"] == pytest.approx(0.0687, abs=SHARE_TOL)
    assert m["both_out_share"] == pytest.approx(0.0070, abs=SHARE_TOL)
    assert m["contact_changes_1"] >= 2 and m["contact_changes_2"] >= 2
    # the bias keeps the load held by one gear most of the time a gear is out
    assert m["both_out_share"] < 0.2 * (m["gear_1_out_share"] + m["gear_2_out_share"])
    assert m["flank_crossings_1"] == m["flank_crossings_2"] == 0


def test_in_the_preloaded_regime_no_gear_ever_leaves_its_flank():
    m = _contact("sine_facac_preloaded")
    assert m["gear_1_out_share"] == m["gear_2_out_share"] == 0.0
    assert m["contact_changes_1"] == m["contact_changes_2"] == 0


def test_friction_holds_the_motors_at_rest_in_the_step_scenario():
    m = _contact("step_acac")
    assert m["stick_share_1"] > 0.9 and m["stick_share_2"] > 0.9  # stuck once settled
    assert m["stick_events_1"] >= 2 and m["stick_events_2"] >= 2  # at rest, then again after moving


def test_alpha_changes_the_sine_result_in_the_default_regime_only():
    def rms(name, alpha_factor):  # the whole run: a gear first crosses the narrower gap after 5 s
        base = PlantParameters(**system(name).parameters["plant"])
        r = closed_loop.run(name, plant={"alpha": base.alpha * alpha_factor}, base_step=H)
        e = r["e"][r["time"] >= 1.0]
        return float(np.sqrt(np.mean(e * e)))

    assert abs(rms("sine_facac", 0.5) - rms("sine_facac", 1.0)) > 1e-4
    assert rms("sine_facac_preloaded", 0.5) == pytest.approx(rms("sine_facac_preloaded", 1.0), abs=1e-10)


def sine_load_torque_peaks(p: PlantParameters):
    """Largest torque the load side needs through the gears in the systems' sine scenario,
    J_m*theta_r'' + b_m*theta_r' (N.m), before and after its disturbance T_d (positive: forward)."""
    s = SCENARIOS["sine"]
    (a1, w1), (a2, w2) = ((s[f"sine_{j}_amplitude"], s[f"sine_{j}_omega"]) for j in (1, 2))
    T_d = s["disturbance"]
    t = np.linspace(0.0, 2.0 * math.pi / min(w1, w2), 400001)  # one period of the slower sine
    vel = a1 * w1 * np.cos(w1 * t) + a2 * w2 * np.cos(w2 * t)
    acc = -a1 * w1 ** 2 * np.sin(w1 * t) - a2 * w2 ** 2 * np.sin(w2 * t)
    T = p.J_m * acc + p.b_m * vel
    return float(T.max()), float(-T.min()), float(T.max() + T_d), float(-(T.min() + T_d))


def test_the_bias_lies_inside_the_regime_of_assumption_1():
    """The derivation of the README: with the command shared by both motors each gear carries
    +-w plus half the load torque, so gear 2 (gear 1) leaves its flank where the load needs more
    than 2w forward (backward).  The default 2w lies just below the undisturbed forward peak
    (gear 2 opens at each forward peak; gear 1, 0.3 N.m short of its peak, opens through the
    tracking transients, as the simulation above shows) and above the static friction (the bias,
    not friction, decides the flank at rest); the preloaded bias exceeds every peak."""
    p = PlantParameters()
    fwd, bwd, fwd_d, bwd_d = sine_load_torque_peaks(p)
    assert (fwd, bwd, fwd_d, bwd_d) == pytest.approx((10.29, 9.70, 18.29, 1.70), abs=0.01)  # README's numbers
    assert bwd < 2 * p.w < fwd and p.w > p.F_s
    pre = PlantParameters(**PRELOADED)
    assert 2 * pre.w > max(fwd, bwd, fwd_d, bwd_d)
    # the motor constants: 1 V ~ 1 N.m at stall in both regimes (the controller's command scale)
    assert p.k_d / p.R == pre.k_d / pre.R == 1.0 and p.C_e == p.k_d
    assert p.w / p.k_d <= 5.0  # A, standing bias current of each motor
