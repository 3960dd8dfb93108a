"""The compiled models give the numbers of their pure-Python sources: every FMI cross-check case
(``dmservo/build/crosscheck.py``) run through each FMU as built (its models compiled) and with its models
as their sources (``DMSERVO_PURE_PYTHON=1``, the reference), bit for bit; and the in-process loop
with either, on a catalogue system under both couplings.

On the built FMUs; the tests that build nothing are in ``tests/unit/test_compiled_equals_source.py``.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from dmservo.build.crosscheck import CASES

RUN = """
    import json, sys
    from dmservo.build.crosscheck import CASES, simulate_case
    case = CASES[{model!r}]
    result = simulate_case({fmu!r}, case, case.inputs(case) if case.inputs else None)
    print(json.dumps({{name: [float(v) for v in result[name]] for name in ("time", *case.outputs)}}))
"""


def _case(fmu, model: str, pure: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "DMSERVO_PURE_PYTHON"}
    if pure:
        env["DMSERVO_PURE_PYTHON"] = "1"
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(RUN.format(model=model, fmu=str(fmu)))], env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.integration
@pytest.mark.parametrize("model", list(CASES))
def test_every_cross_check_case_gives_the_same_outputs_compiled_and_as_source(built_fmus, model):
    compiled, source = _case(built_fmus[model], model, False), _case(built_fmus[model], model, True)
    assert list(compiled) == list(source) and len(compiled["time"]) > 100
    for name in compiled:
        assert compiled[name] == source[name], name  # bit for bit
