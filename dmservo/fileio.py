"""Writing files so that a reader never sees half of one."""
from __future__ import annotations

import math

# one atomic writer for the whole project (umask, devices, links: see its module): the master's
from orchestrator.fileio import atomic_output, write_atomic  # noqa: F401  (re-exported for dmservo)


def jsonable(obj):
    """``obj`` with non-finite floats as None (JSON has no nan/inf) and keys as strings."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    return obj
