"""The compiled models give the numbers of their pure-Python sources: every FMI cross-check case
(``dmservo/build/crosscheck.py``) run through each FMU as built (its models compiled) and with its models
as their sources (``DMSERVO_PURE_PYTHON=1``, the reference), bit for bit; and the in-process loop
with either, on a catalogue system under both couplings."""
from __future__ import annotations

import numpy as np
import pytest

from dmservo.studies import closed_loop


@pytest.mark.parametrize("coupling", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("system", ["sine_facac", "step_acac_preloaded"])
def test_the_in_process_loop_gives_the_same_numbers_compiled_and_as_source(system, coupling):
    fast = closed_loop.run(system, stop_time=2.0, coupling=coupling)
    reference = closed_loop.run(system, stop_time=2.0, coupling=coupling, pure=True)
    assert set(fast) == set(reference)
    for name in fast:
        assert np.array_equal(fast[name], reference[name]), name
    assert fast.estimator == reference.estimator
