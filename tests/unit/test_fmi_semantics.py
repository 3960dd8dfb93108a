"""FMI 2.0 as FMUs nobody here wrote use it, on in-process fakes (fast: no FMU, no build).

Direct feedthrough (ModelStructure) orders Gauss-Seidel and passes the value of the same step; an
FMU that ends the simulation (Discard with fmi2Terminated) ends the run with its rows; grids with
input change times and a shorter last step; what FMI 2.0 lets a master set; the one table of checks.
"""
from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

from fakes import Fake, clock, gain, passthrough, sampler
from orchestrator import GAUSS_SEIDEL, JACOBI, Link, Master, SimulationError, TimeGrid
from orchestrator.algorithms import AlgebraicLoopError
from orchestrator.errors import DISCARD
from orchestrator.inputs import input_change_times, read_signals
from orchestrator.modeldescription import ModelInfo, VariableInfo
from orchestrator.parameters import resolve_parameters
from orchestrator.validation import CHECKS, check_table_markdown, fmpy_check

H = 0.1
ORCHESTRATOR = Path(__file__).resolve().parents[2] / "orchestrator"


def run(components, links, algorithm=GAUSS_SEIDEL, stop=1.0, step=H, **kw):
    return Master(components, links, stop_time=stop, step_size=step, algorithm=algorithm, **kw).run()


def loop(with_feedthrough: int, algorithm=GAUSS_SEIDEL):
    """A sampled controller u = 1 - y on an integrator y' = u, with ``with_feedthrough``
    pass-throughs between the controller's u and the plant's u."""
    controller = Fake("controller", inputs={"y": 0.0}, outputs={"u": 0.0},
                      step=lambda t, h, v: {"u": 1.0 - v["y"]}, discrete=("u",))
    plant = Fake("plant", inputs={"u": 0.0}, outputs={"y": 0.0}, step=lambda t, h, v: {"y": v["y"] + h * v["u"]})
    chain = [passthrough(f"f{i}") for i in range(with_feedthrough)]
    names = ["controller", *[f.name for f in chain], "plant"]
    links = [(f"{a}.{'u' if a == 'controller' else 'y'}", f"{b}.u") for a, b in zip(names, names[1:])]
    # listed plant first: the order must come from the links, not from the listing
    return run([plant, *reversed(chain), controller], [*links, ("plant.y", "controller.y")], algorithm, stop=0.5,
               record=["plant.y"])


# -- direct feedthrough ------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [1, 3])
def test_a_feedthrough_between_controller_and_plant_changes_nothing_under_gauss_seidel(n):
    plain, through = loop(0), loop(n)
    assert through.order == ["controller", *[f"f{i}" for i in range(n)], "plant"]
    assert np.array_equal(plain.data["plant.y"], through.data["plant.y"])  # bit for bit, not a step late


def test_under_jacobi_each_feedthrough_adds_the_step_of_delay_it_always_had():
    plain, through = loop(0, JACOBI), loop(1, JACOBI)
    assert not np.array_equal(plain.data["plant.y"], through.data["plant.y"])


def test_the_feedthrough_output_seen_downstream_is_its_input_at_t_n():
    calls = []
    src, f, g = sampler(calls=calls), passthrough(calls=calls), gain(calls=calls)
    r = run([g, f, src], [("smp.y", "f.u"), ("f.y", "g.u")])
    assert r.order == ["smp", "f", "g"]
    seen = [c[3]["u"] for c in calls if c[0] == "g" and c[1] != "instantiate"]
    assert seen == pytest.approx([n * H for n in range(10)], abs=1e-15)  # smp.y(t_n), through f, at t_n


def test_a_continuous_source_through_a_feedthrough_still_gives_t_n_not_a_preview():
    calls = []
    r = run([clock(calls=calls), passthrough(calls=calls), gain(calls=calls)], [("src.y", "f.u"), ("f.y", "g.u")])
    seen = [c[3]["u"] for c in calls if c[0] == "g" and c[1] != "instantiate"]
    assert seen == pytest.approx([n * H for n in range(10)], abs=1e-15)
    assert r.data["g.y"][1:] == pytest.approx(2 * r.data["time"][:-1], abs=1e-15)


def test_an_algebraic_loop_through_feedthroughs_is_an_error_naming_the_cycle():
    with pytest.raises(AlgebraicLoopError, match=r"algebraic loop through direct feedthrough: (f1\.y -> f2\.u -> "
                                                 r"f2\.y -> f1\.u -> f1\.y|f2\.y -> f1\.u -> f1\.y -> f2\.u -> f2\.y)"):
        Master([passthrough("f1"), passthrough("f2")], [("f1.y", "f2.u"), ("f2.y", "f1.u")], stop_time=1,
               step_size=H)
    # Jacobi has no such loop: each gets the other's output of the previous point
    r = run([passthrough("f1"), passthrough("f2")], [("f1.y", "f2.u"), ("f2.y", "f1.u")], JACOBI)
    assert r.data["f1.y"][-1] == 0.0


def test_components_that_feed_each_other_without_an_algebraic_loop_are_refused_not_delayed():
    # a.y1 depends on a.u1 only, b.z on b.v: no variable depends on itself, but each component
    # needs the other's output before it can step, which a master of whole components cannot do
    a = Fake("a", inputs={"u1": 0.0, "u2": 0.0}, outputs={"y1": 0.0}, through={"y1": "u1"})
    b = Fake("b", inputs={"v": 0.0}, outputs={"z": 0.0}, through={"z": "v"})
    with pytest.raises(AlgebraicLoopError, match=r"feed each other through direct feedthrough .*: a\.y1 -> b\.v; "
                                                 r"b\.z -> a\.u2; Gauss-Seidel steps whole components"):
        Master([clock(), a, b], [("src.y", "a.u1"), ("a.y1", "b.v"), ("b.z", "a.u2")], stop_time=1, step_size=H)


def test_an_output_without_declared_dependencies_depends_on_every_input_that_is_driven():
    from orchestrator.algorithms import direct_feedthrough

    g = Fake("g", inputs={"u": 0.0, "w": 0.0}, outputs={"y": 0.0})
    g.variables["y"] = VariableInfo("y", 2, "Real", "output", "continuous", 0.0, depends_on=None)
    assert direct_feedthrough([clock(), g], [Link("src", "y", "g", "u")]) == {("g", "y"): ["u"]}
    assert direct_feedthrough([clock(), gain()], [Link("src", "y", "g", "u")]) == {}  # declared: none


def test_a_discrete_output_is_passed_after_its_step_whatever_its_declared_dependencies():
    # a sampled controller computes u(k) in its step from y(t_k): read before that step it would
    # still be u(k-1).  pythonfmu declares no dependencies (FMI 2.0: every input), the project's
    # FMUs declare none; both must give the loop without delay
    from orchestrator.algorithms import direct_feedthrough

    results = []
    for depends in ((), None, ("y",)):
        controller = Fake("controller", inputs={"y": 0.0}, outputs={"u": 0.0},
                          step=lambda t, h, v: {"u": 1.0 - v["y"]}, discrete=("u",))
        controller.variables["u"] = VariableInfo("u", 1, "Real", "output", "discrete", 0.0, depends_on=depends)
        plant = Fake("plant", inputs={"u": 0.0}, outputs={"y": 0.0}, step=lambda t, h, v: {"y": v["y"] + h * v["u"]})
        links = [("controller.u", "plant.u"), ("plant.y", "controller.y")]
        assert direct_feedthrough([controller, plant], [Link("plant", "y", "controller", "y")]) == {}
        results.append(list(run([controller, plant], links).data["plant.y"]))
    assert results[0][1] == pytest.approx(H)  # u(0) = 1 drove the first step: no delay
    assert results[1] == results[0] and results[2] == results[0]


# -- an FMU that ends the simulation ------------------------------------------------------------------
@pytest.mark.parametrize("algorithm", [GAUSS_SEIDEL, JACOBI])
def test_an_fmu_that_ends_at_a_communication_point_ends_the_run_there_with_every_row(algorithm):
    ender = Fake("counter", outputs={"n": 0.0}, step=lambda t, h, v: {"n": round(t + h, 9)}, ends_at=0.5)
    other = clock()
    r = run([other, ender], [], algorithm)
    assert r.end is not None and (r.end.component, r.end.requested, r.end.time) == ("counter", 0.5, 0.5)
    assert r.rows == 6 and r.data["time"] == pytest.approx([0, 0.1, 0.2, 0.3, 0.4, 0.5])
    assert r.data["counter.n"][-1] == 0.5 and r.data["src.y"][-1] == pytest.approx(0.5)  # the others took that step
    assert ender.terminated and other.terminated and ender.freed and other.freed
    assert "ended the simulation at t = 0.5 s (fmi2DoStep returned Discard with fmi2Terminated true)" in str(r.end)


def test_the_end_row_is_written_whatever_the_output_interval():
    r = run([Fake("c", outputs={"n": 0.0}, ends_at=0.5)], [], output_interval=0.2)
    assert r.data["time"] == pytest.approx([0, 0.2, 0.4, 0.5])


def test_an_fmu_alone_ends_where_it_says_inside_a_step_as_fmpy_ends_it():
    c = Fake("c", outputs={"n": 0.0}, step=lambda t, h, v: {"n": t + h}, ends_at=0.35)
    r = run([c], [])
    assert r.end.time == 0.35 and r.data["time"][-1] == 0.35 and r.data["c.n"][-1] == pytest.approx(0.35)


def test_an_fmu_and_an_input_table_end_where_the_fmu_says():
    from orchestrator.inputs import SignalSource

    target = {"u": VariableInfo("u", 0, "Real", "input", "continuous", 0.0)}
    table = SignalSource("input", np.array([0.0, 1.0]), {"u": np.array([0.0, 1.0])}, target)
    c = Fake("c", inputs={"u": 0.0}, outputs={"n": 0.0}, step=lambda t, h, v: {"n": v["u"]}, ends_at=0.35)
    r = run([table, c], [("input.u", "c.u")], record=["c.n"])
    assert r.end.time == 0.35 and r.data["time"][-1] == 0.35


def test_in_a_system_a_stop_inside_a_step_ends_at_the_last_point_all_reached():
    c = Fake("c", outputs={"n": 0.0}, ends_at=0.35)
    r = run([clock(), c], [])
    assert (r.end.requested, r.end.time) == (0.35, pytest.approx(0.3)) and r.data["time"][-1] == pytest.approx(0.3)
    assert "the run ends at 0.3 s, the last communication point every component reached" in str(r.end)


def test_a_discard_without_fmi2terminated_is_an_error_naming_the_fmu():
    bad = Fake("plant", outputs={"y": 0.0}, fail=lambda t: DISCARD if t >= 0.3 - 1e-12 else None)
    with pytest.raises(SimulationError, match=r"component 'plant' failed at t = 0.3 s \(step\): fmi2DoStep returned "
                                              r"Discard"):
        run([bad], [])
    assert bad.freed


# -- the time grid of a single FMU ---------------------------------------------------------------------
def test_a_stop_time_between_steps_is_refused_naming_the_nearest_valid_ones():
    with pytest.raises(ValueError, match=r"not a whole number of steps of 0.1 s \(10.5 steps\): the nearest stop "
                                         r"times are 1.0 s and 1.1 s"):
        TimeGrid.from_seconds(0.0, 1.05, 0.1)


def test_a_shorter_last_step_and_input_change_times():
    g = TimeGrid.from_seconds(0.0, 1.05, 0.1, partial_last_step=True, breaks=[0.25, 0.3, 2.0, 0.0])
    points = [p / 1e9 for p in g.points_ns()]
    assert points == pytest.approx([0, .1, .2, .25, .3, .4, .5, .6, .7, .8, .9, 1.0, 1.05])
    assert g.n_steps == 12 and g.stop_time == 1.05 and g.n_rows() == 13
    assert g.n_rows(2) == 7  # 0, .2, .4, .6, .8, 1.0 and the end; not the change time
    assert [g.time(n) for n in (3, 4, 12)] == pytest.approx([0.25, 0.3, 1.05])
    assert TimeGrid.from_seconds(0.0, 1.0, 0.1, breaks=[0.5]).uniform  # on the grid: nothing to add


def test_a_run_steps_to_the_change_times_and_records_them():
    calls = []
    r = run([clock(calls=calls)], [], breaks=[0.25], stop=0.5)
    assert [c[1] for c in calls[1:]] == pytest.approx([0, .1, .2, .25, .3, .4])
    assert [c[2] for c in calls[1:]] == pytest.approx([.1, .1, .05, .05, .1, .1])
    assert r.data["time"] == pytest.approx([0, .1, .2, .25, .3, .4, .5])
    with pytest.raises(ValueError, match="decimation needs a grid of equal steps"):
        run([clock()], [], breaks=[0.25], decimation={"src": 2})


def test_input_change_times_are_fmpys_events():
    real = VariableInfo("r", 0, "Real", "input", "continuous", 0.0)
    level = VariableInfo("k", 1, "Integer", "input", "discrete", 0)
    times = np.array([0.0, 0.25, 0.25, 0.5, 0.7, 1.0])
    signals = {"r": np.array([0.0, 0.0, 1.0, 2.0, 3.0, 4.0]), "k": np.array([0, 0, 0, 0, 3, 3])}
    assert input_change_times(times, signals, {"r": real, "k": level}) == [0.25, 0.7]


def test_a_string_input_column_is_read_as_text(tmp_path):
    table = tmp_path / "in.csv"
    table.write_text("time,s,x\n0,hello,1\n0.5,\"a, b\",2\n")
    inputs = {"s": VariableInfo("s", 0, "String", "input", "discrete", ""),
              "x": VariableInfo("x", 1, "Real", "input", "continuous", 0.0)}
    times, signals = read_signals(table, inputs)
    assert list(signals["s"]) == ["hello", "a, b"] and list(signals["x"]) == [1.0, 2.0]
    assert input_change_times(times, signals, inputs) == [0.5]
    (tmp_path / "bad.csv").write_text("time,s,x\n0,hello,one\n")
    with pytest.raises(ValueError, match=r"bad.csv:2: expected numbers, got 'one' in column 'x'"):
        read_signals(tmp_path / "bad.csv", inputs)


# -- what FMI 2.0 lets a master set --------------------------------------------------------------------
@pytest.mark.parametrize("causality, variability, initial, ok", [
    ("parameter", "fixed", None, True), ("input", "continuous", None, True),
    ("output", "continuous", "exact", True), ("local", "continuous", "approx", True),
    ("output", "continuous", "calculated", False), ("output", "continuous", None, False),
    ("local", "constant", "exact", False), ("calculatedParameter", "fixed", None, False),
])
def test_settable_are_inputs_and_variables_with_initial_exact_or_approx(causality, variability, initial, ok):
    info = ModelInfo("M", "{g}", {"x": VariableInfo("x", 0, "Real", causality, variability, 1.0, None, initial)}, {})
    values, problems = resolve_parameters(None, {"m": info}, ["m.x=2"])
    assert (values["m"].get("x") is not None) == ok and (not problems) == ok
    if not ok and variability != "constant":
        assert 'FMI 2.0 lets a master set inputs and variables with initial="exact" or "approx"' in problems[0].message


# -- one table of checks ----------------------------------------------------------------------------
def _codes_in_source() -> list[tuple[str, str, str]]:
    """(file, function, code) of every error()/warning()/Problem() call with a literal code."""
    found = []
    for path in ORCHESTRATOR.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and isinstance(node.func, (ast.Name, ast.Attribute)):
                name = node.func.id if isinstance(node.func, ast.Name) else node.func.attr
                args = node.args
                if name in ("error", "warning") and len(args) == 3 and isinstance(args[2], ast.Constant):
                    found.append((path.name, name, args[2].value))
                elif name == "Problem" and len(args) == 4 and isinstance(args[3], ast.Constant):
                    found.append((path.name, args[0].value, args[3].value))
    return found


def test_every_check_the_master_makes_is_in_the_one_table_with_its_severity():
    found = _codes_in_source()
    assert len(found) > 20
    for where, severity, code in found:
        assert code in CHECKS, f"{where}: check {code!r} is not in validation.CHECKS"
        assert CHECKS[code].severity == severity, f"{where}: {code} is a {CHECKS[code].severity} in the table"


def test_the_readme_lists_the_table():
    assert check_table_markdown() in (ORCHESTRATOR / "README.md").read_text()


@pytest.mark.parametrize("message, code", [
    ("The number of elements in the dependencies and dependenciesKind attributes of the outputs (line 75) do not "
     "match.", "fmi.model-structure"),
    ("ModelStructure/InitialUnknowns does not contain the expected set of variables. Expected {x} but was {}.",
     "fmi.model-structure"),
    ('The unit "rad" of variable "x" (line 3) is not defined.', "fmi.units"),
    ("ERROR (line 12, column 0): Element 'ScalarVariable': The attribute 'name' is required but missing.",
     "fmi.schema"),
    ('The variable name "x" (line 4) is not unique.', "fmi.variables"),
    ('The combination causality="parameter" and variability="continuous" (line 5) is not allowed.', "fmi.variables"),
    ("something fmpy says one day", "fmi.other"),
])
def test_fmpys_findings_are_sorted_into_the_table(message, code):
    assert fmpy_check(message) == code
    assert CHECKS[code].affects_run == (code not in ("fmi.model-structure", "fmi.units", "fmi.variable-names",
                                                     "fmi.independent"))


# -- the sweep ---------------------------------------------------------------------------------------
def test_a_sweep_run_that_an_fmu_ended_early_is_stored_as_ended_not_ok(monkeypatch):
    import orchestrator
    from dmservo.studies.sweep import ENDED, STATUSES, worker

    scenario = Fake("scenario", outputs={"theta_ref": 0.0, "T_d": 0.0}, step=lambda t, h, v: {"theta_ref": 1.0})
    controller = Fake("controller", inputs={"e": 0.0}, outputs={"u": 0.0}, discrete=("u",))
    plant = Fake("plant", inputs={"u": 0.0}, outputs={"theta_m": 0.0}, step=lambda t, h, v: {"theta_m": 1.0},
                 ends_at=0.5)
    result = Master([scenario, controller, plant], [("controller.u", "plant.u")], stop_time=1.0, step_size=H).run()
    monkeypatch.setattr(orchestrator, "simulate", lambda *a, **k: result)
    monkeypatch.setattr(worker, "system_folder", lambda digest: Path("unused"))
    monkeypatch.setattr(worker, "system_scenario", lambda digest: {"reference": 0})
    row = worker.run_sample({"system": "s", "digest": "d", "sample_id": 0, "parameters": {}, "stop_time": 1.0,
                             "step_size": H, "algorithm": GAUSS_SEIDEL, "divergence_bound": 10.0})
    assert ENDED in STATUSES and row["status"] == ENDED
    assert "component 'plant' ended the simulation at t = 0.5 s" in row["reason"]


NAMES = ["a", "a.b[1,2].c", "der(x)", "der(a.b,2)", "'q r'", "1a", "a b", "a..b", "'it\\'s'", "der(x", "_x9", "x[]",
         "x[1].y[2,3]", "'a\"b'", "''", "der(der(x))", "x.", "'#$%&()*+,-./:;<>=?@[]^{}|~ '", "é", "a-b", "'a\\nb'",
         "'a\\\\b'", "'a'b'", "'a\\zb'", "'a\\'", "'a\tb'", "'a\x07b'", "'a\x0cb'", "theta_m", "plant.tau_1"]


@pytest.mark.parametrize("convention", ["structured", "flat"])
def test_the_variable_name_check_finds_what_fmpys_does(convention):
    from types import SimpleNamespace

    from fmpy.validation import _validate_variable_names

    from orchestrator.validation import name_problems

    for name in NAMES + ["a\nb", "a\rb"]:
        md = SimpleNamespace(variableNamingConvention=convention, modelVariables=[SimpleNamespace(name=name, sourceline=3)])
        assert bool(name_problems(md)) == bool(_validate_variable_names(md)), name


def test_an_end_without_a_last_successful_time_is_the_start_of_its_step():
    from orchestrator.errors import SimulationEnded

    def fail(t):
        if t >= 0.3 - 1e-12:
            raise SimulationEnded(None)
    r = run([Fake("c", outputs={"n": 0.0}, fail=fail)], [])
    assert (r.end.requested, r.end.time) == (pytest.approx(0.3), pytest.approx(0.3))
    assert r.data["time"][-1] == pytest.approx(0.3) and r.rows == 4
