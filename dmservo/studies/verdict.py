"""The one rule that turns two numbers into a verdict on a claim (``dmservo paper``, the sweeps).

Every metric of the claims is smaller-is-better.  FACAC's number against ACAC's: smaller, the
claim **holds**; larger, it **does not hold**; equal when both are printed to :data:`DIGITS`
significant digits, a **tie**.  A missing number (nan or None: never reached, never settled) is
worse than any number.  Whether a comparison can be made at all (the two laws acted differently,
neither limit-cycles) is decided before this rule is applied.
"""
from __future__ import annotations

import math

#: significant digits of the reports; results equal to this many digits are a tie
DIGITS = 4


def printed(v: float) -> str:
    """A number as the reports print it (DIGITS significant digits)."""
    return f"{v:.{DIGITS}g}"


def verdict(facac: float | None, acac: float | None) -> str:
    """"holds", "does not hold" or "tie" (see the module)."""
    fa = math.inf if facac is None or math.isnan(facac) else facac
    ac = math.inf if acac is None or math.isnan(acac) else acac
    if fa == ac or printed(fa) == printed(ac):
        return "tie"
    return "holds" if fa < ac else "does not hold"
