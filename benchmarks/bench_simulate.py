"""``dmservo simulate`` as a user runs it: whole processes from the shell, side by side.

The 60 s ``sine_facac`` at the SSP's 1 ms base step (60 000 steps), every output recorded; each
candidate is one fresh process (interpreter start, imports, unpacking, instantiation, the run,
the result, exit), timed from the outside, candidate after candidate, ``--repeats`` rounds after
one warm-up round; medians.  CPU is the children's user + system time.

* ``dmservo simulate SSP --stop-time 60 --output-file run.csv -q`` (the default Gauss-Seidel) and
  ``--algorithm jacobi`` (the coupling of the other two): every output to CSV;
* libcosim (libcosimpy, ``numWorkerThreads="0"``, 1 ms) on the same SSP, its time-series observer
  on the same outputs (all but the Booleans, which it keeps no time series of), kept in memory (no file:
  an advantage to it);
* fmpy's ``simulate_ssp`` (1 ms, the SSD's parameter set), its result in memory (the same);
* start-up: ``python -c pass``, ``python -c "import numpy"`` (what the plant's and the master's
  arrays cost before anything else), ``dmservo simulate`` of one step of the plant FMU alone
  (``--stop-time 0.01 --step-size 0.01``) and of the SSP (everything but the steps and the rows),
  with the caches warm (the master's compiled loop, the FMUs' bytecode, the plant's kernel) and
  on an empty cache (a fresh ``DMSERVO_CACHE_DIR`` each run: everything compiled and copied once).

Every process runs with Python's own bytecode cache as a user has it (``PYTHONDONTWRITEBYTECODE``
taken out of the environment, the ``__pycache__`` folders filled by the warm-up round).

Then, in this process, the write share: the time spent inside the result writer (its ``start``,
every ``record``, ``finish``: gathering, formatting, writing, the atomic rename) as a share of the
whole ``simulate()`` call, CSV and Parquet, every step recorded; medians of ``--repeats``.

Run:  python benchmarks/bench_simulate.py [--repeats 5] [--build-dir DIR] [--write]
(``--write`` puts the tables into docs/benchmarks.md between its ``bench_simulate.py`` markers;
``python benchmarks/run.py`` runs the same as its part 7.)
"""
from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from benchlib import REPO, build, load_average, machine  # noqa: E402

SYSTEM = "sine_facac"
STOP = 60.0
STEP = 0.001
#: the targets: 60 s at 1 ms from the shell, the ratios to libcosim and fmpy in the same run, the
#: share of the writer, a one-step process
REAL_TIME_FACTOR = 80.0
OVER_LIBCOSIM = 4.0
OVER_FMPY = 10.0
WRITE_SHARE = 0.20
ONE_STEP = 0.25
DOC = REPO / "docs" / "benchmarks.md"
IMPORT_NUMPY = "python -c 'import numpy'"
ONE_STEP_FMU = "dmservo simulate DualMotorPlant.fmu, one step"
ONE_STEP_FMU_EMPTY = "dmservo simulate DualMotorPlant.fmu, one step, empty cache"
ONE_STEP_SSP = "dmservo simulate SSP, one step"
ONE_STEP_SSP_EMPTY = "dmservo simulate SSP, one step, empty cache"
BEGIN, END = "<!-- bench_simulate.py begin -->", "<!-- bench_simulate.py end -->"


def phases(fmu: str) -> None:
    """The body of the process that times the phases of a one-step run of ``fmu`` (``--child
    phases FMU``): prints JSON {phase: s}."""
    import json

    t = [("start", time.perf_counter())]
    import numpy  # noqa: F401

    t.append(("import numpy", time.perf_counter()))
    import orchestrator.system as system
    from dmservo import cli
    from orchestrator import fmu as adapter

    t.append(("import dmservo and its master", time.perf_counter()))
    checks, instantiate = system.fmu_problems, adapter.FmuComponent.instantiate

    def timed_checks(*a, **k):
        t.append(("argument parsing, output checks", time.perf_counter()))
        out = checks(*a, **k)
        t.append(("validation (the description, fmpy's findings)", time.perf_counter()))
        return out

    def timed_instantiate(self, *a):
        t.append(("reading the description, the master's set-up", time.perf_counter()))
        out = instantiate(self, *a)
        t.append(("instantiation (extraction, the FMU's binary and Python code)", time.perf_counter()))
        return out
    system.fmu_problems, adapter.FmuComponent.instantiate = timed_checks, timed_instantiate
    try:
        cli.main(["simulate", fmu, "--stop-time", "0.01", "--step-size", "0.01", "-q",
                  "--output-file", os.devnull])
    except SystemExit:
        pass
    t.append(("initialization, the step, the result, freeing", time.perf_counter()))
    print(json.dumps({name: b - a for (_, a), (name, b) in zip(t[:-1], t[1:])}))


def child(kind: str, ssp: str) -> None:
    """The body of the libcosim and fmpy processes (``--child KIND SSP``)."""
    if kind == "phases":
        return phases(ssp)
    import bench_system

    bench_system.STOP = STOP
    if kind == "libcosim":
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

        log_output_level(CosimLogLevel.ERROR)
        names = bench_system.output_names(Path(ssp))
        run = bench_system.run_libcosim(Path(ssp), STEP, names)
    else:
        run = bench_system.run_fmpy(Path(ssp), STEP, bench_system.fmpy_parameter_set(Path(ssp)))
    if len(run.time) < int(STOP / STEP):
        raise SystemExit(f"{kind}: {len(run.time)} rows, expected {int(STOP / STEP)}")


def user_env(**extra) -> dict:
    """This environment as a user's: Python writes its bytecode cache (``__pycache__``)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env.update(extra)
    return env


class EmptyCache:
    """An environment whose ``DMSERVO_CACHE_DIR`` is a new empty folder each time it is used."""

    def __init__(self, root: Path) -> None:
        self.root, self.n = root, 0

    def __call__(self) -> dict:
        self.n += 1
        folder = self.root / f"empty-cache-{self.n}"
        folder.mkdir(mode=0o700)
        return user_env(DMSERVO_CACHE_DIR=str(folder))


def timed_process(cmd: list[str], env=None) -> tuple[float, float]:
    """(wall s, CPU s) of one process; ``env`` a dict, or a function giving one for this run."""
    env = env() if callable(env) else env if env is not None else user_env()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({r.returncode}): {r.stderr.strip()[-2000:]}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def processes(build_dir: Path, tmp: Path) -> dict[str, tuple[list[str], dict | None]]:
    import bench_system

    ssp = build_dir / "ssp" / f"{SYSTEM}.ssp"
    plant = build_dir / "fmus" / "DualMotorPlant.fmu"
    copy = bench_system.osp_copy(ssp, tmp / "libcosim.ssp", base_step=STEP)
    py, me = sys.executable, str(Path(__file__).resolve())
    dm = [py, "-m", "dmservo.cli", "simulate", str(ssp), "-q"]
    one_fmu = [py, "-m", "dmservo.cli", "simulate", str(plant), "--stop-time", "0.01", "--step-size", "0.01", "-q",
               "--output-file", str(tmp / "one_fmu.csv")]
    one_ssp = dm + ["--stop-time", repr(STEP), "--output-file", str(tmp / "one.csv")]
    empty = EmptyCache(tmp)
    return {
        "dmservo simulate, Gauss-Seidel, CSV": (dm + ["--stop-time", repr(STOP), "--output-file", str(tmp / "gs.csv")], None),
        "dmservo simulate --algorithm jacobi, CSV": (dm + ["--stop-time", repr(STOP), "--algorithm", "jacobi",
                                                           "--output-file", str(tmp / "jac.csv")], None),
        "libcosim (numWorkerThreads=0), in memory": ([py, me, "--child", "libcosim", str(copy)], None),
        "fmpy simulate_ssp, in memory": ([py, me, "--child", "fmpy", str(ssp)], None),
        "python -c pass": ([py, "-c", "pass"], None),
        IMPORT_NUMPY: ([py, "-c", "import numpy"], None),
        ONE_STEP_FMU: (one_fmu, None),
        ONE_STEP_FMU_EMPTY: (one_fmu, empty),
        ONE_STEP_SSP: (one_ssp, None),
        ONE_STEP_SSP_EMPTY: (one_ssp, empty),
    }


class TimedWriter:
    """Wraps a result writer; ``seconds`` is the time spent inside it."""

    def __init__(self, writer) -> None:
        self.writer, self.seconds = writer, 0.0

    def start(self, columns, n_rows) -> None:
        t = time.perf_counter()
        self.writer.start(columns, n_rows)
        self._record = self.writer.record
        if hasattr(self.writer, "record_rows"):
            self.record_rows = self._record_rows  # the compiled loop's blocks, as the writer takes them
        self.seconds += time.perf_counter() - t

    def record(self, time_, values) -> None:
        t = time.perf_counter()
        self._record(time_, values)
        self.seconds += time.perf_counter() - t

    def _record_rows(self, rows) -> None:
        t = time.perf_counter()
        self.writer.record_rows(rows)
        self.seconds += time.perf_counter() - t

    def finish(self, ok) -> None:
        t = time.perf_counter()
        self.writer.finish(ok)
        self.seconds += time.perf_counter() - t


ROW_BY_ROW = "CSV row by row (csv.writer, the writer before the block writer)"


class RowByRowCsvWriter:
    """The CSV writer before the block writer, for comparison: ``csv.writer``, one ``writerow`` a row
    (``repr`` of every float, Booleans as 0/1; the same bytes as today's ``CsvWriter``), streamed to
    ``path``."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def start(self, columns, n_rows) -> None:
        import csv

        self._file = open(self.path, "w", newline="", encoding="utf-8", buffering=1 << 16)
        self._writer = csv.writer(self._file)
        self._writer.writerow(["time"] + [c.name for c in columns])

    def record(self, time_, values) -> None:
        # Booleans as 0/1, the CSV's convention (CsvWriter); a bool is an int, so int() is exact
        self._writer.writerow((time_, *(int(v) if v is True or v is False else v for v in values)))

    def finish(self, ok) -> None:
        self._file.close()


def clock_cost(n: int = 200_000) -> float:
    """The cost of the two clock reads and the call TimedWriter adds to every row, in s."""
    noop = TimedWriter.__new__(TimedWriter)
    noop.seconds, noop._record = 0.0, lambda t, v: None
    t0 = time.perf_counter()
    for _ in range(n):
        noop.record(0.0, ())
    return (time.perf_counter() - t0) / n


def write_share(build_dir: Path, tmp: Path, repeats: int) -> dict[str, list[tuple[float, float]]]:
    """{format: [(writer s, whole call s)]}, interleaved."""
    from orchestrator import simulate
    from orchestrator.observers import CsvWriter, ParquetWriter

    ssp = build_dir / "ssp" / f"{SYSTEM}.ssp"
    simulate(ssp, stop_time=1.0, keep_in_memory=False)  # warm-up
    out = {"CSV": [], "Parquet": [], ROW_BY_ROW: []}
    per_row = clock_cost()
    rows = int(round(STOP / STEP)) + 1
    for _ in range(repeats):
        for fmt, cls, name in (("CSV", CsvWriter, "share.csv"), ("Parquet", ParquetWriter, "share.parquet"),
                               (ROW_BY_ROW, RowByRowCsvWriter, "old.csv")):
            w = TimedWriter(cls(tmp / name))
            t0 = time.perf_counter()
            simulate(ssp, stop_time=STOP, keep_in_memory=False, observers=[w])
            whole = time.perf_counter() - t0
            # take out what the wrapper itself costs per row (measured above), where it is called per row
            wrapped = 0 if hasattr(w, "record_rows") else rows
            spent = max(w.seconds - wrapped * per_row, 0.0)
            out[fmt].append((spent, whole - wrapped * per_row))
        if (tmp / "old.csv").read_bytes() != (tmp / "share.csv").read_bytes():
            raise RuntimeError("the CSV differs from csv.writer's")
    return out


def one_step_phases(build_dir: Path, repeats: int) -> dict[str, float]:
    """{phase: median s} of the one-step run of the plant FMU, each run a fresh process (warm caches)."""
    import json

    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", "phases",
           str(build_dir / "fmus" / "DualMotorPlant.fmu")]
    runs = []
    for _ in range(repeats):
        r = subprocess.run(cmd, env=user_env(), capture_output=True, text=True, check=True)
        runs.append(json.loads(r.stdout.strip().splitlines()[-1]))
    return {name: med(run[name] for run in runs) for name in runs[0]}


def measure(build_dir: Path, repeats: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="dmservo_bench_simulate_") as tmp:
        tmp = Path(tmp)
        cands = processes(build_dir, tmp)
        samples = {name: [] for name in cands}
        for name, (cmd, env) in cands.items():  # warm-up: caches, page cache, __pycache__
            timed_process(cmd, env if not isinstance(env, EmptyCache) else None)
        for _ in range(repeats):
            for name, (cmd, env) in cands.items():
                samples[name].append(timed_process(cmd, env))
        shares = write_share(build_dir, tmp, repeats)
        one_step = one_step_phases(build_dir, repeats)
    return {"processes": samples, "shares": shares, "one_step": one_step}


def med(values) -> float:
    return statistics.median(values)


def tables(m: dict, repeats: int) -> list[str]:
    p = m["processes"]
    wall = {k: med(w for w, _ in v) for k, v in p.items()}
    cpu = {k: med(c for _, c in v) for k, v in p.items()}
    ours, jac = wall["dmservo simulate, Gauss-Seidel, CSV"], wall["dmservo simulate --algorithm jacobi, CSV"]
    lc, fm = wall["libcosim (numWorkerThreads=0), in memory"], wall["fmpy simulate_ssp, in memory"]
    out = [f"{STOP:g} s of `{SYSTEM}` at {STEP * 1e3:g} ms, every output recorded, each a fresh process timed "
           f"from the shell; medians of {repeats} interleaved rounds after a warm-up round.", "",
           "| process | wall s | CPU s | x real time |", "|---|---|---|---|"]
    for k in p:
        rt = f"{STOP / wall[k]:.0f}" if "one step" not in k and "python -c" not in k else ""
        out.append(f"| {k} | {wall[k]:.3f} | {cpu[k]:.3f} | {rt} |")
    out += ["", f"Where the result writer's time goes, in-process (`simulate()`, {STOP:g} s, every step recorded; "
            "the writer's `start`, `record` of each row and `finish`: gathering, formatting, writing, renaming; "
            f"the wrapper's own clock reads taken out; medians of {repeats}):", "",
            "| format | writer s | whole call s | write share |", "|---|---|---|---|"]
    share = {}
    for fmt, runs in m["shares"].items():
        s, w = med(a for a, _ in runs), med(b for _, b in runs)
        share[fmt] = med(a / b for a, b in runs)
        out.append(f"| {fmt} | {s:.3f} | {w:.3f} | {share[fmt]:.1%} |")
    out += ["", "Where a one-step run of the plant FMU alone spends its time (`--child phases`: the same command "
            "in a fresh process, the clock read between its phases; medians of "
            f"{repeats}; the interpreter's own start, about `python -c pass`, comes before):", "",
            "| phase | ms |", "|---|---|"]
    out += [f"| {name} | {s * 1e3:.1f} |" for name, s in m["one_step"].items()]
    one = wall[ONE_STEP_FMU]
    out += ["", "| target | measured | verdict |", "|---|---|---|",
            f"| {STOP:g} s `{SYSTEM}`, 1 ms, all outputs to CSV, process start included, >= {REAL_TIME_FACTOR:g}x "
            f"real time | {ours:.3f} s, {STOP / ours:.0f}x (Jacobi {jac:.3f} s, {STOP / jac:.0f}x) "
            f"| {verdict(STOP / ours >= REAL_TIME_FACTOR)} |",
            f"| >= {OVER_LIBCOSIM:g}x faster than libcosim (numWorkerThreads=0), same SSP, 1 ms | Gauss-Seidel "
            f"{lc / ours:.2f}x, Jacobi {lc / jac:.2f}x ({lc:.3f} s / {ours:.3f} s, {jac:.3f} s) "
            f"| {verdict(lc / ours >= OVER_LIBCOSIM)} |",
            f"| >= {OVER_FMPY:g}x faster than fmpy's simulate_ssp, same SSP, 1 ms | Gauss-Seidel {fm / ours:.2f}x, "
            f"Jacobi {fm / jac:.2f}x ({fm:.3f} s) | {verdict(fm / ours >= OVER_FMPY)} |",
            f"| writing results <= {WRITE_SHARE:.0%} of a run with every step recorded | CSV {share['CSV']:.1%}, "
            f"Parquet {share['Parquet']:.1%} (row by row through csv.writer: {share[ROW_BY_ROW]:.1%}) "
            f"| {verdict(share['CSV'] <= WRITE_SHARE)} |",
            f"| a one-step `dmservo simulate` process <= {ONE_STEP:g} s (`dmservo simulate "
            f"build/fmus/DualMotorPlant.fmu --stop-time 0.01 --step-size 0.01`, warm caches) | {one:.3f} s; "
            f"the SSP {wall[ONE_STEP_SSP]:.3f} s; on an empty cache {wall[ONE_STEP_FMU_EMPTY]:.3f} s and "
            f"{wall[ONE_STEP_SSP_EMPTY]:.3f} s; python {wall['python -c pass']:.3f} s, import numpy "
            f"{wall[IMPORT_NUMPY]:.3f} s | {verdict(one <= ONE_STEP)} |"]
    return out


def verdict(ok: bool) -> str:
    return "**met**" if ok else "**not met**"


def write(lines: list[str], doc: Path = DOC) -> None:
    from orchestrator.fileio import write_atomic

    text = doc.read_text(encoding="utf-8")
    block = "\n".join([BEGIN, ""] + lines + ["", END])
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        text = head + block + rest.split(END, 1)[1]
    else:
        text = text.rstrip("\n") + "\n\n## `dmservo simulate` from the shell\n\n" + block + "\n"
    write_atomic(doc, text)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--build-dir", type=Path, help="built FMUs and SSPs (default: build into a temporary folder)")
    ap.add_argument("--write", action="store_true", help=f"write the tables into {DOC.relative_to(REPO)}")
    ap.add_argument("--child", nargs=2, metavar=("KIND", "SSP"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(*args.child)
        return
    with tempfile.TemporaryDirectory(prefix="dmservo_bench_build_") as tmp:
        build_dir = args.build_dir or build(Path(tmp))
        head = [f"Machine: {machine()}; load average {load_average()} at the start.  ",
                f"Date: {time.strftime('%Y-%m-%d %H:%M')}; command: `python benchmarks/bench_simulate.py"
                f"{' --repeats %d' % args.repeats if args.repeats != 5 else ''}"
                f"{' --build-dir ' + str(args.build_dir) if args.build_dir else ''}` (FMUs built from the same "
                "sources).", ""]
        m = measure(build_dir, args.repeats)
    lines = head + tables(m, args.repeats) + ["", f"Load average at the end: {load_average()}."]
    print("\n".join(lines))
    if args.write:
        write(lines)
        print(f"written into {DOC}", file=sys.stderr)


if __name__ == "__main__":
    main()
