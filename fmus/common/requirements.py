"""What the Python running an FMU must have, checked first by each FMU script (standard library only).

Without a package the import of the FMU's code would fail with a bare "No module named 'pythonfmu'",
which importers bury in their debug output (libcosimpy logs it at debug level, then says "check if
path is correct"). This names the FMU, the interpreter that lacks the package and the command that
installs it there, in the exception the wrapper logs at fmi2Error and once on stderr, which every
host shows.
"""
from __future__ import annotations

import platform
import shlex
import sys

#: the pip requirement of each module an FMU imports (pyproject.toml's pins)
PIP_REQUIREMENT = {"pythonfmu": "pythonfmu==0.7.0"}


def missing_message(fmu: str, missing: list[str]) -> str:
    python = sys.executable or f"{sys.prefix}/bin/python3"
    command = f"{shlex.quote(python)} -m pip install " + " ".join(
        shlex.quote(PIP_REQUIREMENT.get(m, m)) for m in missing)
    return (f"the FMU {fmu} needs the Python package{'s' if len(missing) > 1 else ''} {', '.join(missing)}, "
            f"missing from the Python that runs it: {python} (Python {platform.python_version()}, prefix "
            f"{sys.prefix}). Install with: {command}")


def _importable(module: str) -> bool:
    # Through the import statement's own machinery (``__import__`` of this module's builtins), not
    # importlib.util.find_spec: the wrapper redirects imports of the packages shipped in the FMU's
    # resources/ (pythonfmu among them) to the FMU's private copies, which find_spec cannot see.
    try:
        __import__(module)
    except ModuleNotFoundError as exc:
        if exc.name == module or (exc.name and module.startswith(exc.name + ".")):
            return False
        raise
    return True


def require(fmu: str, *modules: str) -> None:
    """Raise ``ModuleNotFoundError`` naming ``fmu``, this interpreter and the pip command when
    any of ``modules`` cannot be imported here."""
    missing = [m for m in modules if not _importable(m)]
    if missing:
        message = missing_message(fmu, missing)
        print(f"dmservo: {message}", file=sys.stderr, flush=True)
        raise ModuleNotFoundError(message, name=missing[0])
