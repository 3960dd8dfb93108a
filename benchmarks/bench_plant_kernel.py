"""The limit (issue 8, item 4): the plant's integration as pure Python, compiled by numba, and in C.

The same method everywhere: adaptive Dormand-Prince 5(4) with located contact/stick events,
rtol = 1e-8, atol = 1e-10, h_max = 10 ms (the FMU's defaults), on the plant issue's accuracy
scenario (10 s; u = 250 sin(2 pi t) held over 10 ms communication steps, so that the gears
separate and re-engage twice a second; 5 N.m load step at 5 s).  Rows:

* python  -- ``kernel.py`` run as plain Python (``PlantIntegrator``, backend python)
* numba   -- ``kernel.py`` compiled by numba, through ``PlantIntegrator.advance`` as the FMU calls it
* numba, direct -- the compiled ``kernel.advance`` called from a bare Python loop (no wrapper)
* aot -- ``kernel.py`` compiled ahead of time by Cython (``dmservo/kernel_aot.py``, what the plant
  FMU ships), through ``PlantIntegrator.advance`` and called directly
* C, ctypes -- ``plant_kernel.c`` (a port of kernel.py, built here with gcc), one call per step
* C, loop -- the same C, the whole 10 s loop inside C (the compiled floor)

Each time is the median of ``--repeats`` runs (default 5) in this process; accuracy is the
largest |theta_m - reference| over the communication points, the reference being
``reference.simulate`` (scipy DOP853, rtol 1e-10, atol 1e-12, events located).  Then the numba
start-up cost: a fresh process importing the plant and making its first step, with an empty
cache folder (cold: numba compiles) and again with the filled one (warm).

Run:  python benchmarks/bench_plant_kernel.py [--repeats 5] [--no-compile-time]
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

from dmservo_plant import reference
from dmservo_plant.integrator import PlantIntegrator
from dmservo_plant.kernel_loader import backend, load_aot
from dmservo_plant.model import THM, PlantParameters, preloaded_state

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
    try:
        import numba
        nb = f"numba {numba.__version__}"
    except ImportError:
        nb = "no numba"
    gcc = shutil.which("gcc")
    gcc_v = subprocess.run([gcc, "-dumpfullversion"], capture_output=True, text=True).stdout.strip() if gcc else "none"
    return (f"{cpu}, {os.cpu_count()} CPUs, {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}, {nb}, numpy {np.__version__}, gcc {gcc_v}")


# ----------------------------------------------------------------------------------------------
def run_integrator(be, u, td):
    p = PlantParameters()
    integ = PlantIntegrator(p, preloaded_state(0.0, p), 0.0, rtol=RTOL, atol=ATOL, h_max=H_MAX,
                            event_tol=EVENT_TOL, backend=be)
    theta = np.empty(len(u))
    t0 = time.perf_counter()
    for k in range(len(u)):
        integ.advance((k + 1) * H, u[k], td[k])
        theta[k] = integ.x[THM]
    el = time.perf_counter() - t0
    return el / len(u), theta, (integ.n_steps, integ.n_rejected, integ.n_events)


def _arrays(be):
    p = PlantParameters()
    K = be.kernel
    x = np.array(preloaded_state(0.0, p))
    modes = np.zeros(4, np.int64)
    P = p.packed(be)
    K.initial_modes(0.0, x, 0, P, modes)
    S = np.array([0.0, min(H_MAX, 1e-4), 0.0, 0.0])
    N = np.zeros(3, np.int64)
    W = np.zeros(K.WORK_SIZE)
    return P, S, x, modes, N, W


def run_numba_direct(be, u, td):
    K = be.kernel
    P, S, x, modes, N, W = _arrays(be)
    adv = K.advance
    theta = np.empty(len(u))
    t0 = time.perf_counter()
    for k in range(len(u)):
        if adv((k + 1) * H, u[k], td[k], P, RTOL, ATOL, H_MAX, EVENT_TOL, S, x, modes, N, W):
            raise RuntimeError(f"the {be.name} kernel failed")
        theta[k] = x[THM]
    el = time.perf_counter() - t0
    return el / len(u), theta, tuple(int(v) for v in N)


def build_c(tmp: Path):
    gcc = shutil.which("gcc")
    if gcc is None:
        return None
    so = tmp / "plant_kernel.so"
    subprocess.run([gcc, "-O3", "-march=native", "-ffp-contract=off", "-shared", "-fPIC",
                    str(HERE / "plant_kernel.c"), "-o", str(so), "-lm"], check=True)
    lib = ctypes.CDLL(str(so))
    dp, ip = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int64)
    d = ctypes.c_double
    lib.dmservo_c_advance.argtypes = [d, d, d, dp, d, d, d, d, dp, dp, ip, ip, dp]
    lib.dmservo_c_advance.restype = ctypes.c_int
    lib.dmservo_c_run.argtypes = [ctypes.c_int, d, dp, dp, dp, d, d, d, d, dp, dp, ip, ip, dp, dp]
    lib.dmservo_c_run.restype = ctypes.c_int
    return lib


def _c_arrays():
    P, S, x, modes, N, W = _arrays(backend())  # numpy containers, whatever the backend
    P = np.ascontiguousarray(P, dtype=np.float64)
    dp, ip = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int64)
    ptrs = [a.ctypes.data_as(dp) for a in (P, S, x)] + [modes.ctypes.data_as(ip), N.ctypes.data_as(ip),
                                                         W.ctypes.data_as(dp)]
    return (P, S, x, modes, N, W), ptrs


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
from dmservo_plant.integrator import PlantIntegrator
from dmservo_plant.model import PlantParameters, preloaded_state
p = PlantParameters()
integ = PlantIntegrator(p, preloaded_state(0.0, p), 0.0)
integ.advance(0.01, 1.0, 0.0)
integ.contact_torques()
print(time.perf_counter() - t0, integ.backend.name)
"""


def startup_time(cache_dir: Path, no_numba: bool = False) -> tuple[float, str]:
    env = dict(os.environ, DMSERVO_CACHE_DIR=str(cache_dir))
    env.pop("NUMBA_CACHE_DIR", None)
    if no_numba:
        env["DMSERVO_NO_NUMBA"] = "1"
    out = subprocess.run([sys.executable, "-c", _STARTUP], env=env, capture_output=True, text=True, check=True)
    seconds, name = out.stdout.split(maxsplit=1)
    return float(seconds), name.strip()


def report(repeats: int = 5, compile_time: bool = True) -> list[str]:
    """The tables, as markdown lines (``benchmarks/run.py`` pastes them into docs/benchmarks.md)."""
    out = []
    u, td = scenario()
    p = PlantParameters()
    times = np.arange(len(u) + 1) * H
    t0 = time.perf_counter()
    ref = reference.simulate(p, preloaded_state(0.0, p), times, u, td)[1:, THM]
    out.append(f"reference (solve_ivp DOP853, rtol 1e-10, atol 1e-12): computed in {time.perf_counter() - t0:.1f} s")

    rows = []
    py, nb = backend(python=True), backend()
    candidates = [("python", lambda: run_integrator(py, u, td))]
    if nb.compiled:
        run_integrator(nb, u, td)  # compile (or load from the cache) outside the timing
        candidates += [("numba (PlantIntegrator.advance)", lambda: run_integrator(nb, u, td)),
                       ("numba, direct kernel.advance", lambda: run_numba_direct(nb, u, td))]
    with tempfile.TemporaryDirectory(prefix="dmservo_bench_c_") as tmp:
        # the kernel the plant FMU ships, compiled ahead of time by dmservo build's own function
        from dmservo.kernel_aot import compile_kernel

        aot = load_aot(compile_kernel(Path(tmp)))
        candidates += [("aot, Cython (PlantIntegrator.advance)", lambda: run_integrator(aot, u, td)),
                       ("aot, Cython, direct kernel.advance", lambda: run_numba_direct(aot, u, td))]
        lib = build_c(Path(tmp))
        if lib is not None:
            candidates += [("C (gcc -O3), one ctypes call per step", lambda: run_c_calls(lib, u, td)),
                           ("C (gcc -O3), loop in C", lambda: run_c_loop(lib, u, td))]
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
            "| max abs theta_m - ref (rad) | max abs theta_m - python (rad) |",
            "|---|---|---|---|---|---|"]
    for name, cost, (s, r, e), err, theta in rows:
        same = float(np.abs(theta - theta_python).max())
        out.append(f"| {name} | {cost:.1f} | {cost / floor:.2f} | {s} / {r} / {e} | {err:.2e} | {same:.1e} |")
    if lib is None:
        out.append("(gcc not found: no C rows)")

    if compile_time and nb.compiled:
        cold, warm = [], []
        with tempfile.TemporaryDirectory(prefix="dmservo_bench_cache_") as tmp:
            for i in range(repeats):
                cache = Path(tmp) / f"cold{i}"
                cold.append(startup_time(cache)[0])
                warm.append(startup_time(cache)[0])
            plain = [startup_time(Path(tmp) / "plain", no_numba=True)[0] for _ in range(repeats)]
        out += ["", f"start-up of a fresh process (import the plant, first step), median of {repeats}:", "",
                "| kernel | s |", "|---|---|",
                f"| numba, empty cache (compiles) | {statistics.median(cold):.2f} |",
                f"| numba, cache filled by an earlier process | {statistics.median(warm):.2f} |",
                f"| python (DMSERVO_NO_NUMBA=1) | {statistics.median(plain):.2f} |"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-compile-time", action="store_true", help="skip the cold/warm start-up measurement")
    args = ap.parse_args()
    print(f"machine: {machine()}")
    print(f"date: {time.strftime('%Y-%m-%d')}; command: python benchmarks/bench_plant_kernel.py --repeats {args.repeats}")
    print("\n".join(report(args.repeats, not args.no_compile_time)))


if __name__ == "__main__":
    main()
