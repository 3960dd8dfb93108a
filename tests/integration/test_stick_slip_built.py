"""Stick/slip switching of the plant's motors (Karnopp) where the torque is within a hair of F_s.

On the built FMUs; the tests that build nothing are in ``tests/unit/test_stick_slip.py``.
"""
from __future__ import annotations

import numpy as np
import pytest
from test_stick_slip import ACCURACY_VS_REFERENCE, S1  # noqa: F401 (fixtures)

from fmus.plant import reference
from fmus.plant.model import PlantParameters

# ------------------------------------------------------------------------------------------
# The closed loops that chattered, through the FMUs, against the reference simulator
# ------------------------------------------------------------------------------------------
#: the two runs of sine_facac that stopped with "more than 10000 mode switches" before the fix
CHATTERED = {
    "w=4.5": {"parameters": {"plant.w": 4.5}},  # at 7.71 s
    "jacobi, 10 ms": {"parameters": {}, "algorithm": "jacobi", "step_size": 0.01},  # at 7.24 s
}


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.parametrize("case", list(CHATTERED))
def test_the_closed_loops_that_chattered_complete_and_agree_with_the_reference(built_fmus, case):
    from fmus.plant.model import preloaded_state
    from orchestrator import simulate

    kw = dict(CHATTERED[case])
    parameters = kw.pop("parameters")
    ssp = next(iter(built_fmus.values())).parent.parent / "ssp" / "sine_facac.ssp"
    d = simulate(ssp, parameters=parameters, record=["plant.u", "plant.T_d", "plant.theta_m"], **kw).data
    t = d["time"]
    assert t[-1] == pytest.approx(10.0)
    # The plant's inputs as it held them over each step (an input read after the step it was set
    # for), replayed open loop into the independent reference simulator from the same start
    p = PlantParameters(w=parameters.get("plant.w", PlantParameters().w))
    u, T_d = d["plant.u"][1:], d["plant.T_d"][1:]
    X_ref, events = reference.simulate(p, preloaded_state(0.0, p), t, u, T_d, return_events=True)
    err = np.abs(d["plant.theta_m"] - X_ref[:, 4]).max()
    print(f"{case}: max |theta_m - reference| = {err:.2e} rad, {len(events)} events")
    assert err < ACCURACY_VS_REFERENCE
    assert any(w == S1 and m[S1] != 0 for _, w, m in events)  # motor 1 did start sliding on the way


@pytest.mark.slow
@pytest.mark.integration  # no FMU, but 61 closed-loop runs (about 12 s): the slow tier, not the fast one
def test_sine_facac_runs_through_a_range_of_bias_torques():
    """w from 3 to 6 N.m in steps of 0.05 (before the fix w = 4.5 stopped at 7.71 s): each run
    of the in-process closed loop (the FMUs' kernel, without FMI) reaches 10 s."""
    from dmservo.studies.closed_loop import run

    for w in np.round(np.arange(3.0, 6.0 + 1e-9, 0.05), 2):
        r = run("sine_facac", plant={"w": float(w)})  # raises IntegrationError if it chatters
        assert r["time"][-1] == pytest.approx(10.0) and np.all(np.isfinite(r["theta_m"])), w
