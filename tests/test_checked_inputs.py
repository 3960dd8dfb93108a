"""Bad inputs the master refuses before anything runs (issue 11): no FMU needed here.

The same checks through the command line, on the real FMUs and SSPs, are in
tests/test_cli_hardening.py; the list of what is checked is in orchestrator/README.md
("What is checked").
"""
from __future__ import annotations

import pytest

from dmservo_orchestrator import JACOBI, Master
from dmservo_orchestrator.components import FMI2_INTEGER_MAX, FMI2_INTEGER_MIN, VariableInfo
from dmservo_orchestrator.parameters import convert
from fakes import Fake


def integer(name="n", lo=None, hi=None) -> VariableInfo:
    return VariableInfo(name, 0, "Integer", "parameter", "fixed", 0, None, None, lo, hi)


# -- item 3: fmi2Integer is 32 bits; an Integer's own min/max ------------------------------------------
@pytest.mark.parametrize("value", [2 ** 32, "4294967296", -(2 ** 31) - 1, float(2 ** 40), "-9999999999999"])
def test_an_integer_beyond_32_bits_is_refused_not_wrapped(value):
    with pytest.raises(ValueError, match=r"outside the range of fmi2Integer \(32 bits: -2147483648..2147483647\)"):
        convert(integer(), value)


def test_the_ends_of_the_fmi2integer_range_are_accepted():
    assert convert(integer(), FMI2_INTEGER_MAX) == 2147483647
    assert convert(integer(), str(FMI2_INTEGER_MIN)) == -2147483648


def test_an_integer_outside_its_own_min_max_is_refused():
    var = integer("reference", 0, 1)
    assert convert(var, "1") == 1
    with pytest.raises(ValueError, match=r"reference = 2 is outside its range 0..1"):
        convert(var, 2)
    with pytest.raises(ValueError, match=r"reference = -1 is outside its range 0..1"):
        convert(var, "-1")
    with pytest.raises(ValueError, match=r"n = 7 is outside its range ..5"):
        convert(integer(hi=5), 7)


def test_master_checks_its_parameters_before_instantiating():
    calls = []
    f = Fake("c", outputs={"y": 0.0}, parameters={"k": 1.0}, calls=calls)
    f.variables["n"] = integer()
    with pytest.raises(ValueError, match=r"invalid parameters: c.n is Integer: 4294967296 is outside the range"):
        Master([f], [], stop_time=0.1, step_size=0.1, algorithm=JACOBI, parameters={"c": {"n": 2 ** 32}})
    with pytest.raises(ValueError, match=r"component 'c' has no variable 'nope'; unknown component 'd'"):
        Master([f], [], stop_time=0.1, step_size=0.1, parameters={"c": {"nope": 1}, "d": {"k": 1}})
    assert calls == []  # nothing was instantiated
