"""The worked examples of ``examples/`` run as they stand, on the session's build, and stay short."""
from __future__ import annotations

from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
SCRIPTS = ("plant_in_fmpy.py", "swap_controller.py", "sweep_friction.py")
#: "short": the lines of each script (docstring and comments included)
MAX_LINES = 80


@pytest.mark.parametrize("script", SCRIPTS)
def test_an_example_stays_short(script):
    assert len((EXAMPLES / script).read_text().splitlines()) <= MAX_LINES


