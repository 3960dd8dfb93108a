"""The master's compiled loop (orchestrator/steploop.c) against the Python loop, its reference.

On the built FMUs; the tests that build nothing are in ``tests/unit/test_compiled_loop.py``.
"""
from __future__ import annotations

import numpy as np
import pytest
from test_compiled_loop import ALGORITHMS  # noqa: F401 (fixtures)

from orchestrator import compiled

pytestmark = pytest.mark.skipif(compiled.load() is None, reason="no C compiler: the master steps in Python")


# -- the project's systems and the foreign-style C FMUs (built: the integration tier) ------------------
@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_the_projects_systems_are_stepped_alike_by_both_loops(built_fmus, algorithm):
    from orchestrator import simulate
    from ssp.catalogue import SYSTEMS

    # the FMI 2.0 systems (their FMI 3.0 and mixed editions: tests/unit/test_fmi3.py, both loops)
    ssps = [next(iter(built_fmus.values())).parent.parent / "ssp" / f"{name}.ssp" for name in SYSTEMS]
    assert len(ssps) == 8
    for ssp in ssps:
        for decimation in (None, {"controller": 10}):  # the controller at its sample period
            a = simulate(ssp, stop_time=0.5, algorithm=algorithm, decimation=decimation, loop="compiled")
            b = simulate(ssp, stop_time=0.5, algorithm=algorithm, decimation=decimation, loop="python")
            assert (a.loop, b.loop) == ("compiled", "python")
            assert np.array_equal(a.data, b.data), (ssp.name, decimation)


@pytest.fixture(scope="module")
def foreign(tmp_path_factory):
    from c_fmus import MODELS, build_c_fmu

    out = tmp_path_factory.mktemp("foreign-loop")
    return {m: build_c_fmu(m, out) for m in MODELS}


NUMERIC = ("real_continuous_out", "real_discrete_out", "integer_out", "boolean_out", "enumeration_out")


@pytest.mark.parametrize("model, parameters, record", [
    ("Counter", [], None), ("VanDerPolOscillator", ["x0=1.5"], None), ("LinearTwoInertiaPlant", ["u=10"], None),
    ("PidController", ["theta_ref=1"], None),
    ("DirectFeedthrough", ["real_continuous_in=2.5", "integer_in=3", "boolean_in=true"], NUMERIC)])
def test_the_foreign_style_fmus_alone_are_stepped_alike_by_both_loops(foreign, model, parameters, record):
    from orchestrator import simulate_fmu

    a, b = (simulate_fmu(foreign[model], parameters=parameters, record=record, loop=loop)
            for loop in ("compiled", "python"))
    assert (a.loop, b.loop) == ("compiled", "python")
    assert a.data.dtype == b.data.dtype and np.array_equal(a.data, b.data) and a.end == b.end
    assert (a.end is not None) == (model == "Counter")


@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("decimation", [None, {"pid": 2, "osc": 3}], ids=["every-step", "decimated"])
def test_a_system_of_foreign_style_fmus_is_stepped_alike_by_both_loops(foreign, tmp_path, algorithm, decimation):
    from test_foreign_fmus import write_ssp

    from orchestrator import simulate

    folder = write_ssp(tmp_path / "s", {"osc": foreign["VanDerPolOscillator"], "pid": foreign["PidController"],
                                        "through": foreign["DirectFeedthrough"],
                                        "plant": foreign["LinearTwoInertiaPlant"], "counter": foreign["Counter"]},
                       [("osc.x0", "pid.theta_ref"), ("plant.theta_m", "pid.theta_m"),
                        ("pid.u", "through.real_continuous_in"), ("through.real_continuous_out", "plant.u"),
                        ("counter.counter", "through.integer_in")], parameters={"pid": {"Ts": 0.02}},
                       stop=10.0, step=0.01)
    record = ["plant.theta_m", "pid.u", "osc.x0", "counter.counter", *(f"through.{n}" for n in NUMERIC[:4])]
    a, b = (simulate(folder, algorithm=algorithm, decimation=decimation, record=record, loop=loop)
            for loop in ("compiled", "python"))
    assert (a.loop, b.loop) == ("compiled", "python")
    assert np.array_equal(a.data, b.data) and a.end == b.end and a.end.component == "counter"
    assert a.order == b.order
