"""The fixed-step master over :class:`~orchestrator.components.Component` objects.

:class:`Master` knows nothing of SSP files: it takes components, links, a time grid and
options, and runs initialization, the steps and the observers.  It holds the one error boundary
of a run: an :class:`~orchestrator.errors.FmiCallError` from any component becomes a
:class:`~orchestrator.errors.SimulationError` naming the component, the time, the FMI
call, the status and the component's last log message.  Components are always freed, observers
always finished (a CSV file is kept only when the run succeeded).  A KeyboardInterrupt is never
turned into a SimulationError: it stops the run as an interrupt (the project's FMI wrapper
re-raises the user's Ctrl-C in the host when it came while the FMU's Python code ran).
"""
from __future__ import annotations

import logging
import time as _time
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from .algorithms import (
    GAUSS_SEIDEL,
    JACOBI,
    LOOPS,
    Link,
    RowBlocks,
    RunEnd,
    Slot,
    Stepper,
    StepTimes,
    TimeGrid,
    coupling,
    to_ns,
    whole_multiple,
)
from .components import Component, Value
from .errors import WORST_SUCCESS, FmiCallError, SimulationError
from .observers import ArrayRecorder, Column, Observer
from .parameters import convert, did_you_mean

LOG = logging.getLogger("orchestrator")


@dataclass
class SimulationResult:
    """What a run returns; ``data`` is None when the rows were not kept in memory."""

    data: np.ndarray | None
    columns: list[Column]
    algorithm: str
    order: list[str]
    grid: TimeGrid
    rows: int
    wall_time: float
    decimation: dict[str, int] = field(default_factory=dict)
    parameters: dict = field(default_factory=dict)
    timing: "RunTiming | None" = None
    #: set when a component ended the run before its stop time (Discard with fmi2Terminated)
    end: RunEnd | None = None
    #: the loop that took the steps: "compiled" (steploop.c) or "python" (algorithms.py)
    loop: str = "python"

    def to_pandas(self):
        """The rows as a pandas DataFrame: ``time`` then ``component.variable`` columns, with the
        values of :attr:`data` (no copy of meaning: the same float64 bits); ``df.attrs["units"]``
        maps each column to its unit.  Needs pandas (``pip install pandas``) and the rows kept in
        memory (the default ``keep_in_memory=True``)."""
        if self.data is None:
            raise ValueError("this result has no rows in memory (run with keep_in_memory=True), "
                             "or read its output file with pandas.read_csv / pandas.read_parquet")
        try:
            import pandas as pd
        except ImportError as exc:
            raise ImportError("SimulationResult.to_pandas needs pandas: pip install pandas") from exc
        df = pd.DataFrame({name: self.data[name] for name in self.data.dtype.names}, copy=True)
        df.attrs["units"] = {"time": "s", **{c.name: c.unit for c in self.columns if c.unit}}
        return df


@dataclass
class RunTiming:
    """Where the wall time of a run went, in s: ``setup`` (instantiation, parameters,
    initialization, first row), ``steps`` (the stepping loop with its recording), ``finish``
    (termination, observers, freeing).  ``calls`` (only with ``Master(timing=True)``) holds the
    time of every component's doStep, set-inputs and get-outputs calls within ``steps``."""

    setup: float = 0.0
    steps: float = 0.0
    finish: float = 0.0
    calls: StepTimes | None = None

    def steps_untimed(self) -> float | None:
        """``steps`` less the cost of reading the clock around the calls (``calls.clock_cost``
        per timed call): what the steps would have taken without ``timing``."""
        if self.calls is None:
            return None
        return max(self.steps - self.calls.timed_calls * self.calls.clock_cost, 1e-12)

    def outside_do_step(self) -> float | None:
        """Fraction of the steps spent outside the components' fmi2DoStep calls (master loop,
        value transfers, recording), of :meth:`steps_untimed`; None without ``calls``."""
        if self.calls is None or self.steps <= 0.0:
            return None
        return min(1.0, max(0.0, 1.0 - sum(self.calls.do_step.values()) / self.steps_untimed()))


def is_held(var) -> bool:
    """A variable whose value is held over a step (discrete, fixed, tunable, constant)."""
    return var.variability != "continuous"


def as_link(link: Link | tuple[str, str]) -> Link:
    if isinstance(link, Link):
        return link
    src, dst = link
    (sc, _, sv), (dc, _, dv) = src.partition("."), dst.partition(".")
    if not sv or not dv:
        raise ValueError(f"link {link!r}: expected ('component.output', 'component.input')")
    return Link(sc, sv, dc, dv)


class Master:
    """Runs ``components`` coupled by ``links`` on a fixed grid.

    Parameters
    ----------
    components : Component objects (names unique); their order is the preferred order.
    links : :class:`Link` or ``("a.y", "b.u")`` pairs, output to input.
    start_time, stop_time, step_size : s; ``stop - start`` must be a whole number of steps, unless
        ``partial_last_step`` (a shorter last step then ends at ``stop_time``).
    breaks : extra communication points (s) between the regular ones (a single FMU's input
        change times); the steps to them are recorded only when every step is.
    algorithm : ``"gauss-seidel"`` (default) or ``"jacobi"``.
    order : Gauss-Seidel preference by name; default the order of ``components``.  The run's
        order is :func:`dependency_order` over the links from held (discrete) outputs and from
        outputs of direct feedthrough (:func:`direct_feedthrough`), loops of the former opened at
        the component preferred first, loops of the latter an :class:`AlgebraicLoopError`.
    decimation : ``{name: factor}``, a component steps every ``factor`` base steps.
    output_interval : s, a whole multiple of the step size (default: every step).  The final
        time is always recorded.
    record : ``"component.variable"`` names to record; default every output of every component.
    column_names : the recorded columns' names, one per ``record`` entry (default: those names;
        a single FMU run names them by variable alone).
    parameters : ``{component: {variable: value}}`` set before initialization.
    observers : extra :class:`Observer` objects; ``keep_in_memory`` adds an :class:`ArrayRecorder`.
    timing : also time every doStep, set and get call of the steps (``result.timing.calls``); the
        clock costs about 0.1 us a call (0.05 us in the compiled loop).  The phases
        (``result.timing``) are always timed.
    loop : None (the compiled loop where it can run, unless ``DMSERVO_MASTER_LOOP=python``),
        ``"compiled"`` (an error where it cannot) or ``"python"``: which loop takes the steps
        (:meth:`Stepper.run`; the same results bit for bit).
    """

    def __init__(
        self,
        components: Sequence[Component],
        links: Sequence[Link | tuple[str, str]],
        *,
        start_time: float = 0.0,
        stop_time: float,
        step_size: float,
        algorithm: str = GAUSS_SEIDEL,
        order: Sequence[str] | None = None,
        decimation: Mapping[str, int] | None = None,
        output_interval: float | None = None,
        record: Sequence[str] | None = None,
        parameters: Mapping[str, Mapping[str, Value]] | None = None,
        observers: Sequence[Observer] = (),
        keep_in_memory: bool = True,
        timing: bool = False,
        column_names: Sequence[str] | None = None,
        partial_last_step: bool = False,
        breaks: Sequence[float] = (),
        loop: str | None = None,
    ) -> None:
        if loop is not None and loop not in LOOPS:
            raise ValueError(f"loop {loop!r}: expected one of {', '.join(LOOPS)}")
        self.loop = loop
        self.grid = TimeGrid.from_seconds(start_time, stop_time, step_size, partial_last_step=partial_last_step,
                                          breaks=breaks)
        if algorithm not in (GAUSS_SEIDEL, JACOBI):
            raise ValueError(f"algorithm {algorithm!r}: expected {GAUSS_SEIDEL} or {JACOBI}")
        self.algorithm = algorithm
        self.components = list(components)
        names = [c.name for c in self.components]
        if len(set(names)) != len(names):
            raise ValueError(f"component names must be unique: {names}")
        self.links = [as_link(link) for link in links]
        self._check_links()
        # Only held (non-continuous) outputs and those of direct feedthrough are passed on within a
        # Gauss-Seidel step: only they order the components.
        self.order, self.feedthrough = coupling(self.components, self.links, algorithm, order)
        decimation = dict(decimation or {})
        unknown = sorted(set(decimation) - set(names))
        if unknown:
            raise ValueError(f"decimation for unknown component(s) {unknown}")
        for n, d in decimation.items():
            if not isinstance(d, int) or d < 1:
                raise ValueError(f"decimation of {n!r} = {d!r}: expected an integer >= 1")
        self.decimation = {n: decimation.get(n, 1) for n in names}
        if output_interval is None:
            self.output_every = 1
        else:
            self.output_every = whole_multiple(to_ns(output_interval, "output interval"), self.grid.step_ns,
                                               "output interval", "step size")
        self.record = list(record) if record is not None else [
            f"{c.name}.{v.name}" for c in self.components for v in c.variables.values() if v.causality == "output"
        ]
        if column_names is not None and len(column_names) != len(self.record):
            raise ValueError(f"column_names: {len(column_names)} names for {len(self.record)} recorded variables")
        self.column_names = list(column_names) if column_names is not None else None
        self.parameters = self._checked_parameters(parameters or {})
        self.observers = list(observers)
        self.timing = bool(timing)
        self.recorder = ArrayRecorder() if keep_in_memory else None
        if self.recorder is not None:
            self.observers.append(self.recorder)

    def _checked_parameters(self, parameters: Mapping[str, Mapping[str, Value]]) -> dict[str, dict[str, Value]]:
        """The values converted to their variables' types; ValueError naming every bad one, before
        anything runs (an Integer beyond 32 bits would otherwise be wrapped by ctypes)."""
        by_name = {c.name: c for c in self.components}
        out: dict[str, dict[str, Value]] = {}
        problems = []
        for comp, values in parameters.items():
            c = by_name.get(comp)
            if c is None:
                problems.append(f"unknown component {comp!r}")
                continue
            out[comp] = {}
            for name, value in values.items():
                var = c.variables.get(name)
                if var is None:
                    problems.append(f"component {comp!r} has no variable {name!r}{did_you_mean(name, c.variables)}")
                    continue
                try:
                    out[comp][name] = convert(var, value)
                except ValueError as exc:
                    problems.append(f"{comp}.{exc}")
        if problems:
            raise ValueError("invalid parameters: " + "; ".join(problems))
        return out

    def _check_links(self) -> None:
        by_name = {c.name: c for c in self.components}
        problems, driven = [], {}
        for link in self.links:
            for comp, var, causality in ((link.src, link.src_var, "output"), (link.dst, link.dst_var, "input")):
                c = by_name.get(comp)
                if c is None:
                    problems.append(f"{link}: unknown component {comp!r}")
                elif var not in c.variables:
                    problems.append(f"{link}: component {comp!r} has no variable {var!r}")
                elif c.variables[var].causality != causality:
                    problems.append(f"{link}: {comp}.{var} is a {c.variables[var].causality}, expected an {causality}")
            if (link.dst, link.dst_var) in driven:
                problems.append(f"{link}: input {link.dst}.{link.dst_var} is driven twice (also by {driven[(link.dst, link.dst_var)]})")
            driven[(link.dst, link.dst_var)] = link
        if problems:
            raise ValueError("invalid links:\n  " + "\n  ".join(problems))

    # -- building the run -------------------------------------------------------------------------
    def _slots(self) -> tuple[list[Slot], list[tuple[int, int]], list[Column]]:
        index = {c.name: i for i, c in enumerate(self.components)}
        outs: list[list[str]] = [[] for _ in self.components]

        def out_pos(i: int, var: str) -> int:
            if var not in outs[i]:
                outs[i].append(var)
            return outs[i].index(var)

        ins: list[list[tuple[str, int, int]]] = [[] for _ in self.components]
        for link in self.links:
            s = index[link.src]
            ins[index[link.dst]].append((link.dst_var, s, out_pos(s, link.src_var)))
        recorded, columns = [], []
        for name in self.record:
            comp, _, var = name.partition(".")
            if comp not in index or var not in self.components[index[comp]].variables:
                raise ValueError(f"cannot record {name!r}: no such component variable")
            i = index[comp]
            recorded.append((i, out_pos(i, var)))
            v = self.components[i].variables[var]
            columns.append(Column(name if self.column_names is None else self.column_names[len(columns)],
                                  v.type, v.unit))
        linked = {(link.src, link.src_var) for link in self.links}
        slots = []
        for i, c in enumerate(self.components):
            through = [(c.name, v) in self.feedthrough for v in outs[i]]
            slot = Slot(c.name, c, self.decimation[c.name], [n for n, _, _ in ins[i]], outs[i],
                        [is_held(c.variables[v]) and not ft for v, ft in zip(outs[i], through)],
                        [p for p, v in enumerate(outs[i]) if through[p] and (c.name, v) in linked])
            slot.in_sources = [(s, p) for _, s, p in ins[i]]
            slot.in_values = [None] * len(slot.in_names)
            slots.append(slot)
        return slots, recorded, columns

    def n_rows(self) -> int:
        """Rows of a run to the stop time (fewer if a component ends it earlier)."""
        return self.grid.n_rows(self.output_every)

    # -- running ----------------------------------------------------------------------------------
    def run(self) -> SimulationResult:
        grid = self.grid
        slots, recorded, columns = self._slots()
        by_name = {s.name: s for s in slots}
        stepper = Stepper(slots, grid, self.algorithm, [slots.index(by_name[n]) for n in self.order])
        order = [by_name[n] for n in self.order]
        t0, t_end = grid.time(0), grid.stop_time
        phase, n = "instantiation", 0
        ok = False
        ran = "python"
        timing = RunTiming(calls=StepTimes(names=[s.name for s in slots]) if self.timing else None)
        wall = _time.perf_counter()
        started: list = []

        # A row is a few slices of the slots' output lists: runs of recorded outputs that are
        # consecutive in one slot's outputs are copied as one slice.
        segments: list[list] = []
        for i, p in recorded:
            if segments and segments[-1][0] is slots[i] and segments[-1][2] == p:
                segments[-1][2] = p + 1
            else:
                segments.append([slots[i], p, p + 1])
        # (slot, None, None) when the whole output list is recorded: no slice to copy
        segments = [(slot, a, b) if (a, b) != (0, len(slot.out_names)) else (slot, None, None)
                    for slot, a, b in segments]
        observers = self.observers
        rows = [0]

        def row(t: float) -> None:
            values = []
            for slot, a, b in segments:
                values += slot.outputs if a is None else slot.outputs[a:b]
            for obs in observers:
                obs.record(t, values)
            rows[0] += 1

        blocks = RowBlocks(recorded, self._block_writer(columns, rows))

        try:
            for s in slots:
                stepper.current = s
                started.append(s)  # free() also cleans up after a failed instantiation
                s.component.instantiate(t0, t_end)
            phase = "parameters"
            for s in slots:
                values = self.parameters.get(s.name)
                if values:
                    stepper.current = s
                    s.component.setter(list(values))(list(values.values()))
            phase = "initialization"
            for s in slots:
                stepper.current = s
                s.set_inputs = s.component.setter(s.in_names) if s.in_names else None
                s.get_outputs = s.component.getter(s.out_names)
                if s.through:
                    s.get_through = s.component.getter([s.out_names[p] for p in s.through])
                s.component.enter_initialization_mode()
            # Propagate initial values through the connections, one pass per component (libcosim).
            for s in order:
                stepper.read_outputs(s)
            for _ in slots:
                for s in order:
                    if s.in_names:
                        stepper.current = s
                        s.set_inputs([slots[src].outputs[p] for src, p in s.in_sources])
                    stepper.read_outputs(s)
            for s in order:
                stepper.current = s
                s.component.exit_initialization_mode()
            for s in slots:
                stepper.read_outputs(s)
            stepper.transfer_all()
            for obs in self.observers:
                obs.start(columns, self.n_rows())
            row(t0)
            phase = "step"
            timing.setup = _time.perf_counter() - wall
            ran = stepper.run(self.output_every, row, timing.calls if self.timing else None, blocks, self.loop)
            timing.steps = _time.perf_counter() - wall - timing.setup
            if stepper.end is not None:
                LOG.info("%s", stepper.end)
            phase, n = "termination", grid.n_steps
            for s in slots:
                stepper.current = s
                s.component.terminate()
            ok = True
        except FmiCallError as exc:
            if phase == "step":
                n = stepper.n
            comp = stepper.current
            raise SimulationError(comp.name, grid.time(n), exc.function, exc.status,
                                  comp.component.last_log_message(), phase,
                                  getattr(exc, "detail", "") if exc.status <= WORST_SUCCESS else "") from exc
        finally:
            finish_error = None  # a result file that could not be written (disk full): raised once all is freed
            for obs in self.observers:
                try:
                    obs.finish(ok)
                except Exception as exc:  # noqa: BLE001 - a failing observer must not hide the run's error
                    if ok:
                        finish_error = finish_error or exc
                    else:
                        LOG.exception("observer failed while finishing a failed run")
            interrupt = None
            for s in reversed(started):
                try:
                    s.component.free()
                except Exception:  # noqa: BLE001 - free the others all the same
                    LOG.exception("freeing component %r failed", s.name)
                except KeyboardInterrupt as exc:  # a second Ctrl-C: free the others, then stop
                    interrupt = exc
            if interrupt is not None:
                raise interrupt
            if finish_error is not None:
                raise finish_error
        wall = _time.perf_counter() - wall
        timing.finish = wall - timing.setup - timing.steps
        return SimulationResult(
            data=self.recorder.data if self.recorder is not None else None,
            columns=columns,
            algorithm=self.algorithm,
            order=list(self.order),
            grid=grid,
            rows=rows[0],
            wall_time=wall,
            decimation={k: v for k, v in self.decimation.items() if v != 1},
            timing=timing,
            end=stepper.end,
            loop=ran,
        )

    def _block_writer(self, columns: Sequence[Column], rows: list):
        """``write(block)`` for the compiled loop's rows (:class:`RowBlocks`): each observer's
        ``record_rows`` where it has one, else its ``record`` per row with the values as Python
        gives them (an Integer an int, a Boolean a bool)."""
        observers = self.observers
        kinds = [int if c.type in ("Integer", "Enumeration") else bool if c.type == "Boolean" else float
                 for c in columns]
        floats = all(k is float for k in kinds)

        def write(block) -> None:
            for obs in observers:
                record_rows = getattr(obs, "record_rows", None)
                if record_rows is not None:
                    record_rows(block)
                    continue
                for r in block.tolist():
                    obs.record(r[0], r[1:] if floats else [k(v) for k, v in zip(kinds, r[1:])])
            rows[0] += len(block)
        return write
