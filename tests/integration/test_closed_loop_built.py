"""The one in-process loop (dmservo.studies.closed_loop): the catalogue's systems with overrides by FMU
variable name, the two couplings, the divergence stop, and the FMUs' own reading of the values.

On the built FMUs; the tests that build nothing are in ``tests/unit/test_closed_loop.py``.
"""
from __future__ import annotations

import numpy as np
import pytest

from dmservo.studies import closed_loop

#: the project's master and the loop run the same code on the same grid in the same order
SAME_CODE = 1e-9


@pytest.mark.integration
@pytest.mark.parametrize("coupling, algorithm", [("gauss-seidel", "gauss-seidel"), ("jacobi", "jacobi")])
def test_the_loop_equals_the_co_simulation_of_the_built_ssp(built_fmus, coupling, algorithm):
    from orchestrator import simulate

    ssp = next(iter(built_fmus.values())).parent.parent / "ssp" / "sine_facac.ssp"
    T = 6.0  # through the disturbance at 5 s
    d = simulate(ssp, stop_time=T, algorithm=algorithm, record=["plant.theta_m", "controller.u"]).data
    r = closed_loop.run("sine_facac", stop_time=T, coupling=coupling)
    assert np.abs(d["time"] - r["time"]).max() < 1e-9
    err = np.abs(d["plant.theta_m"] - r["theta_m"]).max()
    print(f"{coupling}: max |theta_m(co-simulation) - theta_m(loop)| = {err:.1e} rad")
    # the master records an output after the step that ends at t_n: the command held on
    # [t_(n-1), t_n); the loop records the command held on [t_n, t_(n+1))
    assert err < SAME_CODE and np.abs(d["controller.u"][1:] - r["u"][:-1]).max() < 1e-6
