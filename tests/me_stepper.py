"""A Model Exchange FMU advanced over communication steps by scipy's ``solve_ivp``.

The small wrapper of the Model Exchange closed-loop check: the master stays co-simulation only (its
algorithms, SSP reading and observers are written for ``fmi2DoStep``; an ME plant inside it is
this class behind the same ``do_step``).  It is a host in the sense of FMI 2.0 chapter 3: it
owns the solver, asks the FMU for derivatives and event indicators, and at a state event runs
the event iteration (``fmi2EnterEventMode``, ``fmi2NewDiscreteStates`` until no new discrete
states are needed, ``fmi2EnterContinuousTimeMode``), then restarts the solver from the FMU's
states, which the FMU may have changed (a motor that sticks has its speed set to 0).

Event location.  solve_ivp's root finder returns a point at the zero to within a few ulps, on
either side of it.  The FMU switches a mode only where the event function has crossed (< 0),
so the point handed over is moved to the far side along the step's dense output, as the
plant's own integrator does (``kernel.locate``).  The plant's indicators are positive while
their mode holds and switch when they fall through zero, so only falling crossings
(``direction = -1``) are events: after a switch an indicator may start at exactly 0 and rise
(a motor that reverses), which is no event.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from ctypes import POINTER, c_double

import numpy as np
from scipy.integrate import solve_ivp

#: solve_ivp tolerances; the plant's accuracy requirement for the reference (rtol <= 1e-10, atol <= 1e-12)
RTOL = 1e-10
ATOL = 1e-12
MAX_EVENTS_PER_STEP = 1000
_P_DOUBLE = POINTER(c_double)


class ModelExchangeStepper:
    """An ME FMU (an unpacked folder) with co-simulation's interface: ``set``, ``get``, ``do_step``.

    ``parameters`` are set before initialization (name -> value, Reals only here).  Counts the
    state events it handled (``n_state_events``) and the event iterations' calls
    (``n_new_discrete_states``)."""

    def __init__(self, fmu_dir: str, instance_name: str = "me", parameters: Mapping[str, float] | None = None,
                 start_time: float = 0.0, rtol: float = RTOL, atol: float = ATOL, method: str = "DOP853"):
        from fmpy import read_model_description
        from fmpy.fmi2 import FMU2Model

        md = read_model_description(fmu_dir)
        if md.modelExchange is None:
            raise ValueError(f"{fmu_dir}: the FMU does not provide Model Exchange (no <ModelExchange>)")
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.nx, self.nz = md.numberOfContinuousStates, md.numberOfEventIndicators
        self.rtol, self.atol, self.method = rtol, atol, method
        self.fmu = FMU2Model(guid=md.guid, unzipDirectory=fmu_dir, modelIdentifier=md.modelExchange.modelIdentifier,
                             instanceName=instance_name)
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=start_time)
        self.fmu.enterInitializationMode()
        if parameters:
            self.set(**parameters)
        self.fmu.exitInitializationMode()
        self.n_state_events = 0
        self.n_new_discrete_states = 0
        self._event_iteration()  # FMI 2.0: the FMU is in event mode after initialization
        self.fmu.enterContinuousTimeMode()
        self.t = float(start_time)
        self._x = np.zeros(self.nx)
        self._z = np.zeros(self.nz)

    def set(self, **values: float) -> None:
        self.fmu.setReal([self.vr[n] for n in values], [float(v) for v in values.values()])

    def get(self, *names: str) -> list[float]:
        return self.fmu.getReal([self.vr[n] for n in names])

    # -- the FMU as f(t, x) and g(t, x) for the solver ---------------------------------------------
    def _at(self, t: float, x: Sequence[float]) -> None:
        self.fmu.setTime(float(t))
        self._x[:] = x
        self.fmu.setContinuousStates(self._x.ctypes.data_as(_P_DOUBLE), self.nx)

    def _f(self, t, x):
        self._at(t, x)
        dx = np.empty(self.nx)
        self.fmu.getDerivatives(dx.ctypes.data_as(_P_DOUBLE), self.nx)
        return dx

    def _g(self, t, x) -> np.ndarray:
        self._at(t, x)
        self.fmu.getEventIndicators(self._z.ctypes.data_as(_P_DOUBLE), self.nz)
        return self._z.copy()

    def _states(self) -> np.ndarray:
        x = np.empty(self.nx)
        self.fmu.getContinuousStates(x.ctypes.data_as(_P_DOUBLE), self.nx)
        return x

    def _event_iteration(self) -> None:
        while True:
            # fmpy returns fmi2EventInfo's fields as a tuple, in their order
            needed, terminate = self.fmu.newDiscreteStates()[:2]
            self.n_new_discrete_states += 1
            if terminate:
                raise RuntimeError("the FMU asked to terminate the simulation during an event iteration")
            if not needed:
                return

    # -- one communication step ---------------------------------------------------------------------
    def do_step(self, t: float, h: float) -> None:
        """Integrate from t to t + h (s) with the inputs as set, handling every state event."""
        if abs(t - self.t) > 1e-9 * max(1.0, abs(self.t)):
            raise ValueError(f"do_step from t = {t!r} but the FMU is at t = {self.t!r}: steps must be contiguous")
        t_end = t + h
        x = self._states()
        events = []
        for j in range(self.nz):
            def ev(tt, y, j=j):
                return self._g(tt, y)[j]

            ev.terminal, ev.direction = True, -1
            events.append(ev)
        for _ in range(MAX_EVENTS_PER_STEP):
            sol = solve_ivp(self._f, (t, t_end), x, method=self.method, rtol=self.rtol, atol=self.atol,
                            events=events, dense_output=True)
            if sol.status == -1:
                raise RuntimeError(f"solve_ivp failed at t = {t}: {sol.message}")
            if sol.status == 0:
                self._at(t_end, sol.y[:, -1])
                self.t = t_end
                return
            j = next(i for i, te in enumerate(sol.t_events) if len(te))
            t_ev = self._far_side(sol, float(sol.t_events[j][0]), j, t_end)
            self._at(t_ev, sol.sol(t_ev))
            self.fmu.enterEventMode()
            self._event_iteration()
            self.fmu.enterContinuousTimeMode()
            self.n_state_events += 1
            t, x = t_ev, self._states()
        raise RuntimeError(f"more than {MAX_EVENTS_PER_STEP} state events in [{t}, {t_end}] (chattering)")

    def _far_side(self, sol, t_ev: float, j: int, t_end: float) -> float:
        """The first point at or after t_ev, within ~1e-9 s, where indicator j is < 0."""
        eps = 4e-16 * max(1.0, abs(t_ev))
        t = t_ev
        while self._g(t, sol.sol(t))[j] >= 0.0 and eps < 1e-9:
            t = min(t_ev + eps, t_end)
            eps *= 2.0
        return t

    def terminate(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()

