"""The SSP files: every shipped system validates; broken ones give the documented errors.

The documented messages are in orchestrator/README.md ("Errors").  The FMUs come from the
session's ``built_fmus`` fixture (tests/conftest.py, about a second); nothing here steps a system.
"""
from __future__ import annotations

import sys
import zipfile
from pathlib import Path

import pytest
from lxml import etree

from orchestrator import ArchiveError
from orchestrator.archive import safe_extract
from orchestrator.structure import read_system_structure, schema_problems
from ssp.catalogue import SYSTEMS, system

REPO = Path(__file__).resolve().parents[2]
SSP_SOURCES = REPO / "ssp"


# -- the shipped systems ----------------------------------------------------------------------------
@pytest.mark.parametrize("name", SYSTEMS)
def test_shipped_ssd_validates_against_the_ssp_1_0_schema(name):
    ssd = SSP_SOURCES / name / "SystemStructure.ssd"
    assert schema_problems(etree.parse(str(ssd)), "SystemStructureDescription.xsd", ssd.name) == []
    structure, problems = read_system_structure(ssd)
    assert problems == []
    assert [c.name for c in structure.components] == ["scenario", "controller", "plant"]
    assert [c.source for c in structure.components] == [
        "resources/ServoScenario.fmu", "resources/AcacController.fmu", "resources/DualMotorPlant.fmu"]
    exp = structure.experiment
    entry = system(name)
    assert (exp.start_time, exp.stop_time, exp.step_size) == (0.0, entry.stop_time, entry.base_step)
    # one ParameterSet name everywhere (Ecos), the controller's sample period 10 base steps
    names = {s.name for c in structure.components for s in c.parameter_sets}
    assert names == {name}
    values = {c.name: {p.name: p.value for s in c.parameter_sets for p in s.values} for c in structure.components}
    assert values["controller"]["Ts"] == entry.Ts == pytest.approx(10 * exp.step_size)
    # the SSD carries every value the catalogue sets, read back through the project's SSD reader
    assert values == {element: dict(v) for element, v in entry.parameters.items()}


OMS = "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"


@pytest.mark.parametrize("name", SYSTEMS)
def test_the_system_carries_omsimulators_annotation_with_the_base_step(name):
    # OMSimulator refuses an SSP whose System lacks this annotation (docs/other-tools.md); its step must be
    # the base step the other masters read from the osp: annotation.
    root = etree.parse(str(SSP_SOURCES / name / "SystemStructure.ssd")).getroot()
    ns = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
          "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon", "oms": OMS}
    system = root.find("ssd:System", ns)
    assert etree.QName(system[-1]).localname == "Annotations"  # last, as the schema orders them
    (master,) = system.findall("ssd:Annotations/ssc:Annotation[@type='org.openmodelica']/oms:Annotations/"
                               "oms:SimulationInformation/oms:FixedStepMaster", ns)
    base = root.find("ssd:DefaultExperiment//{*}FixedStepAlgorithm", ns).get("baseStepSize")
    assert float(master.get("stepSize")) == float(base) == 0.001
    assert master.get("description") == "oms-ma"


def test_shipped_ssds_are_what_the_generator_writes():
    sys.path.insert(0, str(SSP_SOURCES))
    try:
        import generate
    finally:
        sys.path.remove(str(SSP_SOURCES))
    assert generate.main(["--check"]) == 0, "run python ssp/generate.py"


# -- archives -------------------------------------------------------------------------------------------
def _zip(path: Path, entries: dict[str, bytes], symlink: str | None = None) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in entries.items():
            zf.writestr(name, data)
        if symlink:
            info = zipfile.ZipInfo(symlink)
            info.external_attr = (0o120777 << 16)
            zf.writestr(info, "/etc/passwd")
    return path


def test_absolute_and_link_entries_are_refused_all_named(tmp_path):
    bad = _zip(tmp_path / "x.ssp", {"/abs.txt": b"x", "C:/win.txt": b"y", "ok.txt": b"z"}, symlink="link")
    with pytest.raises(ArchiveError) as info:
        safe_extract(bad, tmp_path / "out")
    text = str(info.value)
    assert "'/abs.txt' is an absolute path" in text and "'C:/win.txt' is an absolute path" in text
    assert "'link' is a symbolic link" in text and "ok.txt" not in text
    assert not (tmp_path / "out").exists()


def test_archive_sizes_are_bounded(tmp_path):
    bomb = _zip(tmp_path / "b.ssp", {"big.bin": b"\0" * 1_000_000})
    with pytest.raises(ArchiveError, match="more than the allowed 1000"):
        safe_extract(bomb, tmp_path / "out", max_bytes=1000)
    junk = tmp_path / "c.ssp"
    junk.write_bytes(b"no zip")
    with pytest.raises(ArchiveError, match="not a zip archive"):
        safe_extract(junk, tmp_path / "out2")


