"""Shared fixtures: the project's FMUs built once per test session into a temporary folder."""
from __future__ import annotations

from pathlib import Path

import pytest

from fmu_harness import HAVE_NATIVE_WRAPPER


@pytest.fixture(scope="session")
def built_fmus(tmp_path_factory) -> dict[str, Path]:
    """{model identifier: path} of every FMU, built by ``dmservo build`` into a temporary folder."""
    from dmservo.build import build_all

    out = tmp_path_factory.mktemp("build")
    paths = build_all(out, stock_binary=not HAVE_NATIVE_WRAPPER)
    return {p.stem: p for p in paths if p.suffix == ".fmu"}
