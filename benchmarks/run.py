"""The benchmark suite of issue 8, in one command; prints markdown, ``--write`` puts it into
docs/benchmarks.md (between its ``<!-- run.py begin -->`` and ``<!-- run.py end -->`` lines; the
rest of that file is left as it is).

    python benchmarks/run.py [--repeats 5] [--write] [--quick] [--build-dir DIR]

1. the plant FMU's cost per communication step at h = 1 ms and 10 ms, at the accuracy the plant
   issue asks for (``bench_plant_step.py``);
2. the 10 s ``sine_facac`` system: this master (Gauss-Seidel and Jacobi) against fmpy's
   ``simulate_ssp`` and libcosim (``numWorkerThreads="0"``) on the same SSP, at 1 ms and 10 ms,
   and where this master's time goes (``bench_system.py``);
3. FMI overhead: the co-simulation against the same plant and controller code in-process;
4. memory of a one-hour run with an output interval (``bench_memory.py``, a fresh process);
5. the plant's integration against a compiled implementation of the same method
   (``bench_plant_kernel.py``);
6. the targets of issue 8, each with its measured number;
7. ``dmservo simulate`` as whole processes from the shell (the 60 s ``sine_facac``) against
   libcosim and fmpy's ``simulate_ssp`` processes, start-up, and the share of a run spent writing
   results: the targets of issue 14 (``bench_simulate.py``).

The FMUs and SSPs are built from the current sources into a temporary folder first (``--build-dir``
reuses a build).  Every time is a median of ``--repeats`` runs (at least 5 unless ``--quick``);
comparisons run interleaved in this one process.  ``--quick``: 3 repeats, a 10-minute memory
run, no start-up measurement of the plant (for trying things, not for the record).
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import bench_plant_kernel  # noqa: E402
import bench_plant_step  # noqa: E402
import bench_simulate  # noqa: E402
import bench_system  # noqa: E402
from benchlib import REPO, build, load_average, machine  # noqa: E402

from dmservo_orchestrator.fileio import write_atomic  # noqa: E402

DOC = REPO / "docs" / "benchmarks.md"
BEGIN, END = "<!-- run.py begin -->", "<!-- run.py end -->"
#: the targets of issue 8
REAL_TIME_FACTOR = 50.0
OUTSIDE_DO_STEP = 0.20
KERNEL_RATIO = 3.0


def yes(ok: bool) -> str:
    return "**met**" if ok else "**not met**"


def fmi_overhead(rows, breakdown) -> list[str]:
    out = ["| h | in-process (closed_loop.run), us per step | co-simulation, Gauss-Seidel, steps phase, us per step "
           "| ratio | whole call: in-process s / co-simulation s |", "|---|---|---|---|---|"]
    for step in (0.001, 0.01):
        n = int(round(bench_system.STOP / step))
        pure = next(r for r in rows if r.name.startswith("in-process") and r.step == step).sample
        cosim = bench_system.untimed(rows, "gauss-seidel", step).sample
        steps = sorted(run.steps for run in cosim.results)[len(cosim.results) // 2]
        out.append(f"| {step * 1e3:g} ms | {pure.median / n * 1e6:.1f} | {steps / n * 1e6:.1f} "
                   f"| {steps / pure.median:.1f} | {pure.median:.3f} / {cosim.median:.3f} |")
    return out


def targets(system: dict, memory: dict, kernel_rows: list[str]) -> list[str]:
    rows = system["rows"]
    by = {r.name: r for r in rows}

    def wall(name):
        return by[name].sample.median

    gs1, gs10 = wall("this master, Gauss-Seidel, h = 1 ms"), wall("this master, Gauss-Seidel, h = 10 ms")
    out = ["| target | measured | verdict |", "|---|---|---|"]
    out.append(f"| 10 s `sine_facac` >= {REAL_TIME_FACTOR:g}x real time (<= {10 / REAL_TIME_FACTOR:.1f} s), "
               f"at the SSP's base step of 1 ms | {gs1:.3f} s, {10 / gs1:.0f}x | {yes(10 / gs1 >= REAL_TIME_FACTOR)} |")
    out.append(f"| the same at h = 10 ms = Ts (`--step-size 0.01`; the Gauss-Seidel loop does not depend on the step) "
               f"| {gs10:.3f} s, {10 / gs10:.0f}x | {yes(10 / gs10 >= REAL_TIME_FACTOR)} |")
    for (algorithm, step), results in system["breakdown"].items():
        if algorithm != "gauss-seidel":
            continue
        outside = statistics.median(r.timing.outside_do_step() for r in results)
        out.append(f"| time outside the FMUs' doStep <= {OUTSIDE_DO_STEP:.0%} of the steps, Gauss-Seidel, "
                   f"h = {step * 1e3:g} ms | {outside:.0%} | {yes(outside <= OUTSIDE_DO_STEP)} |")
    for step in (0.001, 0.01):
        ms = f"h = {step * 1e3:g} ms"
        ours = wall(f"this master, Jacobi, {ms}")
        ours_gs = wall(f"this master, Gauss-Seidel, {ms}")
        fm, lc = wall(f"fmpy simulate_ssp, {ms}"), wall(f"libcosim, numWorkerThreads=0, {ms}")
        out.append(f"| this master no slower than fmpy's runner or libcosim, same SSP, {ms} | Jacobi {ours:.3f} s, "
                   f"Gauss-Seidel {ours_gs:.3f} s; fmpy {fm:.3f} s, libcosim {lc:.3f} s "
                   f"| {yes(max(ours, ours_gs) <= min(fm, lc))} |")
    ratios = {}
    for line in kernel_rows:  # the FMU runs the kernel compiled ahead of time
        for row in ("the plant FMU: fmi2SetReal + fmi2DoStep + fmi2GetReal from a C loop",
                    "compiled (PlantIntegrator.advance)"):
            if line.startswith(f"| {row} |"):
                ratios[row] = float(line.split("|")[3])
    if ratios:
        row, ratio = next(iter(ratios.items()))
        out.append(f"| the plant's integration within {KERNEL_RATIO:g}x of the compiled implementation (C loop), "
                   f"equal accuracy ({row.split(' (')[0]}, the FMU's kernel) | {ratio:.2f}x | {yes(ratio <= KERNEL_RATIO)} |")
    growth = memory["rss_end"] - memory["rss_5min"]
    spread = memory["rss_max_after_5min"] - memory["rss_min_after_5min"]
    flat = spread <= 1 << 20
    out.append(f"| a one-hour run with an output interval keeps its memory flat | resident set after 5 min to the "
               f"end: {growth / 1024:+.0f} kB (spread {spread / 1024:.0f} kB) | {yes(flat)} |")
    plant10 = [r for r in system.get("plant_rows", []) if r[0] == 0.01 and r[1].startswith("FMU, fmpy")]
    if plant10:
        out.append(f"| plant issue: one FMU step at h = 10 ms well under 1 ms | {plant10[0][2]:.1f} us | "
                   f"{yes(plant10[0][2] < 100.0)} |")
    return out


def run_memory(build_dir: Path, stop_time: float) -> dict:
    r = subprocess.run([sys.executable, str(HERE / "bench_memory.py"), "--build-dir", str(build_dir),
                        "--stop-time", str(stop_time), "--json"], capture_output=True, text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def suite(args) -> list[str]:
    if args.build_dir is not None:
        return _suite(args, args.build_dir)
    with tempfile.TemporaryDirectory(prefix="dmservo_bench_build_") as tmp:
        return _suite(args, build(Path(tmp)))


def _suite(args, build_dir: Path) -> list[str]:
    repeats = args.repeats
    started = time.strftime("%Y-%m-%d %H:%M")
    load0 = load_average()
    t0 = time.perf_counter()
    command = "python benchmarks/run.py" + (f" --repeats {repeats}" if repeats != 5 else "") + \
              (" --quick" if args.quick else "")
    out = [BEGIN, "",
           f"Machine: {machine()}.  ",
           f"Date: {started}; command: `{command}`; load average (1, 5, 15 min) {load0} at the start, "
           "LOAD_END at the end (a shared machine: other processes ran too; CPU s next to wall s shows it).",
           ""]

    print("1/5 plant step ...", file=sys.stderr)
    plant = bench_plant_step.measure(build_dir / "fmus" / "DualMotorPlant.fmu", repeats)
    out += ["### 1. The plant FMU, cost of one communication step", "",
            "`benchmarks/bench_plant_step.py`: the plant issue's accuracy scenario (u = 250 sin(2 pi t) V held over "
            "10 ms: the gears separate and re-engage twice a second; 5 N.m load step at 5 s), the FMU's default "
            "tolerances (rtol 1e-8, atol 1e-10, h_max 10 ms).", ""]
    out += bench_plant_step.table(plant) + [""]

    print("2/5 system ...", file=sys.stderr)
    system = bench_system.measure(build_dir, repeats, thread_pool=args.libcosim_thread_pool)
    system["plant_rows"] = plant["rows"]
    out += ["### 2. The `sine_facac` system: this master, fmpy's runner and libcosim", "",
            "`benchmarks/bench_system.py`: the same SSP archive for all (libcosim gets a copy whose "
            "`osp:FixedStepAlgorithm` carries `numWorkerThreads=\"0\"` and the step as `baseStepSize`); every "
            f"run records all {len(system['outputs'])} output connectors at every step (libcosim, which keeps no "
            "time series of Booleans, all but the controller's `saturated`). The result columns check that the runs compute "
            "the same thing: Jacobi runs against this master's Jacobi run, the 10 ms Gauss-Seidel run against "
            "the 1 ms one (at the common instants), the in-process loop against the co-simulation.", ""]
    out += bench_system.tables(system, repeats) + [""]
    out += ["### 3. FMI overhead: the co-simulation against the same code in-process", "",
            "`dmservo.closed_loop.run` steps the same scenario, `AcacLaw` and `PlantIntegrator` in one Python loop "
            "with the master's Gauss-Seidel semantics (its theta_m equals the co-simulation's to 1e-13 rad, "
            "table 2). From the runs of table 2:", ""]
    out += fmi_overhead(system["rows"], system["breakdown"]) + [""]

    print("3/5 memory ...", file=sys.stderr)
    memory = run_memory(build_dir, 600.0 if args.quick else 3600.0)
    import bench_memory

    out += ["### 4. Memory of a long run", "", "`benchmarks/bench_memory.py` (a fresh process):", ""]
    out += bench_memory.table(memory) + [""]

    print("4/5 plant kernel ...", file=sys.stderr)
    kernel = bench_plant_kernel.report(repeats, compile_time=not args.quick, build_dir=build_dir)
    out += ["### 5. The plant's integration against compiled code", "",
            "`benchmarks/bench_plant_kernel.py`: the plant's integrator (adaptive Dormand-Prince 5(4) with located "
            "contact and stick events, rtol 1e-8, atol 1e-10, h_max 10 ms) on the scenario of table 1, 1000 "
            "communication steps of 10 ms, as its pure-Python source, compiled ahead of time by Cython (the module "
            "the plant FMU ships and the in-process callers run, `dmservo/aot.py`), in the plant FMU stepped from C "
            "(`benchmarks/fmu_loop.c`), and as a C port of the same method (`benchmarks/plant_kernel.c`, gcc -O3: "
            "the anchor of this table, kept for it), at equal accuracy.", ""]
    out += kernel + [""]

    print("5/5 targets", file=sys.stderr)
    out += ["### 6. The targets of issue 8", ""]
    out += targets(system, memory, kernel) + [""]

    print("7 dmservo simulate processes ...", file=sys.stderr)
    out += ["### 7. `dmservo simulate` from the shell: the targets of issue 14", "",
            "`benchmarks/bench_simulate.py`:", ""]
    out += bench_simulate.tables(bench_simulate.measure(build_dir, repeats), repeats) + [""]
    out.append(f"The suite took {time.perf_counter() - t0:.0f} s.")
    out += ["", END]
    load1 = load_average()
    return [line.replace("LOAD_END", load1) for line in out]


def write(lines: list[str], doc: Path = DOC) -> None:
    text = doc.read_text(encoding="utf-8") if doc.exists() else ""
    block = "\n".join(lines)
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        _, tail = rest.split(END, 1)
        text = head + block + tail
    else:
        text = text.rstrip("\n") + "\n\n## Measured\n\n" + block + "\n"
    write_atomic(doc, text.encode("utf-8"), "benchmark record")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="runs per figure (median); at least 5 for the record")
    ap.add_argument("--write", action="store_true", help=f"write the tables into {DOC.relative_to(REPO)}")
    ap.add_argument("--quick", action="store_true", help="3 repeats, a 10-minute memory run, no start-up times")
    ap.add_argument("--build-dir", type=Path, help="use these built FMUs and SSPs (default: build into a temporary folder)")
    ap.add_argument("--libcosim-thread-pool", action="store_true",
                    help="also run libcosim with its default thread pool (slow: about 20x, docs/other-tools.md)")
    args = ap.parse_args()
    if args.quick and args.repeats == 5:
        args.repeats = 3
    lines = suite(args)
    print("\n".join(lines))
    if args.write:
        write(lines)
        print(f"written into {DOC}", file=sys.stderr)


if __name__ == "__main__":
    main()
