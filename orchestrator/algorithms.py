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
  steps is over; a discrete one at once.
"""
from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass
from typing import Callable, Sequence

NS_PER_S = 1_000_000_000
JACOBI = "jacobi"
GAUSS_SEIDEL = "gauss-seidel"
ALGORITHMS = (GAUSS_SEIDEL, JACOBI)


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


@dataclass(frozen=True)
class TimeGrid:
    """``n_steps`` base steps of ``step_ns`` from ``start_ns``."""

    start_ns: int
    step_ns: int
    n_steps: int

    @classmethod
    def from_seconds(cls, start_time: float, stop_time: float, step_size: float) -> "TimeGrid":
        start = to_ns(start_time, "start time")
        stop = to_ns(stop_time, "stop time")
        step = to_ns(step_size, "step size")
        if step <= 0:
            raise ValueError(f"step size = {step_size!r} s: expected a number > 0")
        if stop < start:
            raise ValueError(f"stop time {stop_time!r} s is before the start time {start_time!r} s")
        if (stop - start) % step:
            raise ValueError(
                f"stop time - start time = {(stop - start) / NS_PER_S!r} s is not a whole number of steps "
                f"of {step_size!r} s ({(stop - start) / step:.6g} steps)"
            )
        return cls(start, step, (stop - start) // step)

    def time(self, n: int) -> float:
        """Communication point ``n`` in seconds."""
        return (self.start_ns + n * self.step_ns) / NS_PER_S

    @property
    def stop_time(self) -> float:
        return self.time(self.n_steps)


@dataclass(frozen=True)
class Link:
    """Output ``src_var`` of component ``src`` drives input ``dst_var`` of component ``dst``."""

    src: str
    src_var: str
    dst: str
    dst_var: str

    def __str__(self) -> str:
        return f"{self.src}.{self.src_var} -> {self.dst}.{self.dst_var}"


def dependency_order(names: Sequence[str], links: Sequence[Link], preferred: Sequence[str] | None = None) -> list[str]:
    """An order in which every component comes after the components that drive it by ``links``.

    The master passes the links from held (discrete) outputs only.  Loops have no such order; a
    loop is opened at the component listed first (in ``preferred``, by default ``names``, i.e.
    the SSD's element order).  Ties too follow that order.
    """
    rank = {n: i for i, n in enumerate(preferred if preferred is not None else names)}
    missing = [n for n in names if n not in rank]
    if missing or len(rank) != len(names) or set(rank) != set(names):
        raise ValueError(f"the order {list(preferred or [])} must name each component once: {sorted(names)}")
    sources: dict[str, set[str]] = {n: set() for n in names}
    for link in links:
        if link.src != link.dst:
            sources[link.dst].add(link.src)
    order: list[str] = []
    placed: set[str] = set()
    remaining = sorted(names, key=rank.__getitem__)
    while remaining:
        ready = [n for n in remaining if sources[n] <= placed]
        pick = ready[0] if ready else remaining[0]
        order.append(pick)
        placed.add(pick)
        remaining.remove(pick)
    return order


class Slot:
    """One component in a run: its accessors, decimation factor and the values it exchanges.

    ``outputs`` are the values other components see now; ``held[i]`` is True for an output that
    is not continuous (visible in Gauss-Seidel as soon as its component has stepped)."""

    __slots__ = ("name", "component", "factor", "in_names", "in_sources", "in_values", "set_inputs",
                 "out_names", "outputs", "get_outputs", "held", "pending")

    def __init__(self, name, component, factor: int, in_names, out_names, held=None):
        self.name = name
        self.component = component
        self.factor = factor
        self.in_names = list(in_names)
        self.in_sources: list[tuple[int, int]] = []  # (slot index, position in its outputs)
        self.in_values: list = []
        self.out_names = list(out_names)
        self.held = list(held) if held is not None else [False] * len(self.out_names)
        self.outputs: list = []
        self.pending: list | None = None
        self.set_inputs = None
        self.get_outputs = None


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

    ``current`` names the component being called and ``n`` the base step being taken, for the
    master's error boundary.  :meth:`run` is the hot loop of a simulation: everything it needs
    per step is looked up once, before the first step.
    """

    def __init__(self, slots: list[Slot], grid: TimeGrid, algorithm: str, order: Sequence[int]):
        if algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm {algorithm!r}: expected one of {', '.join(ALGORITHMS)}")
        self.slots = slots
        self.grid = grid
        self.algorithm = algorithm
        self.order = list(order)
        self.current: Slot | None = None
        self.n = 0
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

    def run(self, every: int, record: Callable[[float], None], times: StepTimes | None = None) -> None:
        """Take every base step of the grid; ``record(t)`` after each ``every``-th step and the last."""
        if self.algorithm == JACOBI:
            self._run_jacobi(every, record, times)
        else:
            self._run_gauss_seidel(every, record, times)

    def _run_jacobi(self, every: int, record, times: StepTimes | None) -> None:
        grid, slots = self.grid, self.slots
        start, step, last = grid.start_ns, grid.step_ns, grid.n_steps
        plan = [(s, s.factor, *self._calls(s, times)) for s in slots]
        transfers = self.transfers
        all_every_step = all(s.factor == 1 for s in slots)
        t = grid.time(0)
        for n in range(last):
            self.n = n
            t_next = (start + (n + 1) * step) / NS_PER_S
            due = plan if all_every_step else [e for e in plan if n % e[1] == 0]
            for s, _, set_inputs, _, _ in due:
                if set_inputs is not None:
                    self.current = s
                    set_inputs(s.in_values)
            for s, factor, _, do_step, _ in due:
                self.current = s
                do_step(t, t_next - t if factor == 1 else (start + (n + factor) * step) / NS_PER_S - t)
            count = n + 1
            for s, factor, _, _, get_outputs in plan:
                if factor == 1 or count % factor == 0:
                    self.current = s
                    s.outputs = get_outputs()
            for m, dst, k, src, pos in transfers:
                if m == 1 or count % m == 0:
                    dst.in_values[k] = src.outputs[pos]
            t = t_next
            if count % every == 0 or count == last:
                record(t)

    def _run_gauss_seidel(self, every: int, record, times: StepTimes | None) -> None:
        grid, slots = self.grid, self.slots
        start, step, last = grid.start_ns, grid.step_ns, grid.n_steps
        # per slot in order: held is None (no held output), True (all held) or their positions
        plan = [(slots[i], slots[i].factor, [(slots[src], pos) for src, pos in slots[i].in_sources],
                 *self._calls(slots[i], times),
                 True if self._held[i] == "all" else None if self._held[i] == "none" else self._held[i])
                for i in self.order]
        # only outputs that are not all held wait for the end of the base step
        waiting = [(s, s.factor) for s, held in zip(slots, self._held) if held != "all"]
        t = grid.time(0)
        for n in range(last):
            self.n = n
            t_next = (start + (n + 1) * step) / NS_PER_S
            h1 = t_next - t
            for s, factor, sources, set_inputs, do_step, get_outputs, held in plan:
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
                do_step(t, h)
                if held is True:
                    s.outputs = get_outputs()
                else:
                    new = s.pending = get_outputs()
                    if held is not None:
                        outputs = s.outputs = list(s.outputs)
                        for pos in held:
                            outputs[pos] = new[pos]
            count = n + 1
            for s, factor in waiting:
                if s.pending is not None and (factor == 1 or count % factor == 0):
                    s.outputs = s.pending
                    s.pending = None
            t = t_next
            if count % every == 0 or count == last:
                record(t)
