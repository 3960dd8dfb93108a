"""Helpers shared by the benchmark scripts: the machine, medians of interleaved runs, the build.

Not a package: the scripts put ``benchmarks/`` on ``sys.path`` (they are run as files).
"""
from __future__ import annotations

import importlib.metadata
import os
import platform
import shutil
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("fmpy", "pythonfmu", "libcosimpy", "Cython", "numpy", "scipy")


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def versions(packages=PACKAGES) -> str:
    out = []
    for name in packages:
        try:
            out.append(f"{name} {importlib.metadata.version(name)}")
        except importlib.metadata.PackageNotFoundError:
            out.append(f"{name} (not installed)")
    return ", ".join(out)


def gcc_version() -> str:
    gcc = shutil.which("gcc")
    if not gcc:
        return "none"
    return subprocess.run([gcc, "-dumpfullversion"], capture_output=True, text=True).stdout.strip()


def load_average() -> str:
    try:
        return " ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        return "n/a"


def machine() -> str:
    """One line: CPU, cores, OS, Python, the packages that matter, gcc."""
    return (f"{cpu_model()}, {os.cpu_count()} logical CPUs, {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}, {versions()}, gcc {gcc_version()}")


@dataclass
class Sample:
    """Wall and CPU seconds of the runs of one candidate, plus what the last run returned."""

    wall: list[float] = field(default_factory=list)
    cpu: list[float] = field(default_factory=list)
    results: list = field(default_factory=list)

    @property
    def result(self):
        return self.results[-1]

    @property
    def median(self) -> float:
        return statistics.median(self.wall)

    @property
    def cpu_median(self) -> float:
        return statistics.median(self.cpu)


def interleaved(candidates: dict[str, Callable[[], object]], repeats: int, warm_up: bool = True) -> dict[str, Sample]:
    """Run every candidate ``repeats`` times, round-robin (so that a change of the machine's load
    hits all of them alike), after one untimed warm-up run each; wall and CPU time per run."""
    samples = {name: Sample() for name in candidates}
    if warm_up:
        for fn in candidates.values():
            fn()
    for _ in range(repeats):
        for name, fn in candidates.items():
            c0, t0 = time.process_time(), time.perf_counter()
            result = fn()
            t1, c1 = time.perf_counter(), time.process_time()
            s = samples[name]
            s.wall.append(t1 - t0)
            s.cpu.append(c1 - c0)
            s.results.append(result)
    return samples


def build(out_dir: Path) -> Path:
    """``dmservo build --out-dir out_dir`` (the FMUs and SSPs of the current sources)."""
    subprocess.run([sys.executable, "-m", "dmservo.cli", "build", "--out-dir", str(out_dir)], check=True,
                   stdout=subprocess.DEVNULL)
    return out_dir


def fmt(x: float, digits: int = 3) -> str:
    """A number with ``digits`` significant digits, without an exponent for ordinary sizes."""
    if x != x:
        return "n/a"
    if x == 0 or 1e-3 <= abs(x) < 1e6:
        return f"{x:.{digits}g}" if abs(x) < 10 ** digits else f"{x:.0f}"
    return f"{x:.{digits - 1}e}"
