"""FMUs that behave as the Modelica Association's Reference-FMUs do, through ``dmservo simulate``
and against fmpy's ``simulate_fmu``: C FMUs of ``tests/native_fmus`` (built by gcc, ``c_fmus.py``).

* ``Counter`` ends the simulation at 9 s (fmi2Discard with fmi2Terminated), as Stair does;
* ``DirectFeedthrough`` passes every FMI 2.0 type through at once, its ModelStructure says so, its
  DefaultExperiment has no step (as Feedthrough); variants of its description: a flawed
  ModelStructure (Feedthrough v0.0.39's), and no variable communication step;
* ``VanDerPolOscillator``'s states are outputs with ``initial="exact"`` (as VanDerPol).

The Reference-FMUs themselves were run outside CI: ``docs/other-tools.md``.
"""
from __future__ import annotations

import csv
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from c_fmus import build_c_fmu
from fmu_harness import HAVE_NATIVE_WRAPPER
from orchestrator import simulate, simulate_fmu, system_problems
from orchestrator.errors import SystemStructureError, errors_of

pytestmark = pytest.mark.integration

#: |dmservo - fmpy| allowed: fmpy adds its communication points up in floats (t_n = start +
#: n * interval), the master counts nanoseconds; the steps differ in the last bits
ATOL = 1e-12

OUTPUTS = ("real_continuous_out", "real_discrete_out", "integer_out", "boolean_out", "enumeration_out")


def fixed_step(xml: str) -> str:
    return xml.replace('canHandleVariableCommunicationStepSize="true"', 'canHandleVariableCommunicationStepSize="false"')


def flawed(xml: str) -> str:
    """Feedthrough v0.0.39's flaw: an output with two dependencies and one dependenciesKind."""
    return xml.replace('<Unknown index="8" dependencies="7" dependenciesKind="constant"/>',
                       '<Unknown index="8" dependencies="7 9" dependenciesKind="constant"/>')


@pytest.fixture(scope="module")
def fmus(tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("foreign")
    built = {m: build_c_fmu(m, out) for m in ("Counter", "DirectFeedthrough", "VanDerPolOscillator")}
    built["FixedStep"] = build_c_fmu("DirectFeedthrough", out, fixed_step, "DirectFeedthroughFixedStep")
    built["Flawed"] = build_c_fmu("DirectFeedthrough", out, flawed, "DirectFeedthroughFlawed")
    return built


def dmservo(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dmservo.cli", *args], capture_output=True, text=True, timeout=300)


def read_csv(path: Path) -> dict[str, list[str]]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return {name: [r[i] for r in rows[1:]] for i, name in enumerate(rows[0])}


def fmpy_run(fmu: Path, **kw):
    from fmpy import simulate_fmu as fmpy_simulate

    return fmpy_simulate(str(fmu), **kw)


def jump_input(path: Path, string: bool = False) -> Path:
    """Every input of DirectFeedthrough stepping at 0.25 s (a time given twice: off the 0.1 s grid),
    the discrete ones changing again at 0.5 s."""
    header = ["time", "real_continuous_in", "real_discrete_in", "integer_in", "boolean_in", "enumeration_in"]
    rows = [[0.0, 0.0, 0.0, 0, 0, 1], [0.25, 0.0, 0.0, 0, 0, 1], [0.25, 1.0, 1.5, 3, 1, 2], [0.5, 2.0, -2.5, 7, 0, 1],
            [1.0, 3.0, -2.5, 7, 0, 1]]
    if string:
        header.append("string_in")
        for r, text in zip(rows, ["Set me!", "Set me!", "a, b", "c", "c"]):
            r.append(text)
    with open(path, "w", newline="") as f:
        csv.writer(f).writerows([header, *rows])
    return path


def fmpy_input(path: Path) -> np.ndarray:
    """The numeric columns of an input file as fmpy takes them (a structured array)."""
    table = read_csv(path)
    types = {"time": float, "real_continuous_in": float, "real_discrete_in": float, "integer_in": np.int32,
             "boolean_in": np.bool_, "enumeration_in": np.int32}
    return np.array(list(zip(*(np.asarray(table[n], float).astype(t) for n, t in types.items()))),
                    dtype=[(n, t) for n, t in types.items()])


def write_ssp(folder: Path, fmus: dict[str, Path], connections: list[tuple[str, str]],
              parameters: dict[str, dict[str, float]] | None = None, stop: float = 10.0, step: float = 0.2) -> Path:
    """An unpacked SSP of ``fmus`` ({component: FMU}) with every input and output a connector
    (but Enumerations, which SSP 1.0 would have declared in the SSD)."""
    from fmpy import read_model_description

    (folder / "resources").mkdir(parents=True)
    elements = []
    for name, fmu in fmus.items():
        shutil.copy(fmu, folder / "resources" / fmu.name)
        md = read_model_description(str(fmu))
        connectors = "".join(
            f'<ssd:Connector name="{v.name}" kind="{v.causality}"><ssc:{v.type}/></ssd:Connector>'
            for v in md.modelVariables if v.causality in ("input", "output") and v.type != "Enumeration")
        values = "".join(f'<ssv:Parameter name="{k}"><ssv:Real value="{v!r}"/></ssv:Parameter>'
                         for k, v in (parameters or {}).get(name, {}).items())
        bindings = (f'<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues><ssv:ParameterSet version="1.0" '
                    f'name="set"><ssv:Parameters>{values}</ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues>'
                    f'</ssd:ParameterBinding></ssd:ParameterBindings>') if values else ""
        elements.append(f'<ssd:Component name="{name}" type="application/x-fmu-sharedlibrary" '
                        f'source="resources/{fmu.name}"><ssd:Connectors>{connectors}</ssd:Connectors>{bindings}'
                        f'</ssd:Component>')
    links = "".join(f'<ssd:Connection startElement="{a.split(".")[0]}" startConnector="{a.split(".", 1)[1]}" '
                    f'endElement="{b.split(".")[0]}" endConnector="{b.split(".", 1)[1]}"/>' for a, b in connections)
    (folder / "SystemStructure.ssd").write_text(
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
        'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" '
        'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
        'xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations" version="1.0" name="foreign">'
        f'<ssd:System name="foreign"><ssd:Elements>{"".join(elements)}</ssd:Elements>'
        f'{f"<ssd:Connections>{links}</ssd:Connections>" if links else ""}</ssd:System>'
        f'<ssd:DefaultExperiment startTime="0" stopTime="{stop!r}"><ssd:Annotations>'
        '<ssc:Annotation type="com.opensimulationplatform"><osp:Algorithm>'
        f'<osp:FixedStepAlgorithm baseStepSize="{step!r}"/></osp:Algorithm></ssc:Annotation></ssd:Annotations>'
        '</ssd:DefaultExperiment></ssd:SystemStructureDescription>\n')
    return folder


# -- a legal end: Counter (Stair) ----------------------------------------------------------------------
def test_the_counter_stops_at_9_s_with_every_row_and_exit_0_as_in_fmpy(fmus, tmp_path):
    out = tmp_path / "counter.csv"
    r = dmservo("simulate", str(fmus["Counter"]), "--output-file", str(out))
    assert r.returncode == 0, r.stderr
    assert ("component 'Counter' ended the simulation at t = 9.0 s (fmi2DoStep returned Discard with fmi2Terminated "
            "true)") in r.stderr
    ours = read_csv(out)
    theirs = fmpy_run(fmus["Counter"])
    assert len(ours["time"]) == len(theirs) == 46 and ours["time"][-1] == "9.0"
    np.testing.assert_allclose(np.asarray(ours["time"], float), theirs["time"], rtol=0, atol=ATOL)
    assert [int(v) for v in ours["counter"]] == list(theirs["counter"]) and ours["counter"][-1] == "10"


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_the_counter_ends_a_system_under_every_algorithm(fmus, tmp_path, algorithm):
    folder = write_ssp(tmp_path / "s", {"counter": fmus["Counter"], "through": fmus["DirectFeedthrough"]},
                       [("counter.counter", "through.integer_in")])
    r = simulate(folder, algorithm=algorithm, record=["counter.counter", "through.integer_out"])
    assert r.end is not None and (r.end.component, r.end.time) == ("counter", 9.0)
    assert r.rows == 46 and r.data["time"][-1] == 9.0 and r.data["counter.counter"][-1] == 10
    counter, through = r.data["counter.counter"], r.data["through.integer_out"]
    if algorithm == "jacobi":  # one step late, as Jacobi always is
        assert np.array_equal(through[2:], counter[1:-1])
    else:
        assert np.array_equal(through[1:], counter[1:])


# -- direct feedthrough of every type, no DefaultExperiment step: DirectFeedthrough (Feedthrough) ---------
def test_every_type_passes_through_as_in_fmpy_and_the_off_grid_jump_arrives_at_0_3_s(fmus, tmp_path):
    inputs = jump_input(tmp_path / "in.csv")
    out = tmp_path / "through.csv"
    r = dmservo("simulate", str(fmus["DirectFeedthrough"]), "--input-file", str(inputs), "--step-size", "0.1",
                "--stop-time", "1", "--output-file", str(out))
    assert r.returncode == 0, r.stderr
    ours = read_csv(out)
    theirs = fmpy_run(fmus["DirectFeedthrough"], input=fmpy_input(inputs), output_interval=0.1, stop_time=1.0)
    # a communication point at the jump (the FMU takes variable steps), with a row, as fmpy
    assert ours["time"][:5] == ["0.0", "0.1", "0.2", "0.25", "0.3"] and len(theirs) == len(ours["time"]) == 12
    np.testing.assert_allclose(np.asarray(ours["time"], float), theirs["time"], rtol=0, atol=ATOL)
    for name in OUTPUTS:
        np.testing.assert_allclose(np.asarray(ours[name], float), theirs[name].astype(float), rtol=0, atol=ATOL,
                                   err_msg=name)
    at_03 = ours["time"].index("0.3")
    assert ours["real_continuous_out"][at_03] == "1.0" and theirs["real_continuous_out"][4] == 1.0


def test_a_string_input_passes_through_and_its_changes_are_communication_points(fmus, tmp_path):
    r = simulate_fmu(fmus["DirectFeedthrough"], input_file=jump_input(tmp_path / "in.csv", string=True),
                     step_size=0.2, stop_time=1.0, record=["string_out", "integer_out"])
    d = r.data
    assert list(d["time"]) == pytest.approx([0, .2, .25, .4, .5, .6, .8, 1.0])
    # a row holds the outputs after the step that ended there: the input of that step
    assert list(d["string_out"]) == ["Set me!", "Set me!", "Set me!", "a, b", "a, b", "c", "c", "c"]


def test_no_default_experiment_step_means_fmpys_step(fmus):
    ours = simulate_fmu(fmus["DirectFeedthrough"], parameters=["real_continuous_in=2.5", "string_in=held"]).data
    theirs = fmpy_run(fmus["DirectFeedthrough"], start_values={"real_continuous_in": 2.5, "string_in": "held"})
    assert len(ours) == len(theirs) == 501  # stopTime 2 s, no stepSize: fmpy's 4 ms
    np.testing.assert_allclose(ours["time"], theirs["time"], rtol=0, atol=ATOL)
    assert (ours["real_continuous_out"] == 2.5).all() and set(ours["string_out"]) == {"held"}  # fmpy records no String
    assert (theirs["real_continuous_out"] == 2.5).all()


def test_a_shorter_last_step_where_the_fmu_can_take_one_else_the_nearest_stop_times(fmus, tmp_path):
    ours = simulate_fmu(fmus["DirectFeedthrough"], input_file=jump_input(tmp_path / "in.csv"), step_size=0.1,
                        stop_time=1.05).data
    theirs = fmpy_run(fmus["DirectFeedthrough"], input=fmpy_input(tmp_path / "in.csv"), output_interval=0.1,
                      stop_time=1.05)
    assert ours["time"][-1] == 1.05 and len(ours) == len(theirs)
    np.testing.assert_allclose(ours["real_continuous_out"], theirs["real_continuous_out"], rtol=0, atol=ATOL)
    r = dmservo("simulate", str(fmus["FixedStep"]), "--step-size", "0.1", "--stop-time", "1.05",
                "--output-file", str(tmp_path / "x.csv"))
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert ("DirectFeedthrough cannot take a shorter last step (its canHandleVariableCommunicationStepSize is false): "
            "the nearest valid stop times are 1.0 s and 1.1 s") in r.stderr


def test_a_change_between_steps_of_a_fixed_step_fmu_is_said_and_arrives_at_the_next_point(fmus, tmp_path):
    inputs = jump_input(tmp_path / "in.csv")
    out = tmp_path / "fixed.csv"
    r = dmservo("simulate", str(fmus["FixedStep"]), "--input-file", str(inputs), "--step-size", "0.1",
                "--stop-time", "1", "--output-file", str(out))
    assert r.returncode == 0, r.stderr
    assert ("the inputs change at t = 0.25 s, between communication points, and DirectFeedthrough cannot take a "
            "variable step (canHandleVariableCommunicationStepSize is false): it gets the new value at t = 0.3 s"
            ) in r.stderr
    ours = read_csv(out)
    theirs = fmpy_run(fmus["FixedStep"], input=fmpy_input(inputs), output_interval=0.1, stop_time=1.0)
    assert "0.25" not in ours["time"] and len(ours["time"]) == len(theirs) == 11
    for name in OUTPUTS:
        np.testing.assert_allclose(np.asarray(ours[name], float), theirs[name].astype(float), rtol=0, atol=ATOL)


# -- a flawed ModelStructure: validate and simulate agree ---------------------------------------------------
def test_validate_and_simulate_agree_on_the_flawed_modelstructure_alone_and_in_an_ssp(fmus, tmp_path):
    fmu = fmus["Flawed"]
    folder = write_ssp(tmp_path / "s", {"through": fmu}, [], stop=1.0, step=0.1)
    for path in (fmu, folder):
        v = dmservo("validate", str(path))
        assert v.returncode == 2, v.stdout + v.stderr  # Outputs and InitialUnknowns, as fmpy finds them
        flaw = [line for line in v.stdout.splitlines() if line.startswith("error:")]
        assert len(flaw) == 2 and all("dependencies and dependenciesKind" in line and
                                      "[fmi.model-structure: does not affect the run; --accept-flawed-fmu runs it]"
                                      in line for line in flaw), v.stdout
        s = dmservo("simulate", str(path), "--output-file", str(tmp_path / "r.csv"))
        assert s.returncode == 1 and all(line in s.stderr for line in flaw), s.stderr
        assert not (tmp_path / "r.csv").exists()
        s = dmservo("simulate", str(path), "--accept-flawed-fmu", "--output-file", str(tmp_path / "r.csv"))
        assert s.returncode == 0, s.stderr
        assert s.stderr.count("accepted (--accept-flawed-fmu): error:") == 2, s.stderr
        (tmp_path / "r.csv").unlink()
    assert len(errors_of(system_problems(folder))) == 2
    with pytest.raises(SystemStructureError, match="dependenciesKind"):
        simulate(folder)
    assert simulate(folder, accept_flawed_fmu=True).rows == 11


# -- an initial="exact" state: VanDerPolOscillator (VanDerPol) ------------------------------------------------
def test_an_initial_exact_output_is_settable_alone_and_in_an_ssp(fmus, tmp_path):
    fmu = fmus["VanDerPolOscillator"]
    alone = simulate_fmu(fmu, parameters=["x0=1.5"]).data
    theirs = fmpy_run(fmu, start_values={"x0": 1.5})
    assert alone["x0"][0] == 1.5 and len(alone) == len(theirs) == 201
    for name in ("x0", "x1"):
        np.testing.assert_allclose(alone[name], theirs[name], rtol=0, atol=ATOL)
    folder = write_ssp(tmp_path / "s", {"osc": fmu}, [], parameters={"osc": {"x0": 1.5}}, stop=20.0, step=0.1)
    assert system_problems(folder) == []
    in_ssp = simulate(folder).data
    assert np.array_equal(in_ssp["osc.x0"], alone["x0"]) and np.array_equal(in_ssp["osc.x1"], alone["x1"])
    assert simulate(folder, parameters=["osc.x1=0.5"]).data["osc.x1"][0] == 0.5
    # a calculated output is not settable: validate and simulate say why, alike
    through = write_ssp(tmp_path / "t", {"f": fmus["DirectFeedthrough"]}, [], stop=1.0, step=0.1)
    why = 'real_continuous_out (output, initial="calculated") cannot be set: FMI 2.0 lets a master set inputs'
    [refused] = errors_of(system_problems(through, ["f.real_continuous_out=1"]))
    assert why in str(refused)
    with pytest.raises(SystemStructureError, match=r"cannot be set: FMI 2.0"):
        simulate(through, parameters=["f.real_continuous_out=1"])


# -- a feedthrough between the paper's controller and plant -----------------------------------------------
@pytest.mark.skipif(not HAVE_NATIVE_WRAPPER, reason="runs the project's FMUs: needs its native FMI wrapper")
def test_a_feedthrough_between_controller_and_plant_changes_nothing_under_gauss_seidel(built_fmus, fmus, tmp_path):
    from lxml import etree

    from orchestrator.archive import safe_extract

    ssp = next(iter(built_fmus.values())).parent.parent / "ssp" / "sine_facac.ssp"
    folder = tmp_path / "with_feedthrough"
    safe_extract(ssp, folder)
    shutil.copy(fmus["DirectFeedthrough"], folder / "resources")
    ssd = "{http://ssp-standard.org/SSP1/SystemStructureDescription}"
    tree = etree.parse(str(folder / "SystemStructure.ssd"))
    elements = tree.find(f"{ssd}System/{ssd}Elements")
    controller = next(c for c in elements if c.get("name") == "controller")
    controller.addnext(etree.fromstring(
        f'<ssd:Component xmlns:ssd="{ssd[1:-1]}" xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" '
        'name="feedthrough" type="application/x-fmu-sharedlibrary" source="resources/DirectFeedthrough.fmu">'
        '<ssd:Connectors><ssd:Connector name="real_continuous_in" kind="input"><ssc:Real/></ssd:Connector>'
        '<ssd:Connector name="real_continuous_out" kind="output"><ssc:Real/></ssd:Connector></ssd:Connectors>'
        '</ssd:Component>'))
    link = next(c for c in tree.iter(f"{ssd}Connection") if c.get("startConnector") == "u")
    link.set("endElement", "feedthrough")
    link.set("endConnector", "real_continuous_in")
    link.addnext(etree.Element(f"{ssd}Connection", startElement="feedthrough", startConnector="real_continuous_out",
                               endElement="plant", endConnector="u"))
    tree.write(str(folder / "SystemStructure.ssd"), xml_declaration=True, encoding="UTF-8")

    record = ["plant.theta_m", "controller.u"]
    plain = simulate(ssp, record=record)
    through = simulate(folder, record=record)
    assert through.order == ["scenario", "controller", "feedthrough", "plant"]
    worst = float(np.abs(through.data["plant.theta_m"] - plain.data["plant.theta_m"]).max())
    print(f"sine_facac with a feedthrough between controller and plant: max |d theta_m| = {worst:.3g} rad")
    assert worst <= 1e-12
    np.testing.assert_allclose(through.data["controller.u"], plain.data["controller.u"], rtol=0, atol=1e-9)


def test_the_projects_systems_declare_no_feedthrough_and_keep_their_order(built_fmus):
    from types import SimpleNamespace

    from orchestrator import Link
    from orchestrator.algorithms import coupling
    from orchestrator.system import open_system
    from ssp.catalogue import SYSTEMS, editions

    ssps = sorted((next(iter(built_fmus.values())).parent.parent / "ssp").glob("*.ssp"))
    assert len(ssps) == len(SYSTEMS) + len(editions())  # with the FMI 3.0 and mixed editions
    for ssp in ssps:
        with open_system(ssp) as system:
            components = [SimpleNamespace(name=c.name, variables=system.infos[c.name].variables)
                          for c in system.structure.components]
            links = [Link(c.start_element, c.start_connector, c.end_element, c.end_connector)
                     for c in system.structure.connections]
            order, feedthrough = coupling(components, links, "gauss-seidel")
        assert feedthrough == {} and order == ["scenario", "controller", "plant"], ssp.name
