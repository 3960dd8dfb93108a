"""Cost of one DualMotorPlant communication step, in-process (pure integrator) and through the FMU.

Median of several repeats, on the plant issue's accuracy scenario (the gears separate and
re-engage twice a second, 5 N.m load step at 5 s), at communication steps h = 1 ms and 10 ms.
Run:  python benchmarks/bench_plant_step.py [--repeats 5] [--fmu build/fmus/DualMotorPlant.fmu]
"""
from __future__ import annotations

import argparse
import math
import platform
import statistics
import tempfile
import time
from pathlib import Path

from dmservo_plant.integrator import PlantIntegrator
from dmservo_plant.model import PlantParameters, preloaded_state

T = 10.0


def inputs(h):
    n = int(round(T / h))
    return [250.0 * math.sin(2 * math.pi * math.floor(k * h / 0.01) * 0.01) for k in range(n)], \
           [5.0 if k * h >= 5.0 else 0.0 for k in range(n)]


def run_pure(h):
    p = PlantParameters()
    integ = PlantIntegrator(p, preloaded_state(0.0, p), 0.0)
    u, td = inputs(h)
    t0 = time.perf_counter()
    for k in range(len(u)):
        integ.advance((k + 1) * h, u[k], td[k])
    return (time.perf_counter() - t0) / len(u)


def run_fmu(fmu, h):
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    d = extract(str(fmu), tempfile.mkdtemp())
    md = read_model_description(d)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier="DualMotorPlant", instanceName="bench")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    u, td = inputs(h)
    ins, out = [vr["u"], vr["T_d"]], [vr["theta_m"]]
    t0 = time.perf_counter()
    for k in range(len(u)):
        s.setReal(ins, [u[k], td[k]])
        s.doStep(k * h, h)
        s.getReal(out)
    el = (time.perf_counter() - t0) / len(u)
    s.terminate()
    s.freeInstance()
    return el


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--fmu", type=Path, default=Path("build/fmus/DualMotorPlant.fmu"))
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}")
    print("| h | pure integrator, us/step | FMU (set+doStep+get), us/step |\n|---|---|---|")
    for h in (1e-3, 1e-2):
        pure = statistics.median(run_pure(h) for _ in range(args.repeats)) * 1e6
        fmu = statistics.median(run_fmu(args.fmu, h) for _ in range(args.repeats)) * 1e6 if args.fmu.exists() else float("nan")
        print(f"| {h * 1e3:g} ms | {pure:.0f} | {fmu:.0f} |")


if __name__ == "__main__":
    main()
