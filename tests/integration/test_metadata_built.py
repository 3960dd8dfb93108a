"""What a partner's tool reads about the project before running anything: one version, the licence,
the copyright and each FMU's DefaultExperiment, the same in pyproject, the package and every FMU.

On the built FMUs; the tests that build nothing are in ``tests/unit/test_metadata.py``.
"""
from __future__ import annotations

import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest

from fmus.common import metadata

MODELS = ("DualMotorPlant", "AcacController", "ServoScenario")


def _description(fmu: Path) -> ET.Element:
    with zipfile.ZipFile(fmu) as z:
        return ET.fromstring(z.read("modelDescription.xml"))


@pytest.mark.parametrize("model", MODELS)
def test_every_fmu_states_the_version_licence_and_default_experiment(built_fmus, model):
    md = _description(built_fmus[model])
    assert md.get("version") == metadata.VERSION  # AcacController had none
    assert md.get("license") == metadata.LICENSE and md.get("copyright") == metadata.COPYRIGHT
    assert md.get("author") == metadata.AUTHOR
    experiment = md.find("DefaultExperiment")
    assert experiment is not None
    got = tuple(float(experiment.get(k)) for k in ("startTime", "stopTime", "stepSize", "tolerance"))
    assert got == metadata.DEFAULT_EXPERIMENTS[model]
