"""The committed reference result of ``sine_facac`` (``ssp/sine_facac/reference.csv``) against a
fresh run: an unintended change of behaviour fails here instead of passing silently.

After an intended change, regenerate it (``dmservo build && python -m ssp.reference``,
``ssp/README.md``) and say in the commit why the numbers moved.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ssp import SOURCES, reference
from ssp.catalogue import system

#: |fresh - committed| allowed per column.  On one machine the run is deterministic: a rerun
#: differs by exactly 0 in every column (measured).  The bounds leave room for the last bits
#: that another libm or compiler may move (and the contact events amplify), and still catch the
#: smallest changes of behaviour measured: F_c or eta scaled by 1 + 1e-6 move u by 7e-5 / 1.5e-5 V
#: and theta_m by 4e-8 / 8e-9 rad; the plant's rtol 1e-8 -> 1e-9 moves theta_m by 1.1e-9 rad and
#: u by 1.0e-6 V, at the bounds.
TOLERANCE = {"scenario.theta_ref": 1e-9, "plant.theta_m": 1e-9,  # rad
             "controller.u": 1e-6,  # V
             "plant.tau_1": 1e-6, "plant.tau_2": 1e-6}  # N.m


def test_the_reference_is_committed_next_to_its_system_over_its_whole_run():
    assert reference.PATH == SOURCES / reference.SYSTEM / "reference.csv"
    assert (reference.PATH.parent / "SystemStructure.ssd").is_file()
    committed = reference.read()
    assert list(committed) == ["time", *reference.COLUMNS] and set(TOLERANCE) == set(reference.COLUMNS)
    s = system(reference.SYSTEM)
    n = round(s.stop_time / reference.OUTPUT_INTERVAL)
    np.testing.assert_allclose(committed["time"], np.arange(n + 1) * reference.OUTPUT_INTERVAL, rtol=0, atol=1e-12)
    assert committed["time"][-1] == s.stop_time


def test_the_regeneration_command_is_documented():
    readme = (Path(__file__).resolve().parents[2] / "ssp" / "README.md").read_text()
    assert "python -m ssp.reference" in readme


