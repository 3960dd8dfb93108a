"""The plant's integration as its pure-Python source, compiled ahead of time, in the FMU, and in C.

The same method everywhere: adaptive Dormand-Prince 5(4) with located contact/stick events,
rtol = 1e-8, atol = 1e-10, h_max = 10 ms (the FMU's defaults), on the plant's accuracy
scenario (10 s; u = 250 sin(2 pi t) held over 10 ms communication steps, so that the gears
separate and re-engage twice a second; 5 N.m load step at 5 s).  Rows:

* source -- ``kernel.py`` run as plain Python (``PlantIntegrator`` on ``fmus.plant.kernel``)
* compiled -- ``kernel.py`` compiled ahead of time by Cython (``dmservo/build/aot.py``: the module the
  plant FMU ships and the checkout's in-process callers run), through ``PlantIntegrator.advance``
  and as ``Plant.advance_to`` called from a bare Python loop
* the plant FMU -- its fmi2SetReal (u, T_d), fmi2DoStep and fmi2GetReal (theta_m) called from a C
  loop (``fmu_loop.c``): the FMU's own cost per communication step, its step compiled
* C, ctypes -- ``plant_kernel.c`` (a port of kernel.py, built here with gcc), one call per step
* C, loop -- the same C, the whole 10 s loop inside C: the compiled floor, the anchor of the table

Each time is the median of ``--repeats`` runs (default 5) in this process; accuracy is the
largest |theta_m - reference| over the communication points, the reference being
``reference.simulate`` (scipy DOP853, rtol 1e-10, atol 1e-12, events located).  Then the
start-up of a fresh process that imports the plant and makes its first step, compiled and as the
source.

Run:  python benchmarks/bench_plant_kernel.py [--repeats 5] [--no-compile-time] [--fmu DualMotorPlant.fmu]
"""
from __future__ import annotations

import argparse
import ctypes
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fmus.common.compiled import load
from fmus.plant import kernel as source_kernel
from fmus.plant import reference
from fmus.plant.integrator import PlantIntegrator
from fmus.plant.model import THM, PlantParameters, preloaded_state

HERE = Path(__file__).resolve().parent
T, H = 10.0, 0.01
RTOL, ATOL, H_MAX, EVENT_TOL = 1e-8, 1e-10, 0.01, 1e-12


def scenario():
    n = int(round(T / H))
    return ([250.0 * math.sin(2 * math.pi * k * H) for k in range(n)],
            [5.0 if k * H >= 5.0 else 0.0 for k in range(n)])


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import Cython

    gcc = shutil.which("gcc")
    gcc_v = subprocess.run([gcc, "-dumpfullversion"], capture_output=True, text=True).stdout.strip() if gcc else "none"
    return (f"{cpu}, {os.cpu_count()} CPUs, {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}, Cython {Cython.__version__}, numpy {np.__version__}, gcc {gcc_v}")


# ----------------------------------------------------------------------------------------------
def _integrator(kernel):
    p = PlantParameters()
    return PlantIntegrator(p, preloaded_state(0.0, p), 0.0, rtol=RTOL, atol=ATOL, h_max=H_MAX, event_tol=EVENT_TOL,
                           kernel=kernel)


def run_integrator(kernel, u, td):
    integ = _integrator(kernel)
    theta = np.empty(len(u))
    t0 = time.perf_counter()
    for k in range(len(u)):
        integ.advance((k + 1) * H, u[k], td[k])
        theta[k] = integ.state(THM)
    el = time.perf_counter() - t0
    return el / len(u), theta, (integ.n_steps, integ.n_rejected, integ.n_events)


def run_direct(kernel, u, td):
    integ = _integrator(kernel)
    plant = integ.plant
    adv, state = plant.advance_to, plant.state
    theta = np.empty(len(u))
    t0 = time.perf_counter()
    for k in range(len(u)):
        if adv((k + 1) * H, u[k], td[k]):
            raise RuntimeError("the compiled kernel failed")
        theta[k] = state(THM)
    el = time.perf_counter() - t0
    return el / len(u), theta, (integ.n_steps, integ.n_rejected, integ.n_events)


def _gcc_library(source: Path, tmp: Path, *flags: str):
    gcc = shutil.which("gcc")
    if gcc is None:
        return None
    so = tmp / (source.stem + ".so")
    subprocess.run([gcc, *flags, "-shared", "-fPIC", str(source), "-o", str(so), "-lm"], check=True)
    return ctypes.CDLL(str(so))


def build_c(tmp: Path):
    lib = _gcc_library(HERE / "plant_kernel.c", tmp, "-O3", "-march=native", "-ffp-contract=off")
    if lib is None:
        return None
    dp, ip = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int64)
    d = ctypes.c_double
    lib.dmservo_c_advance.argtypes = [d, d, d, dp, d, d, d, d, dp, dp, ip, ip, dp]
    lib.dmservo_c_advance.restype = ctypes.c_int
    lib.dmservo_c_run.argtypes = [ctypes.c_int, d, dp, dp, dp, d, d, d, d, dp, dp, ip, ip, dp, dp]
    lib.dmservo_c_run.restype = ctypes.c_int
    return lib


def _c_arrays():
    p = PlantParameters()
    integ = _integrator(source_kernel)  # the initial modes, as the kernel computes them
    x = np.array(preloaded_state(0.0, p))
    modes = np.array(integ.modes, np.int64)
    P = np.array(p.packed())
    S = np.array([0.0, min(H_MAX, 1e-4), 0.0, 0.0])
    N = np.zeros(3, np.int64)
    W = np.zeros(source_kernel.WORK_SIZE)
    dp, ip = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int64)
    ptrs = [a.ctypes.data_as(dp) for a in (P, S, x)] + [modes.ctypes.data_as(ip), N.ctypes.data_as(ip),
                                                         W.ctypes.data_as(dp)]
    return (P, S, x, modes, N, W), ptrs


def run_fmu(fmu_dir: str, loop, u, td):
    """The plant FMU stepped from C: fmi2SetReal (u, T_d), fmi2DoStep, fmi2GetReal (theta_m)."""
    from fmpy import read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(fmu_dir)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s = FMU2Slave(guid=md.guid, unzipDirectory=fmu_dir, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="bench")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    n = len(u)
    U = (ctypes.c_uint * 2)(vr["u"], vr["T_d"])
    Y = (ctypes.c_uint * 1)(vr["theta_m"])
    inputs = (ctypes.c_double * (2 * n))(*[v for k in range(n) for v in (u[k], td[k])])
    theta = (ctypes.c_double * n)()
    fn = lambda name: ctypes.cast(getattr(s.dll, name), ctypes.c_void_p)  # noqa: E731
    t0 = time.perf_counter()
    failed = loop.dmservo_fmu_loop(ctypes.c_void_p(s.component), fn("fmi2SetReal"), fn("fmi2DoStep"),
                                   fn("fmi2GetReal"), n, ctypes.c_double(H), U, ctypes.c_size_t(2), inputs, Y,
                                   ctypes.c_size_t(1), theta)
    el = time.perf_counter() - t0
    if failed:
        raise RuntimeError(f"the plant FMU failed at step {failed - 1}")
    s.terminate()
    s.freeInstance()
    return el / n, np.array(theta[:]), ("-", "-", "-")


def run_c_calls(lib, u, td):
    arrays, (P, S, x, modes, N, W) = _c_arrays()
    xs = arrays[2]
    adv = lib.dmservo_c_advance
    theta = np.empty(len(u))
    t0 = time.perf_counter()
    for k in range(len(u)):
        if adv((k + 1) * H, u[k], td[k], P, RTOL, ATOL, H_MAX, EVENT_TOL, S, x, modes, N, W):
            raise RuntimeError("C kernel failed")
        theta[k] = xs[THM]
    el = time.perf_counter() - t0
    return el / len(u), theta, tuple(int(v) for v in arrays[4])


def run_c_loop(lib, u, td):
    arrays, (P, S, x, modes, N, W) = _c_arrays()
    ua, tda = np.array(u), np.array(td)
    theta = np.empty(len(u))
    dp = ctypes.POINTER(ctypes.c_double)
    args = (len(u), H, ua.ctypes.data_as(dp), tda.ctypes.data_as(dp), P, RTOL, ATOL, H_MAX, EVENT_TOL,
            S, x, modes, N, W, theta.ctypes.data_as(dp))
    t0 = time.perf_counter()
    if lib.dmservo_c_run(*args):
        raise RuntimeError("C kernel failed")
    el = time.perf_counter() - t0
    return el / len(u), theta, tuple(int(v) for v in arrays[4])


# ----------------------------------------------------------------------------------------------
_STARTUP = r"""
import time
t0 = time.perf_counter()
from fmus.plant.integrator import PlantIntegrator
from fmus.plant.model import PlantParameters, preloaded_state
p = PlantParameters()
integ = PlantIntegrator(p, preloaded_state(0.0, p), 0.0)
integ.advance(0.01, 1.0, 0.0)
integ.contact_torques()
print(time.perf_counter() - t0, integ.kernel.BACKEND)
"""


def startup_time(pure: bool = False) -> tuple[float, str]:
    env = {k: v for k, v in os.environ.items() if k != "DMSERVO_PURE_PYTHON"}
    if pure:
        env["DMSERVO_PURE_PYTHON"] = "1"
    out = subprocess.run([sys.executable, "-c", _STARTUP], env=env, capture_output=True, text=True, check=True)
    seconds, name = out.stdout.split(maxsplit=1)
    return float(seconds), name.strip()


def plant_fmu(build_dir: Path | None, tmp: Path) -> str:
    """The plant FMU unpacked: from ``build_dir/fmus`` or built into ``tmp``."""
    from fmpy import extract

    fmu = Path(build_dir) / "fmus" / "DualMotorPlant.fmu" if build_dir else None
    if fmu is None or not fmu.is_file():
        from dmservo.build.fmu import NativeBinaries, build_fmu
        from dmservo.build.targets import TARGETS

        target = next(t for t in TARGETS if t.model_identifier == "DualMotorPlant")
        fmu = build_fmu(target, tmp / "fmus", NativeBinaries.compile(tmp), work_dir=tmp)
    return extract(str(fmu), str(tmp / "unpacked"))


def report(repeats: int = 5, compile_time: bool = True, build_dir: Path | None = None) -> list[str]:
    """The tables, as markdown lines (``benchmarks/run.py`` pastes them into docs/benchmarks.md)."""
    out = []
    u, td = scenario()
    p = PlantParameters()
    times = np.arange(len(u) + 1) * H
    t0 = time.perf_counter()
    ref = reference.simulate(p, preloaded_state(0.0, p), times, u, td)[1:, THM]
    out.append(f"reference (solve_ivp DOP853, rtol 1e-10, atol 1e-12): computed in {time.perf_counter() - t0:.1f} s")

    rows = []
    twin = load("fmus.plant.kernel")
    candidates = [("source (PlantIntegrator.advance on kernel.py)", lambda: run_integrator(source_kernel, u, td))]
    if twin.compiled:
        candidates += [("compiled (PlantIntegrator.advance)", lambda: run_integrator(twin.module, u, td)),
                       ("compiled, Plant.advance_to from a Python loop", lambda: run_direct(twin.module, u, td))]
    with tempfile.TemporaryDirectory(prefix="dmservo_bench_c_") as tmp:
        tmp = Path(tmp)
        loop = _gcc_library(HERE / "fmu_loop.c", tmp, "-O2")
        lib = build_c(tmp)
        if loop is not None:
            fmu_dir = plant_fmu(build_dir, tmp)
            candidates.append(("the plant FMU: fmi2SetReal + fmi2DoStep + fmi2GetReal from a C loop",
                               lambda: run_fmu(fmu_dir, loop, u, td)))
        if lib is not None:
            candidates += [("C (gcc -O3), one ctypes call per step", lambda: run_c_calls(lib, u, td)),
                           ("C (gcc -O3), loop in C: plant_kernel.c, the anchor", lambda: run_c_loop(lib, u, td))]
        for name, fn in candidates:
            results = [fn() for _ in range(repeats)]
            cost = statistics.median(r[0] for r in results) * 1e6
            _, theta, counts = results[-1]
            rows.append((name, cost, counts, float(np.abs(theta - ref).max()), theta))
    floor = rows[-1][1] if lib is not None else float("nan")
    theta_python = rows[0][4]
    out += ["", f"rtol {RTOL:g}, atol {ATOL:g}, h_max {H_MAX:g} s; {len(u)} communication steps of {H * 1e3:g} ms; "
            f"median of {repeats}", "",
            "| implementation | us per 10 ms step | x C loop | steps / rejected / events "
            "| max abs theta_m - ref (rad) | max abs theta_m - source (rad) |",
            "|---|---|---|---|---|---|"]
    for name, cost, (s, r, e), err, theta in rows:
        same = float(np.abs(theta - theta_python).max())
        out.append(f"| {name} | {cost:.1f} | {cost / floor:.2f} | {s} / {r} / {e} | {err:.2e} | {same:.1e} |")
    if lib is None:
        out.append("(gcc not found: no C rows)")

    if compile_time:
        fast = [startup_time()[0] for _ in range(repeats)]
        plain = [startup_time(pure=True)[0] for _ in range(repeats)]
        out += ["", f"start-up of a fresh process (import the plant, first step), median of {repeats}:", "",
                "| kernel | s |", "|---|---|",
                f"| compiled (the checkout's module, pip install -e .) | {statistics.median(fast):.3f} |",
                f"| source (DMSERVO_PURE_PYTHON=1) | {statistics.median(plain):.3f} |"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-compile-time", action="store_true", help="skip the start-up measurement")
    ap.add_argument("--build-dir", type=Path, help="a dmservo build folder whose plant FMU to run (default: build one)")
    args = ap.parse_args()
    print(f"machine: {machine()}")
    print(f"date: {time.strftime('%Y-%m-%d')}; command: python benchmarks/bench_plant_kernel.py --repeats {args.repeats}")
    print("\n".join(report(args.repeats, not args.no_compile_time, args.build_dir)))


if __name__ == "__main__":
    main()
