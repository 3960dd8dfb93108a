"""What a partner's tool reads about the project before running anything: one version, the licence,
the copyright and each FMU's DefaultExperiment, the same in pyproject, the package and every FMU.

The values live once, in ``fmus/common/metadata.py`` (shipped inside the FMUs, read by pyproject
without importing it); the cross-check cases take their settings from the DefaultExperiments.
"""
from __future__ import annotations

import importlib.metadata
import tomllib
from pathlib import Path

import dmservo
from dmservo.build.crosscheck import CASES
from fmus.common import metadata

ROOT = Path(__file__).resolve().parents[2]


def test_the_version_is_one():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "version" not in project["project"] and "version" in project["project"]["dynamic"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "fmus.common.metadata.VERSION"}
    assert dmservo.__version__ == metadata.VERSION == importlib.metadata.version("dmservo")


def test_the_licence_is_stated_where_a_partner_looks():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["license"] == {"text": metadata.LICENSE} and metadata.LICENSE == "MIT"
    assert "License :: OSI Approved :: MIT License" in project["classifiers"]
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License\n") and metadata.COPYRIGHT in text
    assert "Permission is hereby granted, free of charge" in text
    installed = importlib.metadata.metadata("dmservo")
    assert installed["License"] == "MIT" and "License :: OSI Approved :: MIT License" in installed.get_all("Classifier")


def test_the_cross_check_cases_are_the_default_experiments():
    from fmus.plant.integrator import DEFAULT_TOLERANCES

    for model, (start, stop, step, tolerance) in metadata.DEFAULT_EXPERIMENTS.items():
        case = CASES[model]
        assert (case.start_time, case.stop_time, case.step_size, case.rel_tol) == (start, stop, step, tolerance)
    # the plant's: the tolerance it integrates with; the controller's step: its sample period
    assert metadata.DEFAULT_EXPERIMENTS["DualMotorPlant"][3] == DEFAULT_TOLERANCES.rtol
    from fmus.controller.law import AcacParameters

    assert metadata.DEFAULT_EXPERIMENTS["AcacController"][2] == AcacParameters().Ts


