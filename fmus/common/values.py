"""The values of an FMU's variables by value reference: one store for its Python code and its compiled step.

:class:`~fmus.common.slave.SpecSlave` keeps every variable with a stored value here (its
attributes of those names are properties that read and write this store), and the FMU's model
writes its outputs here when it steps. Compiled ahead of time (``values.pxd``, ``dmservo/build/aot.py``)
the store is C memory, published to the native wrapper as ``dmservo_fast.h``'s struct in
:attr:`Values.capsule`: the wrapper then gets, sets and steps without the interpreter
(``fmus/common/README.md``, "The hot path"). Run as plain Python (the reference, and the fallback
where the compiled modules cannot be used) it is lists, and ``capsule`` is None.
"""
from __future__ import annotations

import math

try:  # True only in the module compiled from this file (values.pxd)
    import cython
except ImportError:  # plain Python without Cython: the reference
    from types import SimpleNamespace

    cython = SimpleNamespace(compiled=False)

#: what a value reference holds (dmservo_fast.h's DMSERVO_KIND_*)
NONE, REAL, INTEGER, BOOLEAN = 0, 1, 2, 3
COMPILED = bool(cython.compiled)


class Values:
    """``n`` value slots: ``kinds[vr]`` says what value reference ``vr`` holds (:data:`REAL`,
    :data:`INTEGER`, :data:`BOOLEAN` or :data:`NONE`); a Real input ``v`` with
    ``lo[vr] < v < hi[vr]`` may be stored by the wrapper as is (NaN bounds: never).

    ``model`` is the object whose step runs on these values (set by the model when it is bound to
    them, so that the store keeps it alive while the wrapper may call it)."""

    def __init__(self, kinds, lo, hi):
        n = len(kinds)
        if len(lo) != n or len(hi) != n:
            raise ValueError(f"Values: {n} kinds, {len(lo)} lower and {len(hi)} upper bounds: expected one of each "
                             "per value reference")
        self.n = n
        if cython.compiled:
            self.fast = _new_fast(n)
            self.kind = self.fast.kind
            self.real = self.fast.real
            self.integer = self.fast.integer
            self.lo = self.fast.lo
            self.hi = self.fast.hi
            self.capsule = PyCapsule_New(self.fast, DMSERVO_FAST_CAPSULE, cython.NULL)
        else:
            self.kind = [NONE] * n
            self.real = [0.0] * n
            self.integer = [0] * n
            self.lo = [math.nan] * n
            self.hi = [math.nan] * n
            self.capsule = None
        for vr in range(n):
            kind = int(kinds[vr])
            if kind not in (NONE, REAL, INTEGER, BOOLEAN):
                raise ValueError(f"Values: kind {kind!r} of value reference {vr} is not one of 0, 1, 2, 3")
            self.kind[vr] = kind
            self.lo[vr] = float(lo[vr])
            self.hi[vr] = float(hi[vr])
        self.model = None

    def __dealloc__(self):  # the compiled store only
        _free_fast(self.fast)

    def _slot(self, vr, kind, what):
        if not (0 <= vr < self.n) or not (self.kind[vr] == kind or (kind == INTEGER and self.kind[vr] == BOOLEAN)):
            raise IndexError(f"value reference {vr!r} holds no {what} value")

    def real_value(self, vr):
        self._slot(vr, REAL, "Real")
        return self.real[vr]

    def set_real_value(self, vr, value):
        self._slot(vr, REAL, "Real")
        self.real[vr] = float(value)

    def integer_value(self, vr):
        """An Integer's value, or a Boolean's as 0 or 1."""
        self._slot(vr, INTEGER, "Integer or Boolean")
        return self.integer[vr]

    def set_integer_value(self, vr, value):
        self._slot(vr, INTEGER, "Integer or Boolean")
        self.integer[vr] = int(value)

    def detach(self):
        """No model steps on these values any more: every fmi2DoStep goes to Python."""
        self.model = None
        if cython.compiled:
            self.fast.model = cython.NULL
            self.fast.do_step = cython.NULL
