"""Cost of one DualMotorPlant communication step, in-process (pure integrator) and through the FMU.

The plant's accuracy scenario (10 s; u = 250 sin(2 pi t) V held over 10 ms, so that the gears
separate and re-engage twice a second; 5 N.m load step at 5 s), the FMU's default tolerances
(rtol 1e-8, atol 1e-10, h_max 10 ms), at communication steps h = 1 ms and 10 ms:

* pure integrator -- ``PlantIntegrator.advance`` in this process, no FMI;
* FMU, fmpy -- fmpy's ``FMU2Slave``: setReal(u, T_d) + doStep + getReal(theta_m) per step;
* FMU, this master's adapter -- ``FmuComponent``: its setter, do_step and a getter of all ten
  outputs (what the master does every step);
* FMU, doStep alone -- the same steps, the clock read around each ``fmi2DoStep`` only (its cost,
  about 0.1 us a step, left in): what the plant's doStep costs, to set against the C loop of
  ``bench_plant_kernel.py``.

Each is the median of ``--repeats`` runs, interleaved; accuracy is max |theta_m - reference| at
the 10 ms instants, the reference being ``fmus.plant.reference.simulate`` (scipy DOP853,
rtol 1e-10, atol 1e-12, events located; the plant's accuracy requirement is 1e-6 rad).

Run:  python benchmarks/bench_plant_step.py [--repeats 5] [--fmu build/fmus/DualMotorPlant.fmu]
"""
from __future__ import annotations

import argparse
import math
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import machine  # noqa: E402
from fmus.plant.integrator import PlantIntegrator  # noqa: E402
from fmus.plant.model import THM, PlantParameters, preloaded_state  # noqa: E402

T = 10.0
HOLD = 0.01  # the input is held over 10 ms intervals
STEPS = (0.001, 0.01)
DO_STEP_ALONE = "FMU, doStep alone (the clock around each fmi2DoStep)"


def inputs(h):
    n = int(round(T / h))
    per = int(round(HOLD / h))
    return [250.0 * math.sin(2 * math.pi * (k // per) * HOLD) for k in range(n)], \
           [5.0 if k * h >= 5.0 else 0.0 for k in range(n)]


def _at_hold_instants(theta, h):
    """theta_m after the steps that end on the 10 ms instants."""
    per = int(round(HOLD / h))
    return np.asarray(theta)[per - 1::per]


def run_pure(h):
    p = PlantParameters()
    integ = PlantIntegrator(p, preloaded_state(0.0, p), 0.0, rtol=1e-8, atol=1e-10, h_max=0.01)
    u, td = inputs(h)
    theta = [0.0] * len(u)
    t0 = time.perf_counter()
    for k in range(len(u)):
        integ.advance((k + 1) * h, u[k], td[k])
        theta[k] = integ.state(THM)
    el = (time.perf_counter() - t0) / len(u)
    return el, _at_hold_instants(theta, h)


def run_fmpy(fmu, h):
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    tmp = tempfile.mkdtemp(prefix="dmservo_bench_fmpy_")
    d = extract(str(fmu), tmp)
    md = read_model_description(d)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier="DualMotorPlant", instanceName="bench")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    u, td = inputs(h)
    ins, out = [vr["u"], vr["T_d"]], [vr["theta_m"]]
    theta = [0.0] * len(u)
    t0 = time.perf_counter()
    for k in range(len(u)):
        s.setReal(ins, [u[k], td[k]])
        s.doStep(k * h, h)
        theta[k] = s.getReal(out)[0]
    el = (time.perf_counter() - t0) / len(u)
    s.terminate()
    s.freeInstance()
    shutil.rmtree(tmp, ignore_errors=True)
    return el, _at_hold_instants(theta, h)


def run_adapter(fmu, h, do_step_only=False):
    from orchestrator import FmuComponent

    c = FmuComponent("plant", fmu)
    c.instantiate(0.0, T)
    c.enter_initialization_mode()
    c.exit_initialization_mode()
    outputs = [n for n, v in c.variables.items() if v.causality == "output"]
    set_inputs, get_outputs = c.setter(["u", "T_d"]), c.getter(outputs)
    i_theta = outputs.index("theta_m")
    u, td = inputs(h)
    theta = [0.0] * len(u)
    n = len(u)
    clock, do_step = time.perf_counter, c.do_step
    t0 = clock()
    if do_step_only:
        spent = 0.0
        for k in range(n):
            set_inputs([u[k], td[k]])
            a = clock()
            do_step(k * h, h)
            spent += clock() - a
            theta[k] = get_outputs()[i_theta]
        el = spent / n
    else:
        for k in range(n):
            set_inputs([u[k], td[k]])
            do_step(k * h, h)
            theta[k] = get_outputs()[i_theta]
        el = (clock() - t0) / n
    c.terminate()
    c.free()
    return el, _at_hold_instants(theta, h)


def reference_theta():
    from fmus.plant import reference

    p = PlantParameters()
    u, td = inputs(HOLD)
    times = np.arange(len(u) + 1) * HOLD
    return reference.simulate(p, preloaded_state(0.0, p), times, u, td)[1:, THM]


def measure(fmu: Path | None, repeats: int) -> dict:
    ref = reference_theta()
    rows = []
    for h in STEPS:
        candidates = {"pure integrator": lambda: run_pure(h)}
        if fmu is not None and fmu.exists():
            candidates["FMU, fmpy FMU2Slave (set + doStep + get theta_m)"] = lambda: run_fmpy(fmu, h)
            candidates["FMU, this master's FmuComponent (set + do_step + get 10 outputs)"] = lambda: run_adapter(fmu, h)
            candidates[DO_STEP_ALONE] = lambda: run_adapter(fmu, h, do_step_only=True)
        for fn in candidates.values():
            fn()  # warm-up
        runs = {name: [] for name in candidates}
        for _ in range(repeats):
            for name, fn in candidates.items():
                runs[name].append(fn())
        for name, results in runs.items():
            cost = statistics.median(r[0] for r in results) * 1e6
            err = float(np.abs(results[-1][1] - ref).max())
            rows.append((h, name, cost, err))
    return {"rows": rows, "repeats": repeats}


def table(m: dict) -> list[str]:
    out = [f"median of {m['repeats']} interleaved runs; accuracy at the 10 ms instants against the reference "
           "(the plant's accuracy requirement is 1e-6 rad)", "",
           "| h | path | us per step | max abs theta_m - reference (rad) |", "|---|---|---|---|"]
    for h, name, cost, err in m["rows"]:
        out.append(f"| {h * 1e3:g} ms | {name} | {cost:.1f} | {err:.1e} |")
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--fmu", type=Path, default=Path("build/fmus/DualMotorPlant.fmu"))
    args = ap.parse_args()
    print(f"machine: {machine()}")
    print("\n".join(table(measure(args.fmu, args.repeats))))


if __name__ == "__main__":
    main()
