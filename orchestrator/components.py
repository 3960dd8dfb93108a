"""What the master needs of a component: the :class:`Component` protocol.

The stepping algorithms and the master see only :class:`Component`.
:class:`~orchestrator.fmu.FmuComponent` implements it for an FMI 2.0 co-simulation FMU,
:class:`~orchestrator.inputs.SignalSource` for an input table, and the tests with
in-process fakes.  A component's variables are
:class:`~orchestrator.modeldescription.VariableInfo` records; a failed call raises
:class:`~orchestrator.errors.FmiCallError`, which the master turns into a
:class:`~orchestrator.errors.SimulationError` with the time.

The model-description records and the FMU adapter used to live here; they are
re-exported below so that ``from orchestrator.components import X`` keeps working.
"""
from __future__ import annotations

from typing import Callable, Mapping, Protocol, Sequence, runtime_checkable

from .modeldescription import (  # noqa: F401 - re-exported, see the module doc
    FMI2_INTEGER_MAX,
    FMI2_INTEGER_MIN,
    ModelInfo,
    Value,
    VariableInfo,
    integer_range_problem,
    model_description_bytes,
    read_model_info,
)


@runtime_checkable
class Component(Protocol):
    """One co-simulation slave.  Call order: instantiate, setter/getter (any time after),
    enter_initialization_mode, exit_initialization_mode, do_step..., terminate, free."""

    name: str
    #: the variables; an output's ``depends_on`` declares its direct feedthrough (ModelStructure)
    variables: Mapping[str, VariableInfo]
    # optional: ``signal_only = True`` for a component whose outputs are functions of time alone
    # (an input table), at which a run may end between communication points

    def instantiate(self, start_time: float, stop_time: float | None) -> None:
        """Create the instance and set up the experiment (fmi2Instantiate + fmi2SetupExperiment)."""

    def enter_initialization_mode(self) -> None: ...

    def exit_initialization_mode(self) -> None: ...

    def getter(self, names: Sequence[str]) -> Callable[[], list[Value]]:
        """A function returning the current values of ``names``, in that order."""

    def setter(self, names: Sequence[str]) -> Callable[[Sequence[Value]], None]:
        """A function setting ``names`` to the values it is given, in that order."""

    def do_step(self, t: float, h: float) -> None:
        """Advance from communication point ``t`` (s) by ``h`` (s); SimulationEnded if the
        component ends the simulation in that step (at its ``time``)."""

    def terminate(self) -> None: ...

    def free(self) -> None:
        """Release everything (instance, library, temporary files); safe to call twice."""

    def last_log_message(self) -> str | None:
        """The most recent message the component logged, for error reports."""


# Imported last: fmu.py needs nothing of this module, and the protocol above is all it implements.
from .fmu import FmuComponent  # noqa: E402,F401 - re-exported, see the module doc
