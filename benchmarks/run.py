"""The benchmark suite in one command; prints markdown, ``--write`` puts it into
docs/benchmarks.md (between its ``<!-- run.py begin -->`` and ``<!-- run.py end -->`` lines; the
rest of that file is left as it is).

    python benchmarks/run.py [--repeats 5] [--write] [--quick] [--build-dir DIR]

1. the plant FMU's cost per communication step at h = 1 ms and 10 ms, at the plant's required
   accuracy (``bench_plant_step.py``);
2. the 10 s ``sine_facac`` system: this master (Gauss-Seidel and Jacobi) against fmpy's
   ``simulate_ssp`` and libcosim (``numWorkerThreads="0"``) on the same SSP, at 1 ms and 10 ms,
   and where this master's time goes (``bench_system.py``);
3. FMI overhead: the co-simulation against the same plant and controller code in-process;
4. memory of a one-hour run with an output interval (``bench_memory.py``, a fresh process);
5. the plant's integration against a compiled implementation of the same method
   (``bench_plant_kernel.py``);
6. the speed targets, each with its measured number;
7. ``dmservo simulate`` as whole processes from the shell (the 60 s ``sine_facac``) against
   libcosim and fmpy's ``simulate_ssp`` processes, start-up, and the share of a run spent writing
   results (``bench_simulate.py``);
8. ``dmservo sweep`` of the 400 runs of ``docs/sweep.md``: runs per second per worker;
9. the compiled-speed targets, each from the tables above, with what the time is spent on.

The FMUs and SSPs are built from the current sources into a temporary folder first (``--build-dir``
reuses a build).  Every time is a median of ``--repeats`` runs (at least 5 unless ``--quick``);
comparisons run interleaved in this one process.  ``--quick``: 3 repeats, a 10-minute memory
run, no start-up or compile-time measurements, a sweep of 80 runs (for trying things, not for the record).
"""
from __future__ import annotations

import argparse
import json
import re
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
from orchestrator.fileio import write_atomic  # noqa: E402

DOC = REPO / "docs" / "benchmarks.md"
BEGIN, END = "<!-- run.py begin -->", "<!-- run.py end -->"
#: the speed targets
REAL_TIME_FACTOR = 50.0
OUTSIDE_DO_STEP = 0.20
KERNEL_RATIO = 3.0
#: the compiled-speed targets: the 10 s sine_facac at 1 ms through the FMUs (whole call, steps per
#: base step, against the in-process loop), the sweep's runs per second per worker against the
#: study of docs/sweep.md before the compiled loop (400 runs in 133.8 s on 2 workers), the plant
#: FMU's doStep at 10 ms against the C loop of table 5
WHOLE_CALL = 0.067
STEP_US = 4.0
OVER_IN_PROCESS = 2.0
SWEEP_BEFORE = 400 / 133.8 / 2
SWEEP_GAIN = 4.0
PLANT_OVER_C = 1.5
#: the study of docs/sweep.md, "ACAC against FACAC on 200 perturbed plants"
SWEEP_ARGS = ("--system", "sine_acac", "--system", "sine_facac", "--seed", "2026",
              "--vary", "plant.J_m=normal:0.028:0.004", "--vary", "plant.k_0=uniform:400:700",
              "--vary", "plant.alpha=uniform:0.25:0.75", "--vary", "plant.F_c=uniform:0.5:1.5",
              "--vary", "plant.w=uniform:3.5:8")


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
        out.append(f"| plant: one FMU step at h = 10 ms well under 1 ms | {plant10[0][2]:.1f} us | "
                   f"{yes(plant10[0][2] < 100.0)} |")
    return out


def run_sweep(build_dir: Path, samples: int, workers: int = 2) -> dict:
    """``dmservo sweep`` of the study of docs/sweep.md as a process; what it prints of its rate."""
    with tempfile.TemporaryDirectory(prefix="dmservo_bench_sweep_") as tmp:
        cmd = [sys.executable, "-m", "dmservo.cli", "sweep", *SWEEP_ARGS, "--samples", str(samples),
               "--workers", str(workers), "--build-dir", str(build_dir), "--no-plot", "--no-progress",
               "--output-file", str(Path(tmp) / "sweep.parquet")]
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"dmservo sweep failed: {r.stderr[-2000:]}")
    found = re.search(r"ran (\d+) runs in ([\d.]+) s on (\d+) workers", r.stdout)
    if not found:
        raise RuntimeError(f"dmservo sweep printed no rate: {r.stdout[-2000:]}")
    runs, seconds, n = int(found[1]), float(found[2]), int(found[3])
    return {"runs": runs, "seconds": seconds, "workers": n, "wall": wall,
            "per_worker": runs / seconds / n, "command": "dmservo sweep " + " ".join(
                [*SWEEP_ARGS, "--samples", str(samples), "--workers", str(workers), "--no-plot", "--no-progress"])}


def compiled_targets(system: dict, plant: dict, kernel_rows: list[str], shell: dict, sweep: dict) -> list[str]:
    """The compiled-speed targets, each with its figure from the tables above."""
    rows = system["rows"]
    by = {r.name: r for r in rows}
    n = int(round(bench_system.STOP / 0.001))
    gs = by["this master, Gauss-Seidel, h = 1 ms"].sample
    pure = next(r for r in rows if r.name.startswith("in-process") and r.step == 0.001).sample
    python_loop = by.get(f"{bench_system.PYTHON_LOOP}, Gauss-Seidel, h = 1 ms")
    steps = statistics.median(run.steps for run in gs.results)
    breakdown = system["breakdown"][("gauss-seidel", 0.001)]
    do_step = {c: statistics.median(r.timing.calls.do_step[c] for r in breakdown) / n * 1e6
               for c in breakdown[0].timing.calls.do_step}
    out = ["| target | measured | verdict |", "|---|---|---|",
           f"| 10 s `sine_facac` at 1 ms through the FMUs, whole call, >= {10 / WHOLE_CALL:.0f}x real time "
           f"(<= {WHOLE_CALL * 1e3:.0f} ms) | {gs.median * 1e3:.0f} ms, {10 / gs.median:.0f}x"
           + (f" (its Python loop: {python_loop.sample.median * 1e3:.0f} ms)" if python_loop else "")
           + f" | {yes(gs.median <= WHOLE_CALL)} |",
           f"| the same, steps phase <= {STEP_US:g} us per base step | {steps / n * 1e6:.1f} us (doStep: "
           + ", ".join(f"{c} {v:.2f}" for c, v in do_step.items()) + f" us) | {yes(steps / n * 1e6 <= STEP_US)} |",
           f"| the same within {OVER_IN_PROCESS:g}x of the in-process loop (`closed_loop.run`) | whole call "
           f"{gs.median / pure.median:.2f}x ({gs.median:.3f} s / {pure.median:.3f} s), steps phase "
           f"{steps / pure.median:.2f}x | {yes(gs.median / pure.median <= OVER_IN_PROCESS)} |"]
    out += [line for line in shell if line.startswith("| ") and "**" in line and not line.startswith("| writing")]
    out.append(f"| `dmservo sweep` of {sweep['runs']} runs of 10 s: runs per second per worker >= {SWEEP_GAIN:g}x "
               f"before ({SWEEP_BEFORE:.2f}: docs/sweep.md, 400 runs in 133.8 s on 2 workers) | "
               f"{sweep['per_worker']:.2f} ({sweep['runs']} runs in {sweep['seconds']:.1f} s on {sweep['workers']} "
               f"workers), {sweep['per_worker'] / SWEEP_BEFORE:.2f}x | "
               f"{yes(sweep['per_worker'] >= SWEEP_GAIN * SWEEP_BEFORE)} |")
    alone = [r for r in plant["rows"] if r[0] == 0.01 and r[1] == bench_plant_step.DO_STEP_ALONE]
    c_loop = [float(line.split("|")[2]) for line in kernel_rows if line.startswith("| C (gcc -O3), loop in C")]
    if alone and c_loop:
        ratio = alone[0][2] / c_loop[0]
        out.append(f"| the plant FMU's doStep at 10 ms within {PLANT_OVER_C:g}x of the C loop of table 5 | "
                   f"{alone[0][2]:.1f} us / {c_loop[0]:.1f} us = {ratio:.2f}x | {yes(ratio <= PLANT_OVER_C)} |")
    else:
        out.append(f"| the plant FMU's doStep at 10 ms within {PLANT_OVER_C:g}x of the C loop of table 5 | "
                   "not measured (no C loop row in table 5) | |")
    return out


def profile(build_dir: Path, top: int = 12) -> list[str]:
    """Where the 10 s ``sine_facac`` at 1 ms spends its time, by function (cProfile, one run after a
    warm-up): the functions of most own time, with their share of the profiled run.  The profiler
    slows Python functions more than C, so the shares of the FMUs' Python code are upper bounds."""
    import cProfile
    import pstats

    from orchestrator import simulate

    ssp = build_dir / "ssp" / f"{bench_system.SYSTEM}.ssp"
    simulate(ssp, stop_time=bench_system.STOP)
    profiler = cProfile.Profile()
    profiler.enable()
    simulate(ssp, stop_time=bench_system.STOP)
    profiler.disable()
    stats = pstats.Stats(profiler)
    total = stats.total_tt
    rows = sorted(stats.stats.items(), key=lambda kv: -kv[1][2])[:top]
    out = ["| function (file:line) | calls | own s | share of the profiled run |", "|---|---|---|---|"]
    for (file, line, name), (_, calls, own, _, _) in rows:
        where = f"{Path(file).parent.name}/{Path(file).name}:{line}" if file != "~" else "built-in"
        out.append(f"| `{name}` ({where}) | {calls} | {own:.3f} | {own / total:.0%} |")
    out.append(f"| (all, profiled) | | {total:.3f} | 100% |")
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
            "`benchmarks/bench_plant_step.py`: the plant's accuracy scenario (u = 250 sin(2 pi t) V held over "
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
            "`dmservo.studies.closed_loop.run` steps the same scenario, `AcacLaw` and `PlantIntegrator` in one Python loop "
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
            "the plant FMU ships and the in-process callers run, `dmservo/build/aot.py`), in the plant FMU stepped from C "
            "(`benchmarks/fmu_loop.c`), and as a C port of the same method (`benchmarks/plant_kernel.c`, gcc -O3: "
            "the anchor of this table, kept for it), at equal accuracy.", ""]
    out += kernel + [""]

    print("5/5 targets", file=sys.stderr)
    out += ["### 6. The speed targets", ""]
    out += targets(system, memory, kernel) + [""]

    print("7 dmservo simulate processes ...", file=sys.stderr)
    out += ["### 7. `dmservo simulate` from the shell", "", "`benchmarks/bench_simulate.py`:", ""]
    shell = bench_simulate.tables(bench_simulate.measure(build_dir, repeats), repeats)
    out += shell + [""]

    print("8 dmservo sweep ...", file=sys.stderr)
    sweep = run_sweep(build_dir, 40 if args.quick else 200)
    out += ["### 8. `dmservo sweep`", "",
            f"`{sweep['command']}` (the study of `docs/sweep.md`, as a process, on this build): "
            f"{sweep['runs']} runs in {sweep['seconds']:.1f} s on {sweep['workers']} workers as it prints them "
            f"({sweep['wall']:.1f} s for the whole command, cluster start-up included): "
            f"{sweep['runs'] / sweep['seconds']:.2f} runs/s, {sweep['per_worker']:.2f} per worker.", ""]

    out += ["### 9. The compiled-speed targets", ""]
    out += compiled_targets(system, plant, kernel, shell, sweep) + [""]
    out += ["Where the 10 s `sine_facac` at 1 ms spends its time, by function (`cProfile`, one run after a warm-up; "
            "the profiler slows Python code more than C, so the shares of Python functions are upper bounds):", ""]
    out += profile(build_dir) + [""]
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
    ap.add_argument("--quick", action="store_true", help="3 repeats, a 10-minute memory run, no start-up or compile times, 80 sweep runs")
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
