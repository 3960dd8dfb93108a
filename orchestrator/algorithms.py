"""Time grid and stepping algorithms (fixed step, integer time, decimation).

Time is an integer count of nanoseconds, as in libcosim: ``t_n = (start_ns + n * step_ns) / 1e9``
is computed afresh for every step (never accumulated), and a component is asked to step by
``t_{n+d} - t_n``, so that ``t_n + h`` lands exactly on ``t_{n+d}`` in floating point.  A
component with decimation factor ``d`` steps at base steps ``n`` with ``n % d == 0``, by ``d``
base steps.

What an output means.  After ``fmi2DoStep(t, h)`` a *continuous* output is the value at
``t + h``.  A *discrete* output (FMI variability ``discrete``: a sampled value, held between
sample instants) is the value computed at ``t`` from the inputs at ``t`` and held over the step;
the sampled controller's ``u(k)`` is such a value.

* **Jacobi** (fmpy's SSP runner, libcosim, Ecos): every component due at ``t_n`` gets the outputs
  all components had at ``t_n`` before anyone stepped; all step; then outputs are read and
  transferred.  As in libcosim, a connection between components of factors ``a`` and ``b``
  transfers at base steps that are multiples of ``lcm(a, b)``.  A sampled loop gets one
  communication step of extra delay: the plant integrates ``[t_k, t_k + h]`` with ``u(k-1)``.
* **Gauss-Seidel**: components step one after the other in :func:`dependency_order` and every
  input gets its source's value *at* ``t_n``: for a continuous output, the value before its
  source stepped; for a discrete output, the value its source computed at ``t_n`` (the source
  steps first, so no delay).  Only connections from discrete outputs order the components.
  With the paper's loop: the controller computes ``u(k)`` from ``theta_m(t_k)`` and
  ``theta_ref(t_k)``, and the plant integrates ``[t_k, t_k + h]`` with that ``u(k)`` and
  ``T_d(t_k)``: the sampled loop without extra delay.  (Classic Gauss-Seidel would hand the
  controller ``theta_ref(t_k + h)`` from a source stepped before it: a preview of one step.)
  A continuous output of a decimated component becomes visible when its step of ``d`` base
  steps is over; a discrete one at once.  An output of *direct feedthrough* (its ModelStructure
  says it depends on a driven input: :func:`direct_feedthrough`) is read after its component's
  inputs at ``t_n`` are set and before it steps, and that value is passed on: its component steps
  first, and a loop of such outputs is an :class:`AlgebraicLoopError` (:func:`coupling`).

A component that ends the simulation (fmi2DoStep's Discard with fmi2Terminated:
:class:`~orchestrator.errors.SimulationEnded`) ends the run after the step it came in
(:meth:`Stepper._end` says where).  A single FMU's grid may also hold its input change times and
a shorter last step (:class:`TimeGrid`).  This module is the one place of these semantics: its
Python loops are the reference, and ``steploop.c`` (:meth:`Stepper.run`'s compiled loop, for
FMI 2.0 binaries) repeats them step for step without a Python call per step.
"""
from __future__ import annotations

import functools
import logging
import math
import time
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

from .errors import WORST_SUCCESS, SimulationEnded

LOG = logging.getLogger("orchestrator")
NS_PER_S = 1_000_000_000
JACOBI = "jacobi"
GAUSS_SEIDEL = "gauss-seidel"
ALGORITHMS = (GAUSS_SEIDEL, JACOBI)


#: the loops that :meth:`Stepper.run` can take: the compiled one where it can, or the Python one
LOOPS = ("compiled", "python")
#: base steps per call of the compiled loop, and rows per block it hands to the observers: the
#: rhythm of the progress bar and of the result writers (Ctrl-C is seen before every step)
CHUNK_STEPS = 4096
CHUNK_ROWS = 4096
#: times (ns) the compiled loop computes in 64-bit integers: far beyond any run, below overflow
_COMPILED_NS = 2 ** 62

#: the largest time point, in ns: a signed 64-bit count, as libcosim's time (about 292 years).
#: Beyond it a float time is no longer an integer count (1e300 s is inf ns) and no run could end.
MAX_NS = 2 ** 63 - 1


def to_ns(seconds: float, what: str) -> int:
    """``seconds`` as an integer number of nanoseconds; ValueError if it is not a whole number,
    rounds to 0 ns without being 0, or lies beyond +-``MAX_NS``."""
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not math.isfinite(seconds):
        raise ValueError(f"{what} = {seconds!r} is not a finite number of seconds")
    exact = seconds * NS_PER_S
    if not abs(exact) <= MAX_NS:
        raise ValueError(f"{what} = {seconds!r} s is beyond the range of the time grid "
                         f"(+-{MAX_NS / NS_PER_S:.4g} s: 64-bit nanoseconds, as libcosim)")
    if seconds != 0 and abs(exact) < 0.5:
        raise ValueError(f"{what} = {seconds!r} s rounds to 0 ns: the time grid's resolution is 1 ns")
    ns = round(exact)
    if abs(exact - ns) > max(1e-3, 1e-12 * abs(exact)):
        raise ValueError(f"{what} = {seconds!r} s is not a whole number of nanoseconds")
    return ns


def whole_multiple(value_ns: int, base_ns: int, what: str, base_what: str) -> int:
    """``value_ns / base_ns`` when it is a positive integer, else ValueError naming both."""
    if value_ns <= 0 or value_ns % base_ns:
        raise ValueError(
            f"{what} = {value_ns / NS_PER_S!r} s must be a positive whole multiple of "
            f"{base_what} = {base_ns / NS_PER_S!r} s (ratio {value_ns / base_ns:.6g})"
        )
    return value_ns // base_ns


def nearest_stop_times(start_ns: int, stop_ns: int, step_ns: int) -> tuple[float, float]:
    """The whole numbers of steps from ``start_ns`` just before and after ``stop_ns`` (s)."""
    below = start_ns + (stop_ns - start_ns) // step_ns * step_ns
    return below / NS_PER_S, (below + step_ns) / NS_PER_S


@dataclass(frozen=True)
class TimeGrid:
    """The communication points of a run: ``start_ns + k * step_ns`` for ``k = 0, 1, ...`` (the
    regular points), then, only where asked for, a shorter last step to ``stop_ns`` and extra
    points ``breaks`` between regular ones (an input's change times).  ``n_steps`` counts every
    communication step.  With neither, it is the plain fixed-step grid."""

    start_ns: int
    step_ns: int
    n_steps: int
    stop_ns: int | None = None  # None: start_ns + n_steps * step_ns
    breaks: tuple[int, ...] = ()

    @classmethod
    def from_seconds(cls, start_time: float, stop_time: float, step_size: float, *, partial_last_step: bool = False,
                     breaks: Sequence[float] = ()) -> "TimeGrid":
        """The grid from ``start_time`` to ``stop_time`` by ``step_size`` (s).  ``stop - start``
        must be a whole number of steps unless ``partial_last_step``; ``breaks`` (s) are extra
        communication points, those outside (start, stop) or on a regular point dropped."""
        start = to_ns(start_time, "start time")
        stop = to_ns(stop_time, "stop time")
        step = to_ns(step_size, "step size")
        if step <= 0:
            raise ValueError(f"step size = {step_size!r} s: expected a number > 0")
        if stop < start:
            raise ValueError(f"stop time {stop_time!r} s is before the start time {start_time!r} s")
        regular, rest = divmod(stop - start, step)
        if rest and not partial_last_step:
            below, above = nearest_stop_times(start, stop, step)
            raise ValueError(
                f"stop time - start time = {(stop - start) / NS_PER_S!r} s is not a whole number of steps "
                f"of {step_size!r} s ({(stop - start) / step:.6g} steps): the nearest stop times are "
                f"{below!r} s and {above!r} s"
            )
        points = sorted({b for b in (round(float(t) * NS_PER_S) for t in breaks)
                         if start < b < stop and (b - start) % step})
        if not rest and not points:
            return cls(start, step, regular)
        return cls(start, step, regular + (1 if rest else 0) + len(points), stop, tuple(points))

    @property
    def uniform(self) -> bool:
        """Every step is ``step_ns`` long (the only grid on which decimation is defined)."""
        return self.stop_ns is None

    @property
    def end_ns(self) -> int:
        return self.start_ns + self.n_steps * self.step_ns if self.stop_ns is None else self.stop_ns

    def segments(self, every: int = 1) -> list[tuple[int, int, int, int, int]]:
        """The steps as runs of equal steps: ``(t0_ns, dt_ns, m, offset, modulus)``, steps ``i =
        0 .. m-1`` from ``t0_ns + i*dt_ns`` to ``t0_ns + (i+1)*dt_ns``, whose end gets a row when
        ``(offset + i) % modulus == 0`` (and the last).  Rows: on the regular points that are
        multiples of ``every`` steps; on the other points only when ``every`` is 1."""
        start, step = self.start_ns, self.step_ns
        if self.stop_ns is None:
            return [(start, step, self.n_steps, 1, every)]
        never = self.n_steps + 2  # (1 + i) % never is never 0: no row
        odd = (0, 1) if every == 1 else (1, never)
        out: list[tuple[int, int, int, int, int]] = []
        t, k = start, 0  # the point reached, and the last regular point at or before it
        for p in (*self.breaks, self.stop_ns):
            regular = start + k * step
            if t != regular and regular + step <= p:  # from a break point on to the next regular point
                k += 1
                out.append((t, regular + step - t, 1, k, every))
                t = regular = regular + step
            if t == regular and p - t >= step:  # whole steps
                m = (p - t) // step
                out.append((t, step, m, k + 1, every))
                k += m
                t = start + k * step
            if t < p:  # to a break point, or the last, shorter step to the stop
                out.append((t, p - t, 1, *odd))
                t = p
        return out

    def points_ns(self) -> list[int]:
        """Every communication point (ns), the start first (for the irregular grids of a single
        FMU; a uniform grid has :meth:`time`)."""
        out = [self.start_ns]
        for t0, dt, m, _, _ in self.segments():
            out += [t0 + (i + 1) * dt for i in range(m)]
        return out

    def time(self, n: int) -> float:
        """Communication point ``n`` in seconds."""
        if self.stop_ns is None or n == 0:
            return (self.start_ns + n * self.step_ns) / NS_PER_S
        for t0, dt, m, _, _ in self.segments():
            if n <= m:
                return (t0 + n * dt) / NS_PER_S
            n -= m
        return self.end_ns / NS_PER_S

    def n_rows(self, every: int = 1) -> int:
        """Rows of a run that records every ``every``-th regular point (the start and the end too)."""
        segments = self.segments(every)
        rows = 1 + sum((offset + m - 1) // modulus - (offset - 1) // modulus for _, _, m, offset, modulus in segments)
        _, _, m, offset, modulus = segments[-1]
        if self.n_steps and (offset + m - 1) % modulus:
            rows += 1  # the end is always recorded
        return rows

    @property
    def stop_time(self) -> float:
        return self.end_ns / NS_PER_S


@dataclass(frozen=True)
class Link:
    """Output ``src_var`` of component ``src`` drives input ``dst_var`` of component ``dst``."""

    src: str
    src_var: str
    dst: str
    dst_var: str

    def __str__(self) -> str:
        return f"{self.src}.{self.src_var} -> {self.dst}.{self.dst_var}"


class AlgebraicLoopError(ValueError):
    """Components that Gauss-Seidel cannot order: outputs that depend on their own value within a
    step through direct feedthrough (``cycle``: the variables around the loop, ``C.V`` names)."""

    def __init__(self, cycle: Sequence[str], message: str):
        self.cycle = list(cycle)
        super().__init__(message)


def feedthrough_cycle(links: Sequence[Link], depends: Mapping[tuple[str, str], Sequence[str]]) -> list[str] | None:
    """A loop of variables ``C.V`` that each depend on the one before within a communication step,
    or None: through the links (output to input) and each component's direct feedthrough
    ``depends[(component, output)]`` (the inputs it depends on, its ModelStructure).  The loop is
    given from its first variable back to it."""
    graph: dict[str, list[str]] = {}
    for link in links:
        graph.setdefault(f"{link.src}.{link.src_var}", []).append(f"{link.dst}.{link.dst_var}")
    for (comp, out), inputs in depends.items():
        for u in inputs:
            graph.setdefault(f"{comp}.{u}", []).append(f"{comp}.{out}")
    state: dict[str, int] = {}  # 1 on the path, 2 done
    for root in graph:
        if state.get(root):
            continue
        path, stack = [root], [iter(graph.get(root, ()))]
        state[root] = 1
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                stack.pop()
            elif state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            elif not state.get(nxt):
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(graph.get(nxt, ())))
    return None


def direct_feedthrough(components: Sequence, links: Sequence[Link]) -> dict[tuple[str, str], list[str]]:
    """``{(component, output): [inputs]}``: the continuous outputs that depend within a
    communication step on inputs that ``links`` drive, by each component's ModelStructure
    (``VariableInfo.depends_on``; ``None``, no declaration, means every input, as FMI 2.0 says).
    Only these outputs are passed on within a Gauss-Seidel step as values at ``t_n`` read after
    the inputs are set, before the step.

    A discrete output is never read before its FMU's step, declared dependencies or not: it is
    the value its FMU computes at ``t_n`` from the inputs at ``t_n`` (a sampled controller's
    u(k)), so it is passed on after that step, which is the same-step value a feedthrough needs.
    Read before the step it would be the previous sample's: pythonfmu declares no dependencies,
    which FMI 2.0 reads as "every input", and every pythonfmu controller would lag a sample."""
    driven = {(link.dst, link.dst_var) for link in links}
    out: dict[tuple[str, str], list[str]] = {}
    for c in components:
        inputs = [n for n, v in c.variables.items() if v.causality == "input" and (c.name, n) in driven]
        if not inputs:
            continue
        for name, v in c.variables.items():
            if v.causality != "output" or v.variability != "continuous":
                continue
            declared = getattr(v, "depends_on", ())
            deps = inputs if declared is None else [u for u in declared if u in inputs]
            if deps:
                out[(c.name, name)] = deps
    return out


def dependency_order(names: Sequence[str], links: Sequence[Link], preferred: Sequence[str] | None = None,
                     strict: Sequence[Link] = ()) -> list[str]:
    """An order in which every component comes after the components that drive it by ``links``.

    The master passes the links from held (discrete) outputs as ``links`` and those from outputs
    of direct feedthrough as ``strict``.  A loop of ``links`` has no such order: it is opened at
    the component listed first (in ``preferred``, by default ``names``, i.e. the SSD's element
    order) among those whose ``strict`` sources are placed; a loop of ``strict`` links cannot be
    opened and is an :class:`AlgebraicLoopError`.  Ties too follow the preferred order.
    """
    rank = {n: i for i, n in enumerate(preferred if preferred is not None else names)}
    missing = [n for n in names if n not in rank]
    if missing or len(rank) != len(names) or set(rank) != set(names):
        raise ValueError(f"the order {list(preferred or [])} must name each component once: {sorted(names)}")
    sources: dict[str, set[str]] = {n: set() for n in names}
    needed: dict[str, set[str]] = {n: set() for n in names}
    for link in links:
        if link.src != link.dst:
            sources[link.dst].add(link.src)
    for link in strict:
        if link.src != link.dst:  # a component's output to its own input: feedthrough_cycle judges it
            needed[link.dst].add(link.src)
            sources[link.dst].add(link.src)
    order: list[str] = []
    placed: set[str] = set()
    remaining = sorted(names, key=rank.__getitem__)
    while remaining:
        ready = [n for n in remaining if sources[n] <= placed]
        if not ready:
            ready = [n for n in remaining if needed[n] <= placed]
        if not ready:
            loop = [link for link in strict if link.src in remaining and link.dst in remaining]
            raise AlgebraicLoopError(
                [str(link) for link in loop],
                "components that feed each other through direct feedthrough (outputs their ModelStructure "
                f"says depend on inputs within the step): {'; '.join(map(str, loop))}; Gauss-Seidel steps whole "
                "components and cannot order them (--algorithm jacobi couples them with a step of delay)")
        pick = ready[0]
        order.append(pick)
        placed.add(pick)
        remaining.remove(pick)
    return order


def algebraic_loop_message(cycle: Sequence[str]) -> str:
    """What an algebraic loop through direct feedthrough is, for the error of ``cycle``."""
    return (f"algebraic loop through direct feedthrough: {' -> '.join(cycle)} (each output depends on the "
            "input before it within the step, by its FMU's ModelStructure; an output without declared "
            "dependencies depends on every input, as FMI 2.0 says): Gauss-Seidel cannot order it; "
            "--algorithm jacobi couples it with a step of delay")


def coupling(components: Sequence, links: Sequence[Link], algorithm: str, preferred: Sequence[str] | None = None
             ) -> tuple[list[str], dict[tuple[str, str], list[str]]]:
    """(the step order, the outputs of direct feedthrough) of ``components`` (objects with
    ``name`` and ``variables``) coupled by ``links``: the one decision the master and the checks
    share.  Gauss-Seidel orders by the links from held (non-continuous) outputs and from outputs
    of direct feedthrough (:func:`direct_feedthrough`); an algebraic loop is an
    :class:`AlgebraicLoopError`.  Under Jacobi the order is only that of initialization, by the
    held outputs, and no output is passed on within a step."""
    names = [c.name for c in components]
    by_name = {c.name: c for c in components}
    if algorithm != GAUSS_SEIDEL:  # the order of initialization only: by the held outputs, as always
        held = [link for link in links if by_name[link.src].variables[link.src_var].variability != "continuous"]
        return dependency_order(names, held, preferred), {}
    feedthrough = direct_feedthrough(components, links)
    cycle = feedthrough_cycle(links, feedthrough)
    if cycle is not None:
        raise AlgebraicLoopError(cycle, algebraic_loop_message(cycle))
    strict = [link for link in links if (link.src, link.src_var) in feedthrough]
    held = [link for link in links if (link.src, link.src_var) not in feedthrough
            and by_name[link.src].variables[link.src_var].variability != "continuous"]
    return dependency_order(names, held, preferred, strict=strict), feedthrough


class Slot:
    """One component in a run: its accessors, decimation factor and the values it exchanges.

    ``outputs`` are the values other components see now; ``held[i]`` is True for an output that
    is not continuous and not of direct feedthrough (visible in Gauss-Seidel as soon as its
    component has stepped); ``through`` are the positions of the outputs of direct feedthrough
    that feed other components (read in Gauss-Seidel after the inputs are set, before the step,
    by ``get_through``)."""

    __slots__ = ("name", "component", "factor", "in_names", "in_sources", "in_values", "set_inputs",
                 "out_names", "outputs", "get_outputs", "held", "pending", "through", "get_through")

    def __init__(self, name, component, factor: int, in_names, out_names, held=None, through=()):
        self.name = name
        self.component = component
        self.factor = factor
        self.in_names = list(in_names)
        self.in_sources: list[tuple[int, int]] = []  # (slot index, position in its outputs)
        self.in_values: list = []
        self.out_names = list(out_names)
        self.held = list(held) if held is not None else [False] * len(self.out_names)
        self.through = list(through)
        self.outputs: list = []
        self.pending: list | None = None
        self.set_inputs = None
        self.get_outputs = None
        self.get_through = None


@dataclass(frozen=True)
class RunEnd:
    """A run that a component ended before its stop time (fmi2DoStep returned Discard and the FMU
    reports fmi2Terminated): ``component`` asked for it at ``requested`` (its
    fmi2LastSuccessfulTime, s); the run ended at ``time`` (s), its last row."""

    component: str
    requested: float
    time: float
    #: how the component said so, in its FMI version's words
    reason: str = "fmi2DoStep returned Discard with fmi2Terminated true"

    def __str__(self) -> str:
        at = "" if self.requested == self.time else (
            f"; the run ends at {self.time!r} s, the last communication point every component reached")
        return (f"component {self.component!r} ended the simulation at t = {self.requested!r} s "
                f"({self.reason}){at}")


@dataclass(frozen=True)
class RowBlocks:
    """Where the compiled loop's rows go: ``recorded`` lists the (slot index, output position) of
    each column; ``write(block)`` takes a float64 array of rows (time, then each column's value as
    a double: an Integer exactly, a Boolean as 0/1)."""

    recorded: Sequence[tuple[int, int]]
    write: Callable


class StepTimes:
    """Seconds spent in each component's FMI calls during the steps (``Master(timing=True)``).

    ``do_step[name]``, ``set_inputs[name]`` and ``get_outputs[name]`` are sums over the run (s);
    ``calls[name]`` counts the doStep calls.  Reading the clock around a call costs time outside
    the call too: ``clock_cost`` (s per timed call, measured when the run starts) times
    ``timed_calls`` is that cost, which :meth:`RunTiming.outside_do_step` leaves out."""

    __slots__ = ("do_step", "set_inputs", "get_outputs", "calls", "timed_calls", "clock_cost")

    def __init__(self, names: Sequence[str]):
        self.do_step = dict.fromkeys(names, 0.0)
        self.set_inputs = dict.fromkeys(names, 0.0)
        self.get_outputs = dict.fromkeys(names, 0.0)
        self.calls = dict.fromkeys(names, 0)
        self.timed_calls = 0
        self.clock_cost = _clock_cost()


def _timed(function, table: dict, name: str, times: "StepTimes", calls: dict | None = None):
    clock = time.perf_counter

    def timed(*args):
        t0 = clock()
        try:
            return function(*args)
        finally:
            table[name] += clock() - t0
            times.timed_calls += 1
            if calls is not None:
                calls[name] += 1
    return timed


@functools.lru_cache(maxsize=None)
def _clock_cost(n: int = 4000) -> float:
    """Seconds a timed call costs more than the bare call (median of 5 loops of ``n``; measured
    once per process)."""
    def bare(*args):
        return None

    probe = StepTimes.__new__(StepTimes)
    probe.timed_calls = 0
    table, calls = {"x": 0.0}, {"x": 0}
    timed = _timed(bare, table, "x", probe, calls)
    costs = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            bare(0.0, 0.0)
        t1 = time.perf_counter()
        for _ in range(n):
            timed(0.0, 0.0)
        t2 = time.perf_counter()
        costs.append(((t2 - t1) - (t1 - t0)) / n)
    return max(0.0, sorted(costs)[2])


class Stepper:
    """Advances a list of :class:`Slot` over the grid with the chosen algorithm.

    ``current`` names the component being called and ``n`` the step being taken, for the
    master's error boundary.  :meth:`run` is the hot loop of a simulation: everything it needs
    per step is looked up once, before the first step.  A component that ends the simulation
    (:class:`~orchestrator.errors.SimulationEnded`) ends the run after the step it came
    in: ``end`` then says where (:meth:`_end`).
    """

    def __init__(self, slots: list[Slot], grid: TimeGrid, algorithm: str, order: Sequence[int]):
        if algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm {algorithm!r}: expected one of {', '.join(ALGORITHMS)}")
        if not grid.uniform and any(s.factor != 1 for s in slots):
            raise ValueError("decimation needs a grid of equal steps (no input change times, no shorter last step)")
        self.slots = slots
        self.grid = grid
        self.algorithm = algorithm
        self.order = list(order)
        self.current: Slot | None = None
        self.n = 0
        self.end: RunEnd | None = None
        # Jacobi transfers, each at base-step counts that are multiples of lcm(source, target)
        self.transfers = [
            (math.lcm(slots[src].factor, dst.factor), dst, k, slots[src], pos)
            for dst in slots for k, (src, pos) in enumerate(dst.in_sources)
        ]
        # Gauss-Seidel: positions of held outputs, per slot (all, none, or a list)
        self._held = [("all" if all(s.held) else "none" if not any(s.held) else [i for i, h in enumerate(s.held) if h])
                      for s in slots]

    def transfer_all(self) -> None:
        """Copy every connected output to its input (after initialization: all of them)."""
        for _, dst, k, src, pos in self.transfers:
            dst.in_values[k] = src.outputs[pos]

    def read_outputs(self, slot: Slot) -> None:
        self.current = slot
        slot.outputs = slot.get_outputs()

    def _calls(self, slot: Slot, times: StepTimes | None):
        """(set_inputs or None, do_step, get_outputs) of ``slot``, timed if ``times`` is given."""
        set_inputs = slot.set_inputs if slot.in_names else None
        do_step, get_outputs = slot.component.do_step, slot.get_outputs
        if times is not None:
            if set_inputs is not None:
                set_inputs = _timed(set_inputs, times.set_inputs, slot.name, times)
            do_step = _timed(do_step, times.do_step, slot.name, times, times.calls)
            get_outputs = _timed(get_outputs, times.get_outputs, slot.name, times)
        return set_inputs, do_step, get_outputs

    def run(self, every: int, record: Callable[[float], None], times: StepTimes | None = None,
            rows: RowBlocks | None = None, loop: str | None = None) -> str:
        """Take every step of the grid; ``record(t)`` after each ``every``-th regular step and the
        last.  With ``rows``, the compiled loop takes the steps where it can (every component an
        FMI 2.0 binary it can call, no String among the values exchanged or recorded), writing its
        rows a block at a time to ``rows.write``; ``loop`` "python" (or the environment's
        ``DMSERVO_MASTER_LOOP=python``) takes the Python loop, "compiled" requires the compiled one
        (ValueError saying why it cannot).  Returns the loop that ran: "compiled" or "python"."""
        from . import compiled

        if loop is not None and loop not in LOOPS:
            raise ValueError(f"loop {loop!r}: expected one of {', '.join(LOOPS)}")
        if loop is None:
            loop = "python" if compiled.python_loop_asked() else None
        if rows is not None and loop != "python":
            fast, why = self._compiled_loop(every, rows, times)
            if fast is not None:
                self._run_compiled(fast, record, rows, times)
                return "compiled"
            if loop == "compiled":
                raise ValueError(f"the compiled loop cannot run this system: {why}")
            LOG.debug("the Python loop: %s", why)
        elif loop == "compiled":
            raise ValueError("the compiled loop needs its rows as blocks (RowBlocks)")
        if self.algorithm == JACOBI:
            self._run_jacobi(every, record, times)
        else:
            self._run_gauss_seidel(every, record, times)
        return "python"

    def _compiled_loop(self, every: int, rows: RowBlocks, times: StepTimes | None):
        """(a ``_steploop.Loop`` over the slots as they are after initialization, None) or (None,
        why the compiled loop cannot take them)."""
        from . import compiled

        module = compiled.load()
        if module is None:
            return None, "it could not be compiled (see the warning above)"
        grid, slots = self.grid, self.slots
        largest = max((s.factor for s in slots), default=1)
        if max(abs(grid.start_ns), abs(grid.end_ns) + largest * grid.step_ns) >= _COMPILED_NS:
            return None, f"times beyond {_COMPILED_NS} ns"
        specs = []
        for s in slots:
            make = getattr(s.component, "compiled_slot", None)
            spec = make(s.in_names, s.out_names, s.through) if make is not None else None
            if spec is None:
                return None, (f"component {s.name!r} is not an FMI 2.0 or 3.0 binary it can call with these values "
                              "(an input table, a String, a do_step of its own)")
            specs.append(spec)
        # Values cross as doubles: exact for an fmi2Integer or fmi2Boolean.  A Real into an Integer
        # or Boolean input never gets here: initialization sets every input once, through the
        # adapter, which refuses it (Fatal).
        index = {id(s): i for i, s in enumerate(slots)}
        loop = module.Loop(
            module.JACOBI if self.algorithm == JACOBI else module.GAUSS_SEIDEL,
            [(spec["instance"], spec["do_step"], spec["release_gil"], s.factor, spec["sets"], spec["gets"],
              spec["throughs"], len(s.in_names), list(s.in_sources), list(s.held), spec["kinds"], list(s.outputs),
              list(s.in_values), spec["on_failure"], spec.get("fmi_version", 2)) for s, spec in zip(slots, specs)],
            list(self.order),
            [(k, index[id(dst)], pin, index[id(src)], pos) for k, dst, pin, src, pos in self.transfers],
            grid.segments(every), grid.start_ns, grid.step_ns, grid.n_steps, list(rows.recorded),
            times is not None, WORST_SUCCESS, SimulationEnded)
        return loop, None

    def _run_compiled(self, loop, record, rows: RowBlocks, times: StepTimes | None) -> None:
        """Run the compiled ``loop`` to its end, handing its rows to ``rows.write`` a block at a
        time; afterwards the slots hold its outputs, and a component's end is :meth:`_end`'s as in
        the Python loops.  On a failure or an interrupt the rows written before it are handed on
        too, and ``current`` and ``n`` say where it happened."""
        import numpy as np

        from . import compiled

        module = compiled.load()
        buffer = np.empty((CHUNK_ROWS, 1 + len(rows.recorded)))
        slots = self.slots
        try:
            while True:
                try:
                    k = loop.run(buffer, CHUNK_STEPS)
                except BaseException:
                    self.n, self.current = loop.step, slots[loop.current]
                    if loop.rows:
                        try:
                            rows.write(buffer[:loop.rows])
                        except Exception:  # noqa: BLE001 - the run's own error is the one to raise
                            LOG.exception("the rows before the failure could not be recorded")
                    raise
                if k:
                    rows.write(buffer[:k])
                if loop.state != module.RUNNING:
                    break
        finally:
            if times is not None:
                per_slot, timed_calls = loop.timing()
                for s, (set_s, step_s, get_s, calls) in zip(slots, per_slot):
                    times.set_inputs[s.name] += set_s
                    times.do_step[s.name] += step_s
                    times.get_outputs[s.name] += get_s
                    times.calls[s.name] += calls
                times.timed_calls += timed_calls
                times.clock_cost = compiled.clock_cost()
        for i, s in enumerate(slots):
            s.outputs = loop.outputs(i)
        self.n = loop.n
        if loop.state == module.ENDED:
            self._end([(slots[i], at) for i, at in loop.ended], loop.t, loop.t_next, record)

    def _end(self, ended: list, t: float, t_next: float, record) -> None:
        """After the step from ``t`` to ``t_next`` in which ``ended`` ((slot, time or None), ...)
        asked to end the simulation: the run ends at ``t_next`` if every one of them reached it
        (the others took that step too), else at the earliest time asked for if every other
        component is an input table (``signal_only``: defined at any time, as fmpy's
        ``simulate_fmu`` ends a single FMU), else at ``t``, the last point every component reached
        (its row, if on the output grid, is written).  The row at the end time is written."""
        tol = 0.5 / NS_PER_S * max(1.0, abs(t_next))
        # a time not given is the step's start, the last one known good; none beyond the step's end
        slot, asked = min(((s, t if at is None else min(at, t_next)) for s, at in ended), key=lambda e: e[1])
        if asked >= t_next - tol:
            end = t_next
        elif all(getattr(s.component, "signal_only", False) for s in self.slots if s not in [e[0] for e in ended]):
            end = max(asked, t)
        else:
            end = t
        if end > t:
            record(end)
        reason = getattr(slot.component, "END_REASON", None)
        self.end = RunEnd(slot.name, asked, end, *([reason] if reason else []))

    def _run_jacobi(self, every: int, record, times: StepTimes | None) -> None:
        grid, slots = self.grid, self.slots
        start, step, last = grid.start_ns, grid.step_ns, grid.n_steps
        plan = [(s, s.factor, *self._calls(s, times)) for s in slots]
        transfers = self.transfers
        all_every_step = all(s.factor == 1 for s in slots)
        ended: list = []
        t = grid.time(0)
        n = 0
        for t0, dt, m, offset, modulus in grid.segments(every):
            for i in range(m):
                self.n = n
                t_next = (t0 + (i + 1) * dt) / NS_PER_S
                due = plan if all_every_step else [e for e in plan if n % e[1] == 0]
                for s, _, set_inputs, _, _ in due:
                    if set_inputs is not None:
                        self.current = s
                        set_inputs(s.in_values)
                for s, factor, _, do_step, _ in due:
                    self.current = s
                    try:
                        do_step(t, t_next - t if factor == 1 else (start + (n + factor) * step) / NS_PER_S - t)
                    except SimulationEnded as stop:
                        ended.append((s, stop.time))
                n += 1
                for s, factor, _, _, get_outputs in plan:
                    if factor == 1 or n % factor == 0:
                        self.current = s
                        s.outputs = get_outputs()
                for k, dst, pos_in, src, pos in transfers:
                    if k == 1 or n % k == 0:
                        dst.in_values[pos_in] = src.outputs[pos]
                if ended:
                    return self._end(ended, t, t_next, record)
                t = t_next
                if (offset + i) % modulus == 0 or n == last:
                    record(t)

    def _run_gauss_seidel(self, every: int, record, times: StepTimes | None) -> None:
        grid, slots = self.grid, self.slots
        start, step, last = grid.start_ns, grid.step_ns, grid.n_steps
        # per slot in order: held is None (no held output), True (all held) or their positions;
        # through: the outputs of direct feedthrough read after the inputs are set, and their positions
        plan = [(slots[i], slots[i].factor, [(slots[src], pos) for src, pos in slots[i].in_sources],
                 *self._calls(slots[i], times),
                 True if self._held[i] == "all" else None if self._held[i] == "none" else self._held[i],
                 slots[i].get_through, slots[i].through)
                for i in self.order]
        # only outputs that are not all held wait for the end of the base step
        waiting = [(s, s.factor) for s, held in zip(slots, self._held) if held != "all"]
        ended: list = []
        t = grid.time(0)
        n = 0
        for t0, dt, m, offset, modulus in grid.segments(every):
            for i in range(m):
                self.n = n
                t_next = (t0 + (i + 1) * dt) / NS_PER_S
                h1 = t_next - t
                for s, factor, sources, set_inputs, do_step, get_outputs, held, get_through, through in plan:
                    if factor == 1:
                        h = h1
                    elif n % factor:
                        continue
                    else:
                        h = (start + (n + factor) * step) / NS_PER_S - t
                    self.current = s
                    if set_inputs is not None:
                        values = []  # a loop, not a comprehension: in Python 3.11 that is a function call
                        for src, pos in sources:
                            values.append(src.outputs[pos])
                        set_inputs(values)
                        if get_through is not None:  # y(t_n) of direct feedthrough, for those after it
                            outputs = s.outputs = list(s.outputs)
                            for pos, value in zip(through, get_through()):
                                outputs[pos] = value
                    try:
                        do_step(t, h)
                    except SimulationEnded as stop:
                        ended.append((s, stop.time))
                    if held is True:
                        s.outputs = get_outputs()
                    else:
                        new = s.pending = get_outputs()
                        if held is not None:
                            outputs = s.outputs = list(s.outputs)
                            for pos in held:
                                outputs[pos] = new[pos]
                n += 1
                for s, factor in waiting:
                    if s.pending is not None and (factor == 1 or n % factor == 0):
                        s.outputs = s.pending
                        s.pending = None
                if ended:
                    return self._end(ended, t, t_next, record)
                t = t_next
                if (offset + i) % modulus == 0 or n == last:
                    record(t)
