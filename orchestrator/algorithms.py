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

import math
from dataclasses import dataclass
from typing import Sequence

NS_PER_S = 1_000_000_000
JACOBI = "jacobi"
GAUSS_SEIDEL = "gauss-seidel"
ALGORITHMS = (GAUSS_SEIDEL, JACOBI)


def to_ns(seconds: float, what: str) -> int:
    """``seconds`` as an integer number of nanoseconds; ValueError if it is not a whole number."""
    if not isinstance(seconds, (int, float)) or not math.isfinite(seconds):
        raise ValueError(f"{what} = {seconds!r} is not a finite number of seconds")
    exact = seconds * NS_PER_S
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


class Stepper:
    """Advances a list of :class:`Slot` by one base step with the chosen algorithm.

    ``current`` names the component being called, for the master's error boundary.
    """

    def __init__(self, slots: list[Slot], grid: TimeGrid, algorithm: str, order: Sequence[int]):
        if algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm {algorithm!r}: expected one of {', '.join(ALGORITHMS)}")
        self.slots = slots
        self.grid = grid
        self.algorithm = algorithm
        self.order = list(order)
        self.current: Slot | None = None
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

    def step(self, n: int) -> None:
        """Advance from base step ``n`` to ``n + 1``."""
        if self.algorithm == JACOBI:
            self._jacobi(n)
        else:
            self._gauss_seidel(n)

    def _step_size(self, n: int, factor: int) -> tuple[float, float]:
        grid = self.grid
        t = grid.time(n)
        return t, grid.time(n + factor) - t

    def _jacobi(self, n: int) -> None:
        due = [s for s in self.slots if n % s.factor == 0]
        for s in due:
            if s.in_names:
                self.current = s
                s.set_inputs(s.in_values)
        for s in due:
            self.current = s
            s.component.do_step(*self._step_size(n, s.factor))
        count = n + 1
        for s in self.slots:
            if count % s.factor == 0:
                self.current = s
                s.outputs = s.get_outputs()
        for m, dst, k, src, pos in self.transfers:
            if count % m == 0:
                dst.in_values[k] = src.outputs[pos]

    def _gauss_seidel(self, n: int) -> None:
        slots = self.slots
        for i in self.order:
            s = slots[i]
            if n % s.factor:
                continue
            self.current = s
            if s.in_names:
                values = s.in_values
                for k, (src, pos) in enumerate(s.in_sources):
                    values[k] = slots[src].outputs[pos]
                s.set_inputs(values)
            s.component.do_step(*self._step_size(n, s.factor))
            new = s.get_outputs()
            held = self._held[i]
            if held == "all":
                s.outputs = new
            else:
                if held != "none":
                    outputs = s.outputs = list(s.outputs)
                    for pos in held:
                        outputs[pos] = new[pos]
                s.pending = new
        count = n + 1
        for s in slots:
            if s.pending is not None and count % s.factor == 0:
                s.outputs, s.pending = s.pending, None
