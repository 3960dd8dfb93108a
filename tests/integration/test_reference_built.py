"""The committed reference result of ``sine_facac`` (``ssp/sine_facac/reference.csv``) against a
fresh run: an unintended change of behaviour fails here instead of passing silently.

On the built FMUs; the tests that build nothing are in ``tests/unit/test_reference.py``.
"""
from __future__ import annotations

import numpy as np
import pytest
from test_reference import TOLERANCE  # noqa: F401 (fixtures)

from fmu_harness import HAVE_NATIVE_WRAPPER
from ssp import reference


@pytest.mark.integration
@pytest.mark.skipif(not HAVE_NATIVE_WRAPPER, reason="runs FMUs: needs the project's native FMI wrapper")
def test_a_fresh_run_of_sine_facac_equals_the_committed_reference(built_fmus):
    ssp = next(iter(built_fmus.values())).parent.parent / "ssp" / f"{reference.SYSTEM}.ssp"
    fresh = reference.run(ssp)
    committed = reference.read()
    assert len(fresh) == len(committed["time"])
    assert np.array_equal(fresh["time"], committed["time"])
    worst = {name: float(np.abs(fresh[name] - committed[name]).max()) for name in reference.COLUMNS}
    print(f"{reference.SYSTEM}: max |fresh - committed| per column: {worst}")
    moved = {name: d for name, d in worst.items() if not d <= TOLERANCE[name]}
    assert not moved, (f"{reference.SYSTEM} moved from its reference ({moved}, tolerances {TOLERANCE}): if the "
                       "change is intended, regenerate it with python -m ssp.reference and say why")
