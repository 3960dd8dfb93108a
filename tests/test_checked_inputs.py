"""Bad inputs the master refuses before anything runs (issue 11): no FMU needed here.

The same checks through the command line, on the real FMUs and SSPs, are in
tests/test_cli_hardening.py; the list of what is checked is in orchestrator/README.md
("What is checked").
"""
from __future__ import annotations

import pytest

from dmservo_orchestrator import JACOBI, Master, TimeGrid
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


# -- items 12 and 16: times the integer grid cannot hold ---------------------------------------------------
@pytest.mark.parametrize("what, kwargs", [
    ("stop time", dict(start_time=0.0, stop_time=1e300, step_size=0.001)),
    ("start time", dict(start_time=-1e300, stop_time=1.0, step_size=0.001)),
    ("step size", dict(start_time=0.0, stop_time=1.0, step_size=1e30)),
])
def test_a_time_beyond_64_bit_nanoseconds_is_a_value_error_not_an_overflow(what, kwargs):
    with pytest.raises(ValueError, match=rf"^{what} = \S+ s is beyond the range of the time grid \(\+-9.223e\+09 s"):
        TimeGrid.from_seconds(**kwargs)


@pytest.mark.parametrize("step", [1e-12, 4e-10, -1e-12])
def test_a_step_that_rounds_to_0_ns_says_so(step):
    with pytest.raises(ValueError, match=rf"step size = {step!r} s rounds to 0 ns: the time grid's resolution is 1 ns"):
        TimeGrid.from_seconds(0.0, 1.0, step)
    with pytest.raises(ValueError, match="expected a number > 0"):  # 0 and negative steps: as before
        TimeGrid.from_seconds(0.0, 1.0, 0.0)


def test_the_largest_grid_that_fits_is_accepted():
    g = TimeGrid.from_seconds(0.0, 9.2e9, 1.0)
    assert g.n_steps == 9_200_000_000 and g.stop_time == 9.2e9
