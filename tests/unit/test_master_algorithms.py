"""The master's algorithms against in-process fake components (fast: no FMU, no build)."""
from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from fakes import Fake, clock, gain, sampler
from orchestrator import GAUSS_SEIDEL, JACOBI, Link, Master, SimulationError, TimeGrid, dependency_order
from orchestrator.errors import DISCARD, ERROR
from orchestrator.modeldescription import ModelInfo, VariableInfo
from orchestrator.parameters import resolve_parameters

H = 0.1


def run(components, links, algorithm, stop=1.0, step=H, **kw):
    return Master(components, links, stop_time=stop, step_size=step, algorithm=algorithm, **kw).run()


def steps_of(calls, name):
    return [c for c in calls if c[0] == name and c[1] != "instantiate"]


# -- Jacobi versus Gauss-Seidel ---------------------------------------------------------------------
def test_jacobi_sees_the_outputs_of_the_previous_communication_point():
    calls = []
    r = run([clock(calls=calls), gain(calls=calls)], [("src.y", "g.u")], JACOBI)
    seen = [c[3]["u"] for c in steps_of(calls, "g")]
    assert seen == pytest.approx([n * H for n in range(10)], abs=1e-15)  # u(t_n) = src.y(t_n)
    # the row at t_{n+1} holds g.y = 2 * src.y(t_n): one step of delay
    assert r.data["g.y"][1:] == pytest.approx(2 * r.data["time"][:-1], abs=1e-15)


def test_gauss_seidel_gives_continuous_outputs_at_t_n_not_a_preview():
    calls = []
    r = run([clock(calls=calls), gain(calls=calls)], [("src.y", "g.u")], GAUSS_SEIDEL)
    seen = [c[3]["u"] for c in steps_of(calls, "g")]
    # src stepped first, but g still gets src.y(t_n), not src.y(t_n + h)
    assert seen == pytest.approx([n * H for n in range(10)], abs=1e-15)
    assert r.data["g.y"][1:] == pytest.approx(2 * r.data["time"][:-1], abs=1e-15)


def test_gauss_seidel_passes_held_outputs_on_at_once_in_dependency_order():
    calls = []
    # listed sink first: the dependency order still steps the sampler first
    r = run([gain(calls=calls), sampler(calls=calls)], [("smp.y", "g.u")], GAUSS_SEIDEL)
    assert r.order == ["smp", "g"]
    assert [c[0] for c in calls if c[1] != "instantiate"] == ["smp", "g"] * 10
    seen = [c[3]["u"] for c in steps_of(calls, "g")]
    assert seen == pytest.approx([n * H for n in range(10)], abs=1e-15)  # smp.y computed at t_n
    r = run([gain(calls=calls), sampler(calls=calls)], [("smp.y", "g.u")], JACOBI)
    assert r.data["g.y"][2:] == pytest.approx(2 * r.data["time"][:-2], abs=1e-15)  # one step late


def test_feedback_loop_is_opened_at_the_component_listed_first():
    names = ["plant", "controller", "scenario"]
    links = [Link("scenario", "r", "controller", "r"), Link("scenario", "d", "plant", "d"),
             Link("controller", "u", "plant", "u"), Link("plant", "y", "controller", "y")]
    assert dependency_order(names, links) == ["scenario", "plant", "controller"]
    assert dependency_order(names, links, ["scenario", "controller", "plant"]) == ["scenario", "controller", "plant"]
    with pytest.raises(ValueError, match="each component once"):
        dependency_order(names, links, ["scenario", "plant"])


def _loop(algorithm, calls):
    """A sampled proportional controller u = -(y - 1) on an integrator y' = u (exact per step)."""
    controller = Fake("controller", inputs={"y": 0.0}, outputs={"u": 0.0},
                      step=lambda t, h, v: {"u": 1.0 - v["y"]}, calls=calls, discrete=("u",))
    plant = Fake("plant", inputs={"u": 0.0}, outputs={"y": 0.0},
                 step=lambda t, h, v: {"y": v["y"] + h * v["u"]}, calls=calls)
    return run([controller, plant], [("controller.u", "plant.u"), ("plant.y", "controller.y")], algorithm, stop=0.5)


def test_sampled_loop_has_no_extra_delay_with_gauss_seidel_controller_first():
    calls = []
    r = _loop(GAUSS_SEIDEL, calls)
    assert r.order == ["controller", "plant"]
    # y_{n+1} = y_n + h (1 - y_n): the plant uses u(k) computed from y(t_k)
    y, expected = r.data["plant.y"], [0.0]
    for _ in range(5):
        expected.append(expected[-1] + H * (1.0 - expected[-1]))
    assert y == pytest.approx(expected, abs=1e-15)
    r = _loop(JACOBI, [])
    # Jacobi: y_{n+1} = y_n + h (1 - y_{n-1}), u starts at 0
    expected, u = [0.0], [0.0]
    for _ in range(5):
        expected.append(expected[-1] + H * u[-1])
        u.append(1.0 - expected[-2])
    assert r.data["plant.y"] == pytest.approx(expected, abs=1e-15)


# -- decimation and time ----------------------------------------------------------------------------
def test_decimated_component_steps_every_factor_base_steps():
    calls = []
    slow = gain("slow", calls=calls)
    r = run([clock(calls=calls), slow], [("src.y", "slow.u")], JACOBI, stop=0.9, decimation={"slow": 3})
    slow_steps = steps_of(calls, "slow")
    assert [round(c[1], 12) for c in slow_steps] == [0.0, 0.3, 0.6]
    assert all(c[2] == pytest.approx(0.3, abs=1e-15) for c in slow_steps)
    # transfers at multiples of lcm(1, 3): slow sees src.y at its own step starts
    assert [c[3]["u"] for c in slow_steps] == pytest.approx([0.0, 0.3, 0.6], abs=1e-15)
    assert len(steps_of(calls, "src")) == 9
    assert r.decimation == {"slow": 3}


def test_gauss_seidel_decimated_sampled_controller_drives_the_fast_plant_at_once():
    calls = []
    ctrl = Fake("ctrl", inputs={"r": 0.0}, outputs={"u": 0.0}, step=lambda t, h, v: {"u": v["r"]}, calls=calls,
                discrete=("u",))
    plant = gain("plant", k=1.0, calls=calls)
    r = run([clock(calls=calls), plant, ctrl], [("src.y", "ctrl.r"), ("ctrl.u", "plant.u")], GAUSS_SEIDEL,
            stop=0.4, decimation={"ctrl": 2})
    assert r.order == ["src", "ctrl", "plant"]
    assert [round(c[1], 12) for c in steps_of(calls, "ctrl")] == [0.0, 0.2]
    seen = [c[3]["u"] for c in steps_of(calls, "plant")]
    # ctrl samples src.y(t_k) at t = 0 and 0.2, the plant gets u(k) at once and holds it two steps
    assert seen == pytest.approx([0.0, 0.0, 0.2, 0.2], abs=1e-15)


def test_continuous_output_of_a_decimated_component_is_visible_when_its_step_is_over():
    calls = []
    slow = clock("slow", calls=calls)
    g = gain(calls=calls)
    run([slow, g], [("slow.y", "g.u")], GAUSS_SEIDEL, stop=0.6, decimation={"slow": 3})
    assert [c[3]["u"] for c in steps_of(calls, "g")] == pytest.approx([0.0, 0.0, 0.0, 0.3, 0.3, 0.3], abs=1e-15)


def test_time_is_counted_in_integer_nanoseconds():
    calls = []
    r = run([clock(calls=calls)], [], JACOBI, stop=100.0, step=0.1)
    k = np.arange(1001)
    assert np.array_equal(r.data["time"], k / 10)  # exact: no accumulated float error
    assert r.data["time"][-1] == 100.0 and len(r.data) == 1001
    # step sizes are t_{n+1} - t_n, so that t_n + h lands exactly on t_{n+1}
    for (_, t, h, _), t_next in zip(steps_of(calls, "src"), r.data["time"][1:]):
        assert t + h == t_next
    assert math.fsum(1 for _ in steps_of(calls, "src")) == 1000


def test_rows_are_stamped_with_the_time_their_values_belong_to():
    r = run([clock()], [], GAUSS_SEIDEL)
    assert np.array_equal(r.data["src.y"], r.data["time"])


def test_output_interval_decimates_rows_and_keeps_the_final_time():
    r = run([clock()], [], JACOBI, stop=1.0, output_interval=0.3)
    assert r.data["time"] == pytest.approx([0.0, 0.3, 0.6, 0.9, 1.0], abs=1e-15)
    assert np.array_equal(r.data["src.y"], r.data["time"])
    with pytest.raises(ValueError, match="whole multiple"):
        Master([clock()], [], stop_time=1.0, step_size=0.1, output_interval=0.25)


@pytest.mark.parametrize("kw, message", [
    (dict(stop_time=1.0, step_size=0.3), "not a whole number of steps"),
    (dict(stop_time=1.0, step_size=1e-8 / 3), "whole number of nanoseconds"),  # < 0.5 ns: "rounds to 0 ns"
    (dict(stop_time=-1.0, step_size=0.1), "before the start time"),
    (dict(stop_time=1.0, step_size=0.1, algorithm="newton"), "expected gauss-seidel or jacobi"),
])
def test_bad_settings_are_refused_with_a_message(kw, message):
    with pytest.raises(ValueError, match=message):
        Master([clock()], [], **kw)


def test_links_are_checked_all_at_once():
    with pytest.raises(ValueError) as info:
        Master([clock(), gain()], [("src.y", "g.u"), ("src.y", "g.u"), ("g.u", "src.nope"), ("x.y", "g.u")],
               stop_time=1.0, step_size=H)
    text = str(info.value)
    assert "driven twice" in text and "has no variable 'nope'" in text and "unknown component 'x'" in text
    assert "g.u is a input, expected an output" in text


def test_grid_from_seconds():
    g = TimeGrid.from_seconds(0.5, 10.5, 0.001)
    assert (g.n_steps, g.step_ns, g.time(5000)) == (10000, 1_000_000, 5.5)


# -- parameters --------------------------------------------------------------------------------------
def test_parameters_are_set_before_initialization():
    f = Fake("c", outputs={"y": 0.0}, parameters={"k": 1.0}, init=lambda t0, v: {"y": v["k"]})
    r = run([f], [], JACOBI, parameters={"c": {"k": 3.0}})
    assert f.set_before_init == {"k": 3.0}
    assert r.data["c.y"][0] == 3.0


def test_parameter_precedence_command_line_over_ssp_over_start_value():
    from pathlib import Path

    from orchestrator.structure import ComponentSpec, ParameterSetSpec, ParameterValue, SystemStructure

    info = ModelInfo("M", "{g}", {n: VariableInfo(n, i, "Real", "parameter", "fixed", 1.0)
                                  for i, n in enumerate(("a", "b", "c"))}, {})
    pset = ParameterSetSpec("set", [ParameterValue("a", "Real", 2.0, None, "x.ssd:3"),
                                    ParameterValue("b", "Real", 2.0, None, "x.ssd:4")], "x.ssd")
    later = ParameterSetSpec("set", [ParameterValue("b", "Real", 4.0, None, "x.ssd:9")], "x.ssd")
    structure = SystemStructure("s", Path("x.ssd"), [ComponentSpec("m", "resources/M.fmu", {}, [pset, later], None, 1)])
    values, problems = resolve_parameters(structure, {"m": info}, ["m.a=5"])
    assert {k: v.value for k, v in values["m"].items()} == {"a": 5.0, "b": 4.0}  # c: start value, not set
    assert values["m"]["a"].origin == "command line"
    assert "x.ssd:9" in values["m"]["b"].origin
    assert [p.severity for p in problems] == ["warning"]  # two bindings: libcosim applies only the first
    _, problems = resolve_parameters(structure, {"m": info}, ["m.zz=1", "q.a=1", "m.a=abc", "bad"])
    text = "\n".join(map(str, problems))
    assert "no variable 'zz'" in text and "unknown component 'q'" in text and "abc" in text
    assert "COMPONENT.VARIABLE=VALUE" in text


# -- failures ----------------------------------------------------------------------------------------
def test_a_discard_stops_the_run_with_component_time_status_and_last_log(tmp_path):
    bad = Fake("plant", inputs={"u": 0.0}, outputs={"y": 0.0}, fail=lambda t: DISCARD if t >= 0.45 else None,
               message="step size too large for the solver")
    src = clock()
    out = tmp_path / "result.csv"
    from orchestrator import CsvWriter

    with pytest.raises(SimulationError) as info:
        run([src, bad], [("src.y", "plant.u")], JACOBI, observers=[CsvWriter(out)])
    e = info.value
    assert (e.component, e.time, e.status, e.function) == ("plant", 0.5, DISCARD, "fmi2DoStep")
    assert "'plant'" in str(e) and "t = 0.5" in str(e) and "Discard" in str(e) and "step size too large" in str(e)
    assert not out.exists() and list(tmp_path.iterdir()) == []  # no half-written result
    assert src.freed and bad.freed


def test_a_failed_run_keeps_the_previous_result_file(tmp_path):
    from orchestrator import CsvWriter

    out = tmp_path / "r.csv"
    run([clock()], [], JACOBI, observers=[CsvWriter(out)])
    before = out.read_text()
    bad = Fake("b", outputs={"y": 0.0}, fail=lambda t: ERROR)
    with pytest.raises(SimulationError, match="Error; the FMU logged nothing"):
        run([bad], [], JACOBI, observers=[CsvWriter(out)])
    assert out.read_text() == before


def test_csv_and_array_hold_the_same_rows(tmp_path):
    from orchestrator import CsvWriter

    out = tmp_path / "sub" / "r.csv"
    r = run([clock(), gain()], [("src.y", "g.u")], GAUSS_SEIDEL, observers=[CsvWriter(out)])
    with open(out, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["time", "src.y", "g.y"]
    table = np.array(rows[1:], dtype=float)
    assert np.array_equal(table[:, 0], r.data["time"]) and np.array_equal(table[:, 2], r.data["g.y"])


def test_long_run_with_output_interval_allocates_nothing_per_step():
    import tracemalloc

    samples = []

    class Probe:
        def start(self, columns, n_rows):
            pass

        def record(self, t, values):
            samples.append(tracemalloc.get_traced_memory()[0])

        def finish(self, ok):
            pass

    tracemalloc.start()
    try:
        run([clock(), gain()], [("src.y", "g.u")], JACOBI, stop=3600.0, step=0.1, output_interval=60.0,
            observers=[Probe()])
    finally:
        tracemalloc.stop()
    assert len(samples) == 61
    assert samples[-1] - samples[5] < 20_000  # bytes, over 55 simulated minutes


def test_fakes_and_the_fmu_adapter_implement_the_component_protocol():
    from orchestrator import Component, FmuComponent

    assert isinstance(clock(), Component) and isinstance(gain(), Component)
    assert all(hasattr(FmuComponent, m) for m in ("instantiate", "enter_initialization_mode", "exit_initialization_mode",
                                                  "getter", "setter", "do_step", "terminate", "free",
                                                  "last_log_message"))
