"""In-process fake components implementing the master's Component protocol (no FMU, no files).

A fake's behaviour is a lambda ``step(t, h, values) -> {output: value after the step}``; every
call is appended to a shared ``calls`` list so that tests can check order, times and what the
component saw.
"""
from __future__ import annotations

from typing import Callable

from orchestrator.errors import FmiCallError, SimulationEnded
from orchestrator.modeldescription import VariableInfo


class Fake:
    def __init__(self, name: str, inputs: dict[str, float] | None = None, outputs: dict[str, float] | None = None,
                 parameters: dict[str, float] | None = None,
                 step: Callable[[float, float, dict], dict] | None = None,
                 init: Callable[[float, dict], dict] | None = None,
                 calls: list | None = None, fail: Callable[[float], int | None] | None = None,
                 message: str | None = None, discrete: tuple[str, ...] = (), through: dict[str, str] | None = None,
                 ends_at: float | None = None):
        """``through``: {output: input} outputs of direct feedthrough, equal to their input at once
        (declared in ``depends_on``, as an FMU's ModelStructure); ``ends_at``: the step that reaches
        this time raises SimulationEnded there (an FMU's Discard with fmi2Terminated)."""
        self.name = name
        self.values: dict[str, float] = {}
        self.variables: dict[str, VariableInfo] = {}
        vr = 0
        for causality, group in (("input", inputs), ("output", outputs), ("parameter", parameters)):
            for n, start in (group or {}).items():
                variability = "fixed" if causality == "parameter" else "discrete" if n in discrete else "continuous"
                depends = (through[n],) if through and n in through else ()
                self.variables[n] = VariableInfo(n, vr, "Real", causality, variability, start, depends_on=depends)
                self.values[n] = start
                vr += 1
        self._step = step or (lambda t, h, v: {})
        self._init = init
        self.calls = calls  # None: record nothing (long runs)
        self._fail = fail
        self._message = message
        self._through = dict(through or {})
        self._ends_at = ends_at
        self.freed = False
        self.terminated = False
        self.set_before_init: dict[str, float] = {}
        self.phase = "new"

    def instantiate(self, start_time, stop_time):
        self.t0 = start_time
        self.phase = "instantiated"
        if self.calls is not None:
            self.calls.append((self.name, "instantiate", start_time))

    def enter_initialization_mode(self):
        self.phase = "initialization"

    def exit_initialization_mode(self):
        if self._init:
            self.values.update(self._init(self.t0, dict(self.values)))
        self.phase = "step"

    def getter(self, names):
        def get():
            for out, u in self._through.items():
                self.values[out] = self.values[u]
            return [self.values[n] for n in names]
        return get

    def setter(self, names):
        def set_(values):
            for n, v in zip(names, values):
                if self.phase == "instantiated":
                    self.set_before_init[n] = v
                self.values[n] = v
        return set_

    def do_step(self, t, h):
        if self.calls is not None:
            seen = {n: self.values[n] for n, v in self.variables.items() if v.causality == "input"}
            self.calls.append((self.name, t, h, seen))
        if self._fail is not None:
            status = self._fail(t)
            if status is not None:
                raise FmiCallError("fmi2DoStep", status)
        if self._ends_at is not None and t + h >= self._ends_at - 1e-12:
            self.values.update(self._step(t, self._ends_at - t, dict(self.values)))
            raise SimulationEnded(self._ends_at)
        self.values.update(self._step(t, h, dict(self.values)))

    def terminate(self):
        self.terminated = True

    def free(self):
        self.freed = True

    def last_log_message(self):
        return self._message


def clock(name="src", calls=None):
    """Output y = the time its values belong to (t + h after a step, t0 after initialization)."""
    return Fake(name, outputs={"y": 0.0}, step=lambda t, h, v: {"y": t + h},
                init=lambda t0, v: {"y": t0}, calls=calls)


def gain(name="g", k=2.0, calls=None, discrete=False):
    """Output y = k * (input u as it was when the step started); ``discrete``: y is a held
    (sampled) output, as a sampled controller's command."""
    return Fake(name, inputs={"u": 0.0}, outputs={"y": 0.0}, step=lambda t, h, v: {"y": k * v["u"]}, calls=calls,
                discrete=("y",) if discrete else ())


def sampler(name="smp", calls=None):
    """Held output y = the time of the step's start (a zero-order hold of the clock)."""
    return Fake(name, outputs={"y": 0.0}, step=lambda t, h, v: {"y": t}, calls=calls, discrete=("y",))


def passthrough(name="f", calls=None):
    """Output y = input u at once: direct feedthrough, declared (as the FMI Reference Feedthrough)."""
    return Fake(name, inputs={"u": 0.0}, outputs={"y": 0.0}, calls=calls, through={"y": "u"})
