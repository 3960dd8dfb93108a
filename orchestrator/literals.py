"""The one grammar of the numbers and Booleans a user types.

Used wherever a value comes from a person's text: ``--param`` values, the numbers of the command
line's options (``--stop-time``, ``--samples``, ...), the sweep's ``--vary``/``--grid`` and the
strings of a study file, the cells of an ``--input-file`` table.  Python's ``float()`` and
``int()`` are lenient in ways that hide typing mistakes: they take ``1_0`` (ten), digits of other
scripts (``"٣"`` is 3), surrounding blanks, and ``True`` passed for a Boolean.  Here:

* an **Integer** is ``[+-]?[0-9]+`` (ASCII digits, no separators, no blanks);
* a **Real** is an Integer, or a decimal ``[+-]?([0-9]+.[0-9]*|.[0-9]+)``, either with an
  exponent ``[eE][+-]?[0-9]+``; ``inf``, ``infinity`` and ``nan`` (any case, signed) are read as
  such only so that the caller can say "not a finite number";
* a **Boolean** is ``true`` or ``false``, or ``1`` or ``0`` (XML Schema's ``xs:boolean``, what the
  SSP's parameter sets use), lower case.

An SSP file's own values follow XML Schema (``structure.parse_literal``), not this.
"""
from __future__ import annotations

import math
import re

_INTEGER = re.compile(r"[+-]?[0-9]+\Z")
_REAL = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?\Z")
_NON_FINITE = re.compile(r"[+-]?(?:inf|infinity|nan)\Z", re.IGNORECASE)
_BOOLEANS = {"true": True, "false": False, "1": True, "0": False}
#: what the messages say is expected
REAL_EXPECTED = "a number such as 0.3, -2 or 1.5e-3 (ASCII digits, no blanks, no '_')"
INTEGER_EXPECTED = "a whole number such as 3 or -12 (ASCII digits, no blanks, no '_')"
BOOLEAN_EXPECTED = "true, false, 1 or 0"


def is_real(text: str) -> bool:
    """``text`` is a Real of the grammar (finite or not)."""
    return bool(_REAL.match(text) or _NON_FINITE.match(text))


def parse_real(text: str) -> float:
    """The Real ``text`` (possibly inf or nan: the caller checks finiteness); ValueError if ``text``
    is not one."""
    if not isinstance(text, str) or not is_real(text):
        raise ValueError(f"{text!r} is not {REAL_EXPECTED}")
    return float(text)


def parse_finite(text: str) -> float:
    """The finite Real ``text``; ValueError saying what is wrong otherwise."""
    value = parse_real(text)
    if not math.isfinite(value):
        raise ValueError(f"{text!r} is not a finite number")
    return value


def parse_integer(text: str) -> int:
    """The Integer ``text``; ValueError if ``text`` is not one."""
    if not isinstance(text, str) or not _INTEGER.match(text):
        raise ValueError(f"{text!r} is not {INTEGER_EXPECTED}")
    return int(text)


def parse_boolean(text: str) -> bool:
    """The Boolean ``text``; ValueError if ``text`` is not one."""
    if not isinstance(text, str) or text not in _BOOLEANS:
        raise ValueError(f"{text!r} is not a Boolean ({BOOLEAN_EXPECTED})")
    return _BOOLEANS[text]


def parse_typed(type_: str, text: str) -> float | int | bool | str:
    """``text`` as a value of the FMI type ``type_`` (Real, Integer, Enumeration, Boolean, String)."""
    if type_ == "Real":
        return parse_finite(text)
    if type_ in ("Integer", "Enumeration"):
        return parse_integer(text)
    if type_ == "Boolean":
        return parse_boolean(text)
    return text


def parse_value(text: str) -> float | int | bool | str:
    """A value whose type is not known yet (a sweep's choice or grid item): ``true``/``false``,
    an Integer, a finite Real, else the text itself (a String: a variable of another type refuses
    it with its own message)."""
    if text in ("true", "false"):
        return text == "true"
    if _INTEGER.match(text):
        return int(text)
    if is_real(text):
        return parse_finite(text)
    return text


def argument(parse):
    """An argparse ``type=`` from a parser above, whose errors argparse reports with the option."""
    import argparse

    def convert(text: str):
        try:
            return parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    convert.__name__ = parse.__name__.replace("parse_", "")
    return convert


#: a negative number as a command line's option value: argparse takes ``-1e300`` for an option
NEGATIVE_NUMBER = re.compile(r"-(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?\Z")
