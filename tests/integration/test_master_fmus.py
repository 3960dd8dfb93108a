"""The master with the real FMUs: closed loops, cross-checks with fmpy and libcosim, long runs.

FMUs and SSPs come from the session's ``built_fmus`` fixture (tests/conftest.py).  Numbers
measured on the reference machine are in the comments; the bounds leave room, not slack.
"""
from __future__ import annotations

import array
import csv
import subprocess
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from fmu_harness import HAVE_NATIVE_WRAPPER, fmpy_parameter_set
from orchestrator import CsvWriter, FmuComponent, Link, Master, SimulationError, simulate

pytestmark = [
    pytest.mark.integration,
    # Measured: with pythonfmu's own binary, a process that loaded two different FMUs aborts at
    # exit ("corrupted double-linked list"), fmpy's simulate_fmu alone included.
    pytest.mark.skipif(not HAVE_NATIVE_WRAPPER, reason="needs the project's native FMI wrapper: pythonfmu's stock "
                       "binary aborts a process that loaded two of its FMUs, at exit"),
]

#: cross-check tolerance, normalised as in scipy: |y - y_ref| <= ATOL + RTOL * |y_ref|
ATOL = 1e-9
RTOL = 1e-9
#: tracking bounds (rad), sine_facac with the paper's gains, in the default regime of Assumption 1
#: (gear 2 leaves its flank under the 8 N.m load): measured 0.1678 (GS), 0.1732 (Jacobi); in the
#: preloaded regime (sine_facac_preloaded) 0.0149 and 0.0152 (ssp/README.md)
TRACKING_BOUND = 0.25


@pytest.fixture(scope="module")
def ssp_dir(built_fmus) -> Path:
    return next(iter(built_fmus.values())).parent.parent / "ssp"


def tracking_error(data, t_from: float = 1.0) -> float:
    e = data["plant.theta_m"] - data["scenario.theta_ref"]
    return float(np.abs(e[data["time"] > t_from]).max())


@pytest.fixture(scope="module")
def gs_sine(ssp_dir):
    return {name: simulate(ssp_dir / f"{name}.ssp").data for name in ("sine_acac", "sine_facac")}


# -- closed loops -----------------------------------------------------------------------------------
def test_closed_loop_sine_facac_tracks_through_the_disturbance(gs_sine):
    d = gs_sine["sine_facac"]
    assert d["time"][-1] == 10.0 and len(d) == 10001
    assert tracking_error(d) < TRACKING_BOUND
    assert float(np.abs(d["plant.theta_m"] - d["scenario.theta_ref"])[d["time"] > 5.5].max()) < TRACKING_BOUND
    assert d["scenario.T_d"][d["time"] >= 5.0].min() == 8.0 and d["scenario.T_d"][d["time"] < 5.0].max() == 0.0
    assert np.isfinite(d["controller.u"]).all() and np.abs(d["controller.u"]).max() <= 50.0 + 1e-9


def test_facac_tracks_better_than_acac(gs_sine):
    # the paper's conclusion; measured 0.2055 (FACAC) versus 0.2134 (ACAC) in the default regime
    # (0.0228 versus 0.0276 in the preloaded one)
    assert tracking_error(gs_sine["sine_facac"]) < tracking_error(gs_sine["sine_acac"])


def test_step_settles_on_the_unit_step(ssp_dir):
    d = simulate(ssp_dir / "step_facac.ssp", stop_time=5.0).data
    e = d["plant.theta_m"] - d["scenario.theta_ref"]
    assert d["scenario.theta_ref"][0] == 1.0
    assert abs(e[-1]) < 0.02 and float(np.abs(e[d["time"] > 2.0]).max()) < 0.02  # measured 0.0042


def test_gauss_seidel_loop_does_not_depend_on_the_communication_step(ssp_dir, gs_sine):
    # The sampled loop without extra delay: Ts/10 or Ts gives the same samples (up to the plant's
    # integration tolerance), because the plant always integrates [t_k, t_k + Ts] with u(k).  The
    # paper's RLS amplifies those integration differences (an adaptive step restarted at every
    # communication point) in u: measured 1.6e-5 V (6e-6 V with the constant-trace estimator);
    # one sample of extra delay would be volts
    coarse = simulate(ssp_dir / "sine_facac.ssp", step_size=0.01).data
    fine = gs_sine["sine_facac"]
    assert np.array_equal(coarse["time"], fine["time"][::10])
    assert np.abs(coarse["controller.u"] - fine["controller.u"][::10]).max() < 1e-4
    assert np.abs(coarse["plant.theta_m"] - fine["plant.theta_m"][::10]).max() < 1e-7


def test_jacobi_delay_costs_at_ts_and_little_at_ts_over_10(ssp_dir):
    # on the preloaded system, where the loop is linear enough for a clean comparison (the default
    # regime's Jacobi at Ts, which once stopped on the plant's stick/slip chattering, is run in
    # tests/unit/test_stick_slip.py)
    ssp = ssp_dir / "sine_facac_preloaded.ssp"
    gs = tracking_error(simulate(ssp).data)
    at_ts = tracking_error(simulate(ssp, algorithm="jacobi", step_size=0.01).data)
    assert at_ts > 3 * gs  # measured 0.0618 versus 0.0149: a whole sample of loop delay
    fine = tracking_error(simulate(ssp, algorithm="jacobi").data)
    assert abs(fine - gs) < 0.1 * gs  # measured 0.0152 versus 0.0149: 1 ms of delay


# -- cross-checks: the same SSP in fmpy's runner and libcosim ------------------------------------------
@pytest.fixture(scope="module")
def cli_jacobi(ssp_dir, tmp_path_factory):
    """``dmservo simulate build/ssp/sine_facac_preloaded.ssp --algorithm jacobi`` read back from its
    CSV.  The preloaded system: fmpy adds its time up in floats, and in the default regime the
    contact events amplify that (u differs by up to 5e-9 V at 20 of 10000 samples)."""
    out = tmp_path_factory.mktemp("cli") / "sine_facac_preloaded.csv"
    r = subprocess.run([sys.executable, "-m", "dmservo.cli", "simulate", str(ssp_dir / "sine_facac_preloaded.ssp"),
                        "--algorithm", "jacobi", "--output-file", str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    with open(out, newline="") as f:
        rows = list(csv.reader(f))
    names, values = rows[0], np.array(rows[1:], dtype=float)
    return {n: values[:, i] for i, n in enumerate(names)}


def ssd_outputs(ssp: Path, type_: str | None = None) -> list[str]:
    """``component.connector`` of the SSD's output connectors (of FMI type ``type_`` if given)."""
    from orchestrator.archive import unpacked_ssp
    from orchestrator.structure import read_system_structure

    with unpacked_ssp(ssp) as ssd:
        structure, _ = read_system_structure(ssd)
    return [f"{c.name}.{k.name}" for c in structure.components for k in c.connectors.values()
            if k.kind == "output" and type_ in (None, k.type)]


def assert_close(ours: np.ndarray, ref: np.ndarray, name: str) -> float:
    diff = np.abs(ours - ref)
    bad = diff > ATOL + RTOL * np.abs(ref)
    assert not bad.any(), f"{name}: {bad.sum()} samples differ, max {diff.max():.3g}"
    return float(diff.max())


def test_jacobi_equals_fmpy_simulate_ssp(ssp_dir, cli_jacobi):
    from fmpy.ssp.simulation import simulate_ssp

    ssp = ssp_dir / "sine_facac_preloaded.ssp"
    ref = simulate_ssp(str(ssp), stop_time=10.0, step_size=0.001, parameter_set=fmpy_parameter_set(ssp))
    # fmpy stamps a row with the start of its step but holds the values at its end, and adds up
    # its time in floats (10 001 steps to pass 10.0): row i of fmpy is our row i + 1.
    n = len(cli_jacobi["time"]) - 1
    assert len(ref) >= n
    assert np.abs(ref["time"][:n] + 0.001 - cli_jacobi["time"][1:]).max() < 1e-9
    common = [c for c in cli_jacobi if c != "time" and c in ref.dtype.names]
    assert common == ssd_outputs(ssp)  # every output, the Integer and Boolean ones too
    worst = max(assert_close(cli_jacobi[c][1:], ref[c][:n], c) for c in common)
    print(f"max |dmservo jacobi - fmpy simulate_ssp| = {worst:.3g}")  # measured 3.5e-10 (controller.u)


def test_jacobi_equals_libcosim(ssp_dir, cli_jacobi):
    try:
        from libcosimpy.CosimEnums import CosimVariableType
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
        from libcosimpy.CosimObserver import CosimObserver
    except ImportError as exc:
        pytest.skip(f"libcosimpy is not installed ({exc}); pip install libcosimpy")
    log_output_level(CosimLogLevel.ERROR)
    n = len(cli_jacobi["time"]) - 1
    ssp = ssp_dir / "sine_facac_preloaded.ssp"
    execution = CosimExecution.from_ssp_file(str(ssp))  # step from the OSP annotation
    observer = CosimObserver.create_time_series(buffer_size=n + 10)
    execution.add_observer(observer)
    columns = {}
    for info in execution.slave_infos():
        for v in execution.slave_variables(info.index):
            name = f"{info.name.decode()}.{v.name.decode()}"
            if name in cli_jacobi and v.type == CosimVariableType.REAL.value:
                observer.start_time_series(info.index, v.reference, CosimVariableType.REAL)
                columns[name] = (info.index, v.reference)
    assert sorted(columns) == sorted(ssd_outputs(ssp, "Real"))
    assert execution.simulate_until(10 * 10**9)
    worst = 0.0
    for name, (index, vr) in columns.items():
        # steps 1..n: libcosim's sample k is after its step k, at k ms (step 0 is the initial value)
        times, steps, values = observer.time_series_real_samples(index, vr, from_step=1, sample_count=n)
        assert len(values) == n and np.array_equal(np.array(times) / 1e9, cli_jacobi["time"][1:])
        worst = max(worst, assert_close(cli_jacobi[name][1:], np.array(values), name))
    print(f"max |dmservo jacobi - libcosim| = {worst:.3g}")  # measured 0 (bit-identical)


# -- failures and long runs ----------------------------------------------------------------------------
def test_a_failing_fmu_stops_the_run_with_its_message(ssp_dir, tmp_path):
    with pytest.raises(SimulationError) as info:
        simulate(ssp_dir / "sine_facac.ssp", parameters=["controller.Ts=0.0015"], output_file=tmp_path / "r.csv")
    e = info.value
    assert (e.component, e.time, e.function) == ("controller", 0.0, "fmi2DoStep")
    assert e.status >= 3 and "does not fit the sample period" in (e.last_log or "")
    assert not (tmp_path / "r.csv").exists() and list(tmp_path.iterdir()) == []
    r = subprocess.run([sys.executable, "-m", "dmservo.cli", "simulate", str(ssp_dir / "sine_facac.ssp"),
                        "--param", "controller.Ts=0.0015", "--output-file", str(tmp_path / "r.csv")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 1 and "component 'controller' failed at t = 0.0 s" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "r.csv").exists()


def test_one_hour_run_with_an_output_interval_keeps_memory_flat(built_fmus, tmp_path):
    """3600 s of scenario + plant at a 1 s communication step, one row a minute.

    The plant is kept at rest (constant stiffness and damping, no disturbance) so that its own
    integrator takes few steps: the run is about the master, its observers and the FMU calls,
    and it stays fast enough to trace every Python allocation."""
    comps = [FmuComponent("scenario", built_fmus["ServoScenario"]), FmuComponent("plant", built_fmus["DualMotorPlant"])]
    traced = array.array("q", [0] * 61)  # preallocated: the probe itself allocates nothing
    rows = [0]

    class Probe:
        def start(self, columns, n_rows):
            assert n_rows == 61

        def record(self, t, values):
            traced[rows[0]] = tracemalloc.get_traced_memory()[0]
            rows[0] += 1

        def finish(self, ok):
            pass

    out = tmp_path / "hour.csv"
    master = Master(comps, [Link("scenario", "T_d", "plant", "T_d")], stop_time=3600.0, step_size=1.0,
                    output_interval=60.0, observers=[Probe(), CsvWriter(out)],
                    parameters={"plant": {"h_max": 1.0, "k_a": 0.0, "c_a": 0.0}, "scenario": {"disturbance": 0.0}})
    tracemalloc.start()
    try:
        result = master.run()
    finally:
        tracemalloc.stop()
    assert rows[0] == 61 and len(result.data) == 61 and result.data["time"][-1] == 3600.0
    assert len(out.read_text().splitlines()) == 62
    growth = traced[60] - traced[5]
    assert growth < 16_000, f"traced memory grew by {growth} bytes from minute 5 to minute 60"  # measured ~1e3
