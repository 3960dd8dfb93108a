"""The stability margin of the paper's loops: where, over the regime's unknowns, they limit-cycle.

The loop of backlash and saturation can fall into a sustained bang-bang oscillation
(:func:`dmservo.studies.metrics.limit_cycle`).  This module measures where, over the unknowns that cycle
depends on, for ACAC and FACAC: the bias torque w and the load inertia J_m (plant) and the command
limit u_max (controller), each as a factor on its value in a *set of free choices* (the project's
defaults, or an alternative: :data:`FREE_CHOICES`).  A point cycles when the step or the sine
scenario does (the paper's two scenarios, in the regime of Assumption 1).  Two products:

* :func:`distances`: along each unknown alone, from the nominal point outwards in both directions,
  the nearest factor at which the loop cycles (a coarse scan, then bisection to
  :data:`RESOLUTION`), and so the distance to the boundary in percent;
* :func:`grid`: the (w, J_m) plane at a few u_max, the figure of ``dmservo paper``'s report.

All runs are in-process (:mod:`dmservo.studies.closed_loop`: the FMUs' law and plant kernel), one plant
call per sample period (the fastest exact grid), 10 s each, spread over the machine's cores
(forked worker processes; one process where the platform cannot fork).  ``dmservo paper`` calls
this; the same map as a ``dmservo sweep`` study is in the README ("The stability margin").
"""
from __future__ import annotations

import math
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Mapping, Sequence

from dmservo.studies import closed_loop
from dmservo.studies.metrics import limit_cycle
from ssp import catalogue

#: the unknowns: name -> (component, FMU variable); each is scaled by a factor on its nominal value
UNKNOWNS: Mapping[str, tuple[str, str]] = {"w": ("plant", "w"), "J_m": ("plant", "J_m"),
                                           "u_max": ("controller", "u_max")}
#: factors tried outwards from 1 before the bisection, per direction (a boundary further out is
#: reported as beyond the last factor)
SCAN_DOWN = (0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2)
SCAN_UP = (1.1, 1.2, 1.3, 1.5, 1.75, 2.0, 2.5, 3.0, 4.0)
#: the bisection stops when the bracket is this narrow, relative to the factor
RESOLUTION = 0.01
#: a nominal point nearer than this to the boundary (relative) is flagged
MARGIN_WANTED = 0.30
SCENARIOS = ("step", "sine")
CONTROLLERS = catalogue.CONTROLLERS


@dataclass(frozen=True)
class FreeChoices:
    """A labelled set of the project's free choices (overrides of the defaults, by component)."""

    label: str
    plant: Mapping[str, float] = field(default_factory=dict)
    controller: Mapping[str, float] = field(default_factory=dict)

    def nominal(self, unknown: str) -> float:
        """The nominal value of an unknown under these choices."""
        from fmus.controller.law import AcacParameters
        from fmus.plant.model import PlantParameters

        component, name = UNKNOWNS[unknown]
        over = self.plant if component == "plant" else self.controller
        default = PlantParameters() if component == "plant" else AcacParameters()
        return float(over.get(name, getattr(default, name)))


#: the project's defaults and one alternative with a margin (README, "The stability margin")
FREE_CHOICES: Mapping[str, FreeChoices] = {
    "defaults": FreeChoices("the project's defaults (u_max = 50 V)"),
    "alternative": FreeChoices("alternative A: u_max = 35 V", controller={"u_max": 35.0}),
}


def run_point(choices: FreeChoices, factors: Mapping[str, float], controller: str, scenario: str,
              extra_controller: Mapping | None = None):
    """One in-process run at ``factors`` ({unknown: factor}) of ``choices``: the Trajectories."""
    plant = dict(choices.plant)
    ctrl = dict(choices.controller)
    ctrl.update(extra_controller or {})
    for unknown, f in factors.items():
        component, name = UNKNOWNS[unknown]
        (plant if component == "plant" else ctrl)[name] = choices.nominal(unknown) * f
    system = catalogue.variant(f"{scenario}_{controller}", catalogue.REGIMES[0])
    return closed_loop.run(system, plant=plant, controller=ctrl, base_step=system.Ts)


def cycles_at(choices: FreeChoices, factors: Mapping[str, float], controller: str,
              extra_controller: Mapping | None = None) -> dict[str, bool]:
    """{scenario: the run ends a phase in a sustained oscillation} at one point."""
    out = {}
    for scenario in SCENARIOS:
        r = run_point(choices, factors, controller, scenario, extra_controller)
        t_d = r.parameters["scenario"]["disturbance_time"]
        out[scenario] = bool(limit_cycle(r["time"], r["e"], r["u"], r["saturated"], r["theta_ref"], t_d)["limit_cycle"])
    return out


def boundary(choices: FreeChoices, unknown: str, direction: str, controller: str,
             extra_controller: Mapping | None = None) -> dict:
    """From the nominal point along ``unknown`` (``"down"`` or ``"up"``): the nearest factor found
    to cycle (``factor``; None: none up to the last factor scanned), the largest clean factor
    before it (``clean``), the scenario(s) that cycle there and the number of runs."""
    scan = SCAN_DOWN if direction == "down" else SCAN_UP
    runs = 0
    clean, hit, which = 1.0, None, ()
    for f in scan:
        c = cycles_at(choices, {unknown: f}, controller, extra_controller)
        runs += len(c)
        if any(c.values()):
            hit, which = f, tuple(s for s, v in c.items() if v)
            break
        clean = f
    if hit is not None:
        while abs(hit - clean) > RESOLUTION * min(hit, clean):
            mid = math.sqrt(hit * clean)
            c = cycles_at(choices, {unknown: mid}, controller, extra_controller)
            runs += len(c)
            if any(c.values()):
                hit, which = mid, tuple(s for s, v in c.items() if v)
            else:
                clean = mid
    return {"unknown": unknown, "direction": direction, "controller": controller, "factor": hit,
            "clean": clean, "scenarios": list(which), "last_scanned": scan[-1], "runs": runs,
            "distance": None if hit is None else abs(hit - 1.0)}


def workers(n_tasks: int) -> int:
    return max(1, min(os.cpu_count() or 1, n_tasks))


def _map(fn, tasks: list) -> list:
    """[fn(*t) for t in tasks], over forked worker processes where there is more than one core."""
    n = workers(len(tasks))
    if n == 1 or "fork" not in multiprocessing.get_all_start_methods():
        return [fn(*t) for t in tasks]
    with ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("fork")) as pool:
        return list(pool.map(fn, *zip(*tasks)))


def _boundary_row(choices: FreeChoices, unknown: str, direction: str, controller: str,
                  extra_controller: Mapping | None) -> dict:
    b = boundary(choices, unknown, direction, controller, extra_controller)
    nominal = cycles_at(choices, {}, controller, extra_controller)
    b["runs"] += len(nominal)
    b["nominal_value"] = choices.nominal(unknown)
    b["nominal_cycles"] = [s for s, v in nominal.items() if v]
    b["within_wanted"] = b["distance"] is not None and b["distance"] < MARGIN_WANTED
    return b


def distances(choices: FreeChoices, controllers: Sequence[str] = CONTROLLERS,
              extra_controller: Mapping | None = None) -> list[dict]:
    """:func:`boundary` along every unknown, both directions, for each controller; each row also
    says whether the nominal point itself cycles and whether the boundary is within MARGIN_WANTED."""
    tasks = [(choices, unknown, direction, controller, extra_controller)
             for controller in controllers for unknown in UNKNOWNS for direction in ("down", "up")]
    return _map(_boundary_row, tasks)


#: the (w, J_m) plane of the figure: factors on the nominal values, and the u_max factors of its rows
GRID_W = (0.4, 0.5, 0.6, 0.7, 0.8, 1.0, 1.5)
GRID_J_M = (0.5, 0.8, 1.0, 1.1, 1.2, 1.5, 2.0)
GRID_U_MAX = (0.7, 1.0, 1.5)


def grid(choices: FreeChoices, controllers: Sequence[str] = CONTROLLERS, w_factors=GRID_W, j_factors=GRID_J_M,
         u_factors=GRID_U_MAX) -> dict:
    """Per u_max factor and controller, the (w, J_m) grid: for each cell the scenarios that cycle."""
    out = {"w": list(w_factors), "J_m": list(j_factors), "u_max": list(u_factors), "cells": {}}
    tasks = [(choices, {"w": fw, "J_m": fj, "u_max": fu}, controller)
             for fu in u_factors for controller in controllers for fj in j_factors for fw in w_factors]
    found = iter(_map(cycles_at, tasks))
    for fu in u_factors:
        for controller in controllers:
            out["cells"][f"{fu:g}/{controller}"] = [[[s for s, v in next(found).items() if v] for _ in w_factors]
                                                    for _ in j_factors]
    return out
