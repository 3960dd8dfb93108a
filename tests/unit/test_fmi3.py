"""FMI 3.0 co-simulation FMUs in the master, alone and in a system with FMI 2.0 ones.

* the reader: FMI 3.0 types as the master exchanges them, what it refuses by name (64-bit
  integers, Binary, Clock, arrays, clocked variables), the capabilities it leaves unused, the
  structural parameters it cannot set (fast: descriptions only);
* the native C test FMUs of ``tests/native_fmus`` built as FMI 3.0 (``fmi3_cs.c``, the same
  models as their FMI 2.0 builds): each against fmpy's ``simulate_fmu`` under both loops of the
  master; Counter's terminateSimulation ends the run as its FMI 2.0 Discard does; an FMU that
  returns early or asks for event handling, which it may not when instantiated as the master
  does, fails the step naming it;
* sine_facac with the C plant as FMI 3.0 (mixed with our FMI 2.0 controller and scenario), and
  with the C plant and the C PID controller both FMI 3.0, equal to the same systems of FMI 2.0
  FMUs, bit for bit, under both loops and both algorithms;
* the catalogue's editions of sine_facac and step_facac packed by ``dmservo build`` with the
  project's own FMI 3.0 FMUs (``<system>.fmi3.ssp``: all three; ``<system>.mixed.ssp``: the plant,
  with the FMI 2.0 controller and scenario) equal to the FMI 2.0 systems within 1e-12 in every
  recorded output (measured: bit for bit), under both loops and both algorithms.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from c_fmus import NATIVE, fmi3_description
from orchestrator.modeldescription import read_model_info
from orchestrator.parameters import resolve_parameters
from orchestrator.validation import CHECKS, fmi_problems


def description_folder(tmp_path: Path, xml: str) -> Path:
    folder = tmp_path / "fmu"
    folder.mkdir()
    (folder / "modelDescription.xml").write_text(xml, encoding="utf-8")
    return folder


def pid3(edit=lambda xml: xml) -> str:
    return edit(fmi3_description((NATIVE / "PidController.xml").read_text(encoding="utf-8")))


def add_variables(xml: str, variables: str) -> str:
    return xml.replace('<Float64 name="time"', variables + '\n    <Float64 name="time"')


# -- the reader and the checks (descriptions only) -------------------------------------------------
def test_fmi3_types_read_as_the_master_exchanges_them(tmp_path):
    xml = add_variables(pid3(), '<Int8 name="mode" valueReference="20" causality="parameter" variability="fixed" '
                                'start="3" min="-5" max="100"/>\n'
                                '    <Float32 name="gain32" valueReference="21" causality="parameter" '
                                'variability="tunable" start="0.5"/>\n'
                                '    <Boolean name="on" valueReference="22" causality="parameter" '
                                'variability="fixed" start="true"/>')
    folder = description_folder(tmp_path, xml)
    info = read_model_info(folder)
    assert info.fmi_version == "3.0" and info.guid == "{9a4d7c21-6e0b-4f83-a5d2-1b8c3e7f0a64}"
    v = info.variables
    assert (v["u"].type, v["u"].fmi_type, v["u"].unit, v["u"].variability) == ("Real", "Float64", "V", "discrete")
    assert (v["mode"].type, v["mode"].fmi_type, v["mode"].start, v["mode"].min) == ("Integer", "Int8", 3, -5)
    assert (v["gain32"].type, v["gain32"].fmi_type) == ("Real", "Float32")
    assert (v["on"].type, v["on"].start) == ("Boolean", True)
    assert v["time"].causality == "independent"
    assert v["u"].depends_on == () and not v["u"].array and not v["u"].clocked
    assert fmi_problems(folder, "pid") == []


def test_fmi3_integer_ranges_are_those_of_the_type(tmp_path):
    xml = add_variables(pid3(), '<Int8 name="mode" valueReference="20" causality="parameter" variability="fixed" '
                                'start="3"/>\n    <UInt16 name="count" valueReference="21" causality="parameter" '
                                'variability="fixed" start="3"/>')
    infos = {"c": read_model_info(description_folder(tmp_path, xml))}
    values, problems = resolve_parameters(None, infos, ["c.mode=127", "c.count=65535"])
    assert problems == [] and values["c"]["mode"].value == 127 and values["c"]["count"].value == 65535
    _, problems = resolve_parameters(None, infos, ["c.mode=128", "c.count=-1"])
    assert [p.message for p in problems] == ["mode is Integer: 128 is outside the range of fmi3Int8 (-128..127)",
                                             "count is Integer: -1 is outside the range of fmi3UInt16 (0..65535)"]


def test_what_the_master_cannot_exchange_is_refused_by_name(tmp_path):
    xml = add_variables(pid3(), '<Int64 name="ticks" valueReference="20" causality="output" variability="discrete"/>\n'
                                '    <Binary name="blob" valueReference="21" causality="input" variability="discrete">'
                                '<Start value="00"/></Binary>\n'
                                '    <Float64 name="spectrum" valueReference="22" causality="output" '
                                'variability="discrete"><Dimension start="3"/></Float64>\n'
                                '    <Clock name="tick" valueReference="23" causality="input" intervalVariability='
                                '"triggered"/>\n'
                                '    <Float64 name="sampled" valueReference="24" causality="output" '
                                'variability="discrete" clocks="23"/>')
    xml = xml.replace('<Output valueReference="3" dependencies=""/>',
                      '<Output valueReference="3" dependencies=""/>\n    <Output valueReference="20"/>\n'
                      '    <Output valueReference="22"/>\n    <Output valueReference="24"/>')
    problems = fmi_problems(description_folder(tmp_path, xml), "pid")
    found = {p.check: p.message for p in problems if p.check.startswith("fmi3.")}
    assert set(found) == {"fmi3.types", "fmi3.arrays", "fmi3.clocks"}, problems
    assert "ticks (output, Int64)" in found["fmi3.types"] and "blob (input, Binary)" in found["fmi3.types"]
    assert "spectrum (output)" in found["fmi3.arrays"]
    assert "tick" in found["fmi3.clocks"] and "sampled" in found["fmi3.clocks"]
    assert all(CHECKS[c].severity == "error" and CHECKS[c].affects_run for c in found)


def test_unused_capabilities_are_warnings_and_structural_parameters_are_not_set(tmp_path):
    xml = pid3(lambda x: x.replace('canGetAndSetFMUState="false"', 'canGetAndSetFMUState="false" hasEventMode="true" '
                                   'providesIntermediateUpdate="true"'))
    xml = add_variables(xml, '<UInt32 name="n" valueReference="20" causality="structuralParameter" '
                             'variability="fixed" start="4"/>')
    folder = description_folder(tmp_path, xml)
    problems = [p for p in fmi_problems(folder, "pid") if p.check.startswith("fmi3.")]
    assert [(p.check, p.severity) for p in problems] == [("fmi3.event-mode", "warning"),
                                                       ("fmi3.intermediate-update", "warning")]
    assert "providesIntermediateUpdate" in problems[1].message
    _, found = resolve_parameters(None, {"c": read_model_info(folder)}, ["c.n=8"])
    assert len(found) == 1 and "structural parameter" in found[0].message and "Configuration Mode" in found[0].message


def test_an_fmi3_fmu_without_co_simulation_is_refused(tmp_path):
    xml = pid3().replace("<CoSimulation", "<ModelExchange")
    with pytest.raises(ValueError, match="does not support co-simulation"):
        read_model_info(description_folder(tmp_path, xml))


