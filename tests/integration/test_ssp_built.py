"""The SSP files: every shipped system validates; broken ones give the documented errors.

On the built FMUs; the tests that build nothing are in ``tests/unit/test_ssp.py``.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from test_ssp import _zip  # noqa: F401 (fixtures)

from fmu_harness import HAVE_NATIVE_WRAPPER
from orchestrator import ArchiveError, SystemStructureError, simulate, system_problems
from orchestrator.archive import safe_extract
from orchestrator.errors import errors_of
from ssp.catalogue import SYSTEMS

# pythonfmu's stock binary aborts a process that loaded two of its FMUs, at exit (measured)
runs_fmus = pytest.mark.skipif(not HAVE_NATIVE_WRAPPER, reason="runs FMUs: needs the project's native FMI wrapper")


@pytest.fixture(scope="module")
def ssp_dir(built_fmus) -> Path:
    return next(iter(built_fmus.values())).parent.parent / "ssp"


def unpacked(ssp_dir: Path, tmp_path: Path, name: str = "sine_facac") -> Path:
    folder = tmp_path / name
    safe_extract(ssp_dir / f"{name}.ssp", folder)
    return folder


def edit(folder: Path, old: str, new: str, count: int = 1) -> None:
    ssd = folder / "SystemStructure.ssd"
    text = ssd.read_text()
    assert text.count(old) >= count, f"{old!r} not in the SSD"
    ssd.write_text(text.replace(old, new, count))


def problems_of(path) -> str:
    with pytest.raises(SystemStructureError) as info:
        simulate(path, stop_time=0.01)
    return str(info.value)


def dmservo(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dmservo.cli", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("name", SYSTEMS)
def test_built_ssp_has_no_problem(ssp_dir, name):
    assert system_problems(ssp_dir / f"{name}.ssp") == []


def test_validate_command_exits_with_the_problem_count(ssp_dir, built_fmus, tmp_path):
    r = dmservo("validate", str(ssp_dir / "sine_facac.ssp"))
    assert r.returncode == 0, r.stdout + r.stderr
    assert dmservo("validate", str(built_fmus["ServoScenario"])).returncode == 0
    folder = unpacked(ssp_dir, tmp_path)
    edit(folder, 'endConnector="theta_m"', 'endConnector="theta_x"')
    edit(folder, '<ssv:Real value="0.01"/>', '<ssv:Real value="abc"/>')
    r = dmservo("validate", str(folder))
    assert r.returncode == len([line for line in r.stdout.splitlines() if line.startswith("error:")]) == 2, r.stdout
    assert "unknown connector 'theta_x'" in r.stdout and "'abc'" in r.stdout
    assert "Traceback" not in r.stderr


# -- broken systems -----------------------------------------------------------------------------------
def test_malformed_ssd_is_reported_with_its_line(ssp_dir, tmp_path):
    folder = unpacked(ssp_dir, tmp_path)
    edit(folder, "<ssd:Connections>", "<ssd:Connections><oops>")
    text = problems_of(folder)
    assert "not well-formed XML" in text and "SystemStructure.ssd:" in text


def test_schema_violation_is_reported(ssp_dir, tmp_path):
    folder = unpacked(ssp_dir, tmp_path)
    edit(folder, 'kind="output"', 'kind="sideways"')
    text = problems_of(folder)
    assert "schema SystemStructureDescription.xsd" in text and "sideways" in text


def test_missing_fmu_is_named(ssp_dir, tmp_path):
    folder = unpacked(ssp_dir, tmp_path)
    (folder / "resources" / "DualMotorPlant.fmu").unlink()
    text = problems_of(folder)
    assert "component 'plant': FMU 'resources/DualMotorPlant.fmu' is missing from the SSP" in text


def test_unknown_connector_in_a_connection(ssp_dir, tmp_path):
    folder = unpacked(ssp_dir, tmp_path)
    edit(folder, 'startConnector="theta_m" endElement="controller"', 'startConnector="theta_mm" endElement="controller"')
    assert "unknown connector 'theta_mm': component 'plant' declares u, T_d, theta_m" in problems_of(folder)


def test_connector_that_is_no_fmu_variable(ssp_dir, tmp_path):
    folder = unpacked(ssp_dir, tmp_path)
    edit(folder, '<ssd:Connector name="omega_m" kind="output">', '<ssd:Connector name="omega_load" kind="output">')
    assert "unknown variable: the FMU DualMotorPlant has no variable 'omega_load'" in problems_of(folder)


def test_type_mismatch_between_connector_and_fmu_variable(ssp_dir, tmp_path):
    folder = unpacked(ssp_dir, tmp_path)
    # the plant's input u: declared Integer, the FMU has a Real
    text = (folder / "SystemStructure.ssd").read_text()
    plant = text.index('name="plant"')
    i = text.index('<ssc:Real unit="V"/>', plant)
    (folder / "SystemStructure.ssd").write_text(text[:i] + "<ssc:Integer/>" + text[i + len('<ssc:Real unit="V"/>'):])
    text = problems_of(folder)
    assert "connector plant.u: type mismatch: the connector is Integer, the FMU variable is Real" in text
    assert "connection controller.u -> plant.u: type mismatch: controller.u is Real, plant.u is Integer" in text


def test_units_that_differ_on_a_connection(ssp_dir, tmp_path):
    folder = unpacked(ssp_dir, tmp_path)
    edit(folder, '<ssd:Connector name="theta_ref" kind="input">\n            <ssc:Real unit="rad"/>',
         '<ssd:Connector name="theta_ref" kind="input">\n            <ssc:Real unit="V"/>')
    text = problems_of(folder)
    assert "units differ: scenario.theta_ref is in 'rad', controller.theta_ref in 'V'" in text
    assert "unit mismatch: the connector says 'V', the FMU variable 'rad'" in text


def test_causality_mismatch_and_input_driven_twice_all_at_once(ssp_dir, tmp_path):
    folder = unpacked(ssp_dir, tmp_path)
    edit(folder, '<ssd:Connection startElement="scenario" startConnector="T_d" endElement="plant" endConnector="T_d"/>',
         '<ssd:Connection startElement="scenario" startConnector="T_d" endElement="plant" endConnector="T_d"/>\n'
         '      <ssd:Connection startElement="scenario" startConnector="theta_ref" endElement="plant" endConnector="u"/>\n'
         '      <ssd:Connection startElement="controller" startConnector="theta_m" endElement="plant" endConnector="T_d"/>')
    with pytest.raises(SystemStructureError) as info:
        simulate(folder, stop_time=0.01)
    text = str(info.value)
    assert "input plant.u is driven twice: also by controller.u" in text
    assert "causality mismatch: the start controller.theta_m is an input" in text
    assert "units differ: scenario.theta_ref is in 'rad', plant.u in 'V'" in text
    assert len(errors_of(info.value.problems)) == 3


@runs_fmus
def test_unconnected_input_is_a_warning_and_its_start_value_is_used(ssp_dir, tmp_path):
    folder = unpacked(ssp_dir, tmp_path)
    edit(folder, '<ssd:Connection startElement="scenario" startConnector="T_d" endElement="plant" endConnector="T_d"/>', "")
    problems = system_problems(folder)
    assert [p.severity for p in problems] == ["warning"]
    assert "input T_d is not connected: its start value 0.0 is used" in str(problems[0])
    assert "fmpy's SSP runner fails" in str(problems[0])
    r = simulate(folder, stop_time=0.01)
    assert r.rows == 11


def test_parameter_binding_to_an_unknown_variable(ssp_dir, tmp_path):
    folder = unpacked(ssp_dir, tmp_path)
    edit(folder, '<ssv:Parameter name="Ts">', '<ssv:Parameter name="T_s">')
    assert "component 'controller' has no variable 'T_s'" in problems_of(folder)


@runs_fmus
def test_ssv_file_binding_is_read(ssp_dir, tmp_path):
    folder = unpacked(ssp_dir, tmp_path)
    (folder / "plant.ssv").write_text(
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
        'version="1.0" name="sine_facac"><ssv:Parameters>'
        '<ssv:Parameter name="alpha"><ssv:Real value="0.25"/></ssv:Parameter>'
        '</ssv:Parameters></ssv:ParameterSet>\n')
    edit(folder, "        </ssd:Connectors>\n      </ssd:Component>\n    </ssd:Elements>",
         "        </ssd:Connectors>\n        <ssd:ParameterBindings>"
         '<ssd:ParameterBinding source="plant.ssv"/></ssd:ParameterBindings>\n      </ssd:Component>\n    </ssd:Elements>')
    assert system_problems(folder) == []
    r = simulate(folder, stop_time=0.01, parameters=["plant.b_m=1.5"])
    assert r.parameters["plant"]["alpha"].value == 0.25 and "plant.ssv" in r.parameters["plant"]["alpha"].origin
    assert r.parameters["plant"]["b_m"].origin == "command line"


def test_archive_with_a_dotdot_entry_is_refused(ssp_dir, tmp_path):
    good = zipfile.ZipFile(ssp_dir / "sine_facac.ssp")
    entries = {i.filename: good.read(i) for i in good.infolist()}
    entries["../evil.txt"] = b"x"
    bad = _zip(tmp_path / "evil.ssp", entries)
    with pytest.raises(ArchiveError, match=r"refused entry: '../evil.txt' leaves the extraction folder"):
        simulate(bad)
    assert not (tmp_path.parent / "evil.txt").exists()
    r = dmservo("simulate", str(bad), "--output-file", str(tmp_path / "r.csv"))
    assert r.returncode == 1 and "'../evil.txt' leaves the extraction folder" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "r.csv").exists()
    r = dmservo("validate", str(bad))
    assert r.returncode == 1 and "../evil.txt" in r.stdout


@runs_fmus
def test_temporary_folders_are_removed_also_on_failure(ssp_dir, tmp_path, monkeypatch):
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    folder = unpacked(ssp_dir, tmp_path / "src")
    edit(folder, 'endConnector="theta_m"', 'endConnector="nope"')
    shutil.make_archive(str(tmp_path / "broken"), "zip", folder)
    with pytest.raises(SystemStructureError):
        simulate(tmp_path / "broken.zip")
    simulate(ssp_dir / "sine_facac.ssp", stop_time=0.01)
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith("dmservo_")]
    assert leftovers == []


@runs_fmus
def test_osp_step_size_hint_decimates_the_component(ssp_dir, tmp_path):
    folder = unpacked(ssp_dir, tmp_path)
    # the libcosim annotation on the controller: a 10 ms step, 10 base steps of 1 ms
    hint = ('        <ssd:Annotations><ssc:Annotation type="com.opensimulationplatform">'
            '<osp:StepSizeHint value="0.01"/></ssc:Annotation></ssd:Annotations>\n')
    text = (folder / "SystemStructure.ssd").read_text()
    i = text.index('name="controller"')
    j = text.index("      </ssd:Component>", i)
    (folder / "SystemStructure.ssd").write_text(text[:j] + hint + text[j:])
    assert system_problems(folder) == []
    decimated = simulate(folder, stop_time=0.5)
    assert decimated.decimation == {"controller": 10}
    plain = simulate(ssp_dir / "sine_facac.ssp", stop_time=0.5)
    # the controller samples every 10 ms either way: the same loop, bit for bit
    for name in ("controller.u", "plant.theta_m"):
        assert (decimated.data[name] == plain.data[name]).all()
    with pytest.raises(ValueError, match="whole multiple"):
        simulate(folder, stop_time=0.5, step_size=0.003)
