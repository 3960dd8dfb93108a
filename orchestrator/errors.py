"""The master's exceptions and the problem record its checks return.

* :class:`SystemStructureError` (a ``ValueError``): the SSP/SSD is wrong; it carries every
  :class:`Problem` found, so that one run shows them all.
* :class:`ArchiveError` (a ``ValueError``): an archive entry that may not be extracted.
* :class:`FmiCallError` (a ``RuntimeError``): a component's FMI call returned a status worse than
  Warning (:data:`WORST_SUCCESS`), or the call could not be made; raised by the component
  adapters (and fakes), which know no simulation time.
* :class:`SimulationEnded` (an :class:`FmiCallError`): fmi2DoStep returned Discard and the FMU
  reports ``fmi2Terminated``: it asks to end the simulation, a legal end, not a failure.
* :class:`SimulationError` (a ``RuntimeError``): the run stopped; built by the master's one error
  boundary from an :class:`FmiCallError`, naming component, time, call, status and the FMU's
  last log message.
"""
from __future__ import annotations

from dataclasses import dataclass

#: FMI 2.0 status codes (fmi2Status) and their names
STATUS_NAMES = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
OK, WARNING, DISCARD, ERROR, FATAL, PENDING = range(6)
#: the worst status with which an FMI call has done its work (FMI 2.0: Warning is a success with
#: a message); a call returning more is a failure, an :class:`FmiCallError`.  The adapter of
#: ``fmu.py`` holds the only comparisons with it (its status boundary); the compiled loop gets
#: it from there.
WORST_SUCCESS = WARNING


def status_name(status: int) -> str:
    return STATUS_NAMES[status] if 0 <= status < len(STATUS_NAMES) else f"illegal status {status}"


@dataclass(frozen=True)
class Problem:
    """One finding of a check: ``severity`` is "error" or "warning"; ``where`` names the thing;
    ``check`` is its code in the one table of checks (``validation.CHECKS``: severity, and whether
    it affects the run)."""

    severity: str
    where: str
    message: str
    check: str = ""

    def __str__(self) -> str:
        text = f"{self.severity}: {self.where}: {self.message}" if self.where else f"{self.severity}: {self.message}"
        from .validation import ACCEPT_FLAG, harmless

        if harmless(self):
            text += f" [{self.check}: does not affect the run; {ACCEPT_FLAG} runs it]"
        return text


def error(where: str, message: str, check: str) -> Problem:
    return Problem("error", where, message, check)


def warning(where: str, message: str, check: str) -> Problem:
    return Problem("warning", where, message, check)


def errors_of(problems: list[Problem]) -> list[Problem]:
    return [p for p in problems if p.severity == "error"]


class SystemStructureError(ValueError):
    """The system cannot be simulated; ``problems`` lists every reason found (errors first)."""

    def __init__(self, source: str, problems: list[Problem]):
        self.source = source
        self.problems = sorted(problems, key=lambda p: p.severity != "error")
        n = len(errors_of(self.problems))
        lines = "\n".join(f"  {p}" for p in self.problems)
        super().__init__(f"{source}: {n} problem{'s' if n != 1 else ''} in the system structure:\n{lines}")


class ArchiveError(ValueError):
    """An archive that is refused (unsafe entry, too large, not a zip); the message names it."""


class FmiCallError(RuntimeError):
    """An FMI function returned Discard, Error or Fatal (or an adapter could not make the call)."""

    def __init__(self, function: str, status: int, detail: str = ""):
        self.function = function
        self.status = status
        self.detail = detail
        super().__init__(f"{function} returned {status_name(status)}" + (f": {detail}" if detail else ""))


class SimulationEnded(FmiCallError):
    """fmi2DoStep returned Discard and ``fmi2GetBooleanStatus(fmi2Terminated)`` is true (FMI 2.0,
    4.2.3): the FMU ended the simulation at ``time`` (``fmi2LastSuccessfulTime``, s; None when it
    does not say).  The stepping loop catches it and ends the run there; anywhere else it is the
    Discard it also is."""

    def __init__(self, time: float | None, function: str = "fmi2DoStep"):
        self.time = time
        at = f" at t = {time!r} s" if time is not None else ""
        why = "fmi2Terminated" if function == "fmi2DoStep" else "terminateSimulation"
        super().__init__(function, DISCARD, f"the FMU ended the simulation{at} ({why})")


class SimulationError(RuntimeError):
    """A run stopped on a component's failure; the message has everything needed to act on it."""

    def __init__(self, component: str, time: float, function: str, status: int, last_log: str | None,
                 phase: str = "step", detail: str = ""):
        self.component = component
        self.time = time
        self.function = function
        self.status = status
        self.last_log = last_log
        self.phase = phase
        self.detail = detail
        log = f"; last log message: {last_log}" if last_log else "; the FMU logged nothing"
        detail = f" with {detail}" if detail else ""
        super().__init__(
            f"component {component!r} failed at t = {time!r} s ({phase}): {function} returned "
            f"{status_name(status)}{detail}{log}"
        )
