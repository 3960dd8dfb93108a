"""What each FMU's calls cost a master per base step at 1 ms: fmi2DoStep, fmi2SetReal of its inputs,
fmi2GetReal (and GetInteger, GetBoolean) of its outputs, each called from C (``fmu_loop.c``)
10 000 times in a row, so that the time is the FMU's own.

Optionally against another build of the same FMUs (``--against DIR``, e.g. one made by main's
sources): both are loaded into this one process (each FMU runs its own code) and measured
interleaved; medians of ``--repeats`` rounds.

Run:  python benchmarks/bench_fmu_calls.py [--build-dir DIR] [--against DIR] [--repeats 5]
"""
from __future__ import annotations

import argparse
import ctypes
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from benchlib import load_average, machine  # noqa: E402

H = 0.001
N = 10_000
#: per FMU: Real inputs, Real outputs, Integer outputs, Boolean outputs (what the SSDs connect and record)
CALLS = {
    "DualMotorPlant": (("u", "T_d"), ("theta_m", "omega_m", "theta_1", "theta_2", "omega_1", "omega_2", "i_1", "i_2",
                                      "tau_1", "tau_2"), (), ()),
    "AcacController": (("theta_ref", "theta_m"), ("u", "e", "f1_hat", "f2_hat", "g0_hat", "g1_hat", "u_gs", "u_i",
                                                  "u_f"), ("n_samples",), ("saturated",)),
    "ServoScenario": ((), ("theta_ref", "T_d"), (), ()),
}
KINDS = (("doStep", 0, "fmi2DoStep"), ("set inputs", 1, "fmi2SetReal"), ("get Reals", 2, "fmi2GetReal"),
         ("get Integers", 3, "fmi2GetInteger"), ("get Booleans", 4, "fmi2GetBoolean"))


class Opened:
    """One FMU instance, initialized, with its value references."""

    def __init__(self, fmu: Path, where: Path, name: str):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        folder = extract(str(fmu), str(where))
        md = read_model_description(folder)
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.slave = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                               instanceName=name)
        self.slave.instantiate()
        self.slave.setupExperiment(startTime=0.0)
        self.slave.enterInitializationMode()
        self.slave.exitInitializationMode()
        self.t = 0.0

    def fn(self, name: str):
        return ctypes.cast(getattr(self.slave.dll, name), ctypes.c_void_p)

    def calls(self, lib, model: str, kind: int, function: str) -> float | None:
        """us per call of ``N`` calls of one kind, or None where the FMU has nothing of that kind."""
        ins, reals, ints, bools = CALLS[model]
        names = {1: ins, 2: reals, 3: ints, 4: bools}.get(kind, ())
        if kind and not names:
            return None
        vr = (ctypes.c_uint * max(1, len(names)))(*[self.vr[n] for n in names])
        values = (ctypes.c_double * max(1, len(names)))(*([0.1] * len(names)))
        ints_out = (ctypes.c_int * max(1, len(names)))()
        t0 = time.perf_counter()
        failed = lib.dmservo_fmu_calls(ctypes.c_void_p(self.slave.component), kind, self.fn(function), N,
                                       ctypes.c_double(self.t), ctypes.c_double(H), vr, ctypes.c_size_t(len(names)),
                                       values, ints_out)
        el = time.perf_counter() - t0
        if failed:
            raise RuntimeError(f"{model}: {function} failed at call {failed - 1}")
        if kind == 0:
            self.t += N * H
        return el / N * 1e6


def measure(builds: dict[str, Path], repeats: int) -> dict[tuple[str, str, str], float]:
    with tempfile.TemporaryDirectory(prefix="dmservo_bench_calls_") as tmp:
        tmp = Path(tmp)
        so = tmp / "fmu_loop.so"
        subprocess.run([shutil.which("gcc") or "gcc", "-O2", "-shared", "-fPIC", str(HERE / "fmu_loop.c"), "-o",
                        str(so)], check=True)
        lib = ctypes.CDLL(str(so))
        opened = {(label, model): Opened(folder / "fmus" / f"{model}.fmu", tmp / label / model, f"{label}-{model}")
                  for label, folder in builds.items() for model in CALLS}
        times: dict[tuple[str, str, str], list[float]] = {}
        for _ in range(repeats):
            for (label, model), o in opened.items():
                for what, kind, function in KINDS:
                    us = o.calls(lib, model, kind, function)
                    if us is not None:
                        times.setdefault((label, model, what), []).append(us)
        return {key: statistics.median(v) for key, v in times.items()}


def table(result: dict[tuple[str, str, str], float], builds: list[str]) -> list[str]:
    head = "| FMU | call | " + " | ".join(f"{b}, us per call" for b in builds) + (" | ratio |" if len(builds) == 2 else " |")
    out = [head, "|" + "---|" * (head.count("|") - 1)]
    for model in CALLS:
        for what, _, _ in KINDS:
            cells = [result.get((b, model, what)) for b in builds]
            if cells[0] is None:
                continue
            row = f"| {model} | {what} | " + " | ".join(f"{c:.3f}" for c in cells)
            if len(builds) == 2:
                row += f" | {cells[1] / cells[0]:.1f}x"
            out.append(row + " |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--build-dir", type=Path, required=True, help="a dmservo build folder (its fmus/)")
    ap.add_argument("--against", type=Path, help="another build folder, measured alongside (the ratio column)")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    builds = {"this build": args.build_dir}
    if args.against:
        builds["other build"] = args.against
    print(f"Machine: {machine()}; load average {load_average()}")
    result = measure(builds, args.repeats)
    print(f"{N} calls of each kind from C, h = {H * 1e3:g} ms, medians of {args.repeats}; load average {load_average()}\n")
    print("\n".join(table(result, list(builds))))


if __name__ == "__main__":
    main()
