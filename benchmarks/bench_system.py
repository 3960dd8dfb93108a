"""The whole ``sine_facac`` system (10 s simulated), side by side in one process.

Candidates, each on the same SSP archive from ``dmservo build`` (three pythonfmu FMUs with the
project's native FMI wrapper), each timed as one whole call (unpack, instantiate, initialize,
step, record every output connector at every step, free):

* this master (``orchestrator.simulate``): Gauss-Seidel (the default) and Jacobi, at the
  SSP's base step of 1 ms and at 10 ms (= the controller's sample period Ts), its steps taken by
  its compiled loop; at 1 ms also by its Python loop (``loop="python"``), what the compiled one
  is measured against;
* fmpy's ``fmpy.ssp.simulation.simulate_ssp`` (Jacobi), given the SSD's parameter set (it ignores
  the SSD's bindings) and the step;
* libcosim (libcosimpy ``CosimExecution.from_ssp_file``, Jacobi) on a copy of the SSP whose
  ``osp:FixedStepAlgorithm`` has ``numWorkerThreads="0"`` (no thread pool) and the step as
  ``baseStepSize``, with a time-series observer on the same outputs (all but the Booleans);
* the same plant and controller code in-process, without FMI (``dmservo.studies.closed_loop.run``, the
  Gauss-Seidel loop of the master's default): the FMI overhead.

Wall and CPU time are medians of ``--repeats`` runs, interleaved (candidate after candidate), after
one warm-up run each.  Each result is checked: the tracking error max |theta_m - theta_ref| after
1 s, and the largest difference in theta_m to this master's run with the same algorithm and step
(fmpy's rows are stamped one step early: row i is compared with row i + 1).  Then this master with
``timing=True``: where the time of the steps goes, per component and FMI call.

Run:  python benchmarks/bench_system.py [--repeats 5] [--build-dir DIR] [--libcosim-thread-pool]
(normally through ``python benchmarks/run.py``).
"""
from __future__ import annotations

import argparse
import re
import shutil
import statistics
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
# the tests' harness: the SSD's parameter set as fmpy's simulate_ssp wants it
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from benchlib import Sample, build, fmt, interleaved, load_average, machine  # noqa: E402
from fmu_harness import fmpy_parameter_set  # noqa: E402

SYSTEM = "sine_facac"
STOP = 10.0
T_FROM = 1.0  # the tracking error is taken after the first second (RLS start-up)
PYTHON_LOOP = "this master, its Python loop"


# -- the candidates -----------------------------------------------------------------------------
_ALGORITHM = re.compile(r"<osp:FixedStepAlgorithm\b[^>]*?/>")


def osp_copy(ssp: Path, dest: Path, *, base_step: float, workers: str | None = "0") -> Path:
    """A copy of the SSP archive whose ``osp:FixedStepAlgorithm`` says ``baseStepSize=base_step``
    and ``numWorkerThreads=workers`` (None: no such attribute, libcosim's default thread pool)."""
    with zipfile.ZipFile(ssp) as src, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as out:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "SystemStructure.ssd":
                text = data.decode("utf-8")
                extra = f' numWorkerThreads="{workers}"' if workers is not None else ""
                text, n = _ALGORITHM.subn(f'<osp:FixedStepAlgorithm baseStepSize="{base_step!r}"{extra}/>', text)
                if n != 1:
                    raise RuntimeError(f"{ssp}: expected one osp:FixedStepAlgorithm annotation, found {n}")
                data = text.encode("utf-8")
            out.writestr(info, data)
    return dest


@dataclass
class Run:
    """What one candidate produced: times (s) and theta_m, theta_ref at them."""

    time: np.ndarray
    theta_m: np.ndarray
    theta_ref: np.ndarray
    steps: float = float("nan")  # this master only: the seconds of its steps phase

    def tracking_error(self) -> float:
        e = np.abs(self.theta_m - self.theta_ref)
        return float(e[self.time > T_FROM].max())


def run_master(ssp: Path, algorithm: str, step: float, timing: bool = False, loop: str | None = None):
    from orchestrator import simulate

    r = simulate(ssp, algorithm=algorithm, step_size=step, stop_time=STOP, timing=timing, loop=loop)
    d = r.data
    return Run(d["time"], d["plant.theta_m"], d["scenario.theta_ref"], r.timing.steps), r


def run_fmpy(ssp: Path, step: float, pset) -> Run:
    from fmpy.ssp.simulation import simulate_ssp

    d = simulate_ssp(str(ssp), stop_time=STOP, step_size=step, parameter_set=pset)
    # rows hold post-step values stamped with the step's start: re-stamp them with its end
    return Run(d["time"] + step, d["plant.theta_m"], d["scenario.theta_ref"])


def run_libcosim(ssp_copy: Path, step: float, names: list[str]) -> Run:
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver

    n = int(round(STOP / step))
    execution = CosimExecution.from_ssp_file(str(ssp_copy))
    observer = CosimObserver.create_time_series(buffer_size=n + 10)
    execution.add_observer(observer)
    # libcosim keeps time series of Reals and Integers, not of Booleans (the controller's
    # `saturated`): it records every other output, one column fewer than the other masters
    kinds = {CosimVariableType.REAL.value: observer.time_series_real_samples,
             CosimVariableType.INTEGER.value: observer.time_series_integer_samples}
    refs, booleans = {}, 0
    for info in execution.slave_infos():
        for v in execution.slave_variables(info.index):
            name = f"{info.name.decode()}.{v.name.decode()}"
            if name in names and v.type in kinds:
                observer.start_time_series(info.index, v.reference, CosimVariableType(v.type))
                refs[name] = (info.index, v.reference, kinds[v.type])
            elif name in names and v.type == CosimVariableType.BOOLEAN.value:
                booleans += 1
    if len(refs) + booleans != len(names):
        raise RuntimeError(f"libcosim: found {len(refs) + booleans} of the {len(names)} outputs")
    if not execution.simulate_until(int(round(STOP * 1e9))):
        raise RuntimeError("libcosim: simulate_until failed")
    series = {}
    for name, (index, vr, samples) in refs.items():
        times, _, values = samples(index, vr, from_step=1, sample_count=n)
        series[name] = np.array(values)
    del execution, observer
    return Run(np.array(times) / 1e9, series["plant.theta_m"], series["scenario.theta_ref"])


def run_in_process(step: float) -> Run:
    from dmservo.studies import closed_loop

    d = closed_loop.run(SYSTEM, stop_time=STOP, base_step=step)
    return Run(d["time"], d["theta_m"], d["theta_ref"])


def output_names(ssp: Path) -> list[str]:
    from orchestrator import open_system

    with open_system(ssp) as system:
        return [f"{c.name}.{k.name}" for c in system.structure.components for k in c.connectors.values()
                if k.kind == "output"]


def difference(a: Run, b: Run) -> float:
    """max |theta_m(a) - theta_m(b)| at the instants both have (matched on time to 1 ns)."""
    ka = np.round(a.time * 1e9).astype(np.int64)
    kb = np.round(b.time * 1e9).astype(np.int64)
    common, ia, ib = np.intersect1d(ka, kb, return_indices=True)
    if len(common) == 0:
        return float("nan")
    return float(np.abs(a.theta_m[ia] - b.theta_m[ib]).max())


# -- the measurement ----------------------------------------------------------------------------
@dataclass
class Row:
    name: str
    algorithm: str
    step: float
    sample: Sample
    reference: str | None  # the candidate its theta_m is compared with


def measure(build_dir: Path, repeats: int, thread_pool: bool = False, steps=(0.001, 0.01)) -> dict:
    """Every candidate, interleaved; returns the rows and the timing breakdowns."""
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

    log_output_level(CosimLogLevel.ERROR)
    ssp = build_dir / "ssp" / f"{SYSTEM}.ssp"
    names = output_names(ssp)
    pset = fmpy_parameter_set(ssp)
    tmp = Path(tempfile.mkdtemp(prefix="dmservo_bench_ssp_"))
    rows: list[Row] = []
    candidates = {}

    def add(name, algorithm, step, fn, reference=None):
        rows.append(Row(name, algorithm, step, Sample(), reference))
        candidates[name] = fn

    for step in steps:
        ms = f"{step * 1e3:g} ms"
        gs, jac = f"this master, Gauss-Seidel, h = {ms}", f"this master, Jacobi, h = {ms}"
        add(gs, "Gauss-Seidel", step, lambda s=step: run_master(ssp, "gauss-seidel", s)[0],
            None if step == steps[0] else f"this master, Gauss-Seidel, h = {steps[0] * 1e3:g} ms")
        add(jac, "Jacobi", step, lambda s=step: run_master(ssp, "jacobi", s)[0])
        if step == steps[0]:
            add(f"{PYTHON_LOOP}, Gauss-Seidel, h = {ms}", "Gauss-Seidel", step,
                lambda s=step: run_master(ssp, "gauss-seidel", s, loop="python")[0], gs)
        add(f"fmpy simulate_ssp, h = {ms}", "Jacobi", step, lambda s=step: run_fmpy(ssp, s, pset), jac)
        copy = osp_copy(ssp, tmp / f"libcosim_{step:g}.ssp", base_step=step)
        add(f"libcosim, numWorkerThreads=0, h = {ms}", "Jacobi", step,
            lambda c=copy, s=step: run_libcosim(c, s, names), jac)
        if thread_pool and step == steps[0]:
            pool = osp_copy(ssp, tmp / f"libcosim_pool_{step:g}.ssp", base_step=step, workers=None)
            add(f"libcosim, default thread pool, h = {ms}", "Jacobi", step,
                lambda c=pool, s=step: run_libcosim(c, s, names), jac)
        add(f"in-process, no FMI (closed_loop.run), h = {ms}", "Gauss-Seidel", step,
            lambda s=step: run_in_process(s), gs)
    try:
        samples = interleaved(candidates, repeats)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    for row in rows:
        row.sample = samples[row.name]

    # where the time of this master's steps goes (timing=True, its own interleaved medians)
    breakdown = {}
    for step in steps:
        for algorithm in ("gauss-seidel", "jacobi"):
            results = [run_master(ssp, algorithm, step, timing=True)[1] for _ in range(repeats)]
            breakdown[(algorithm, step)] = results
    return {"rows": rows, "breakdown": breakdown, "ssp": ssp, "outputs": names}


def untimed(rows: list[Row], algorithm: str, step: float) -> Row:
    """This master's untimed row of table 2 for ``algorithm`` and ``step``."""
    label = "Gauss-Seidel" if algorithm == "gauss-seidel" else "Jacobi"
    return next(r for r in rows if r.name == f"this master, {label}, h = {step * 1e3:g} ms")


def tables(m: dict, repeats: int) -> list[str]:
    rows: list[Row] = m["rows"]
    by_name = {r.name: r for r in rows}
    base = rows[0]
    out = [f"10 s of `{SYSTEM}` (Ts = 10 ms), whole call (unpack, instantiate, initialize, steps, record every "
           f"output, free), median of {repeats} interleaved runs after a warm-up; x real time = 10 s / wall.",
           "",
           "| run | algorithm | wall s | CPU s | fastest run s | x real time | wall / base steps, us "
           "| wall / this master GS 1 ms | tracking error after 1 s (rad) | max abs theta_m difference (rad) "
           "| compared with |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        s = r.sample
        n = int(round(STOP / r.step))
        ref = by_name.get(r.reference) if r.reference else None
        diff = difference(s.result, ref.sample.result) if ref else float("nan")
        out.append(f"| {r.name} | {r.algorithm} | {s.median:.3f} | {s.cpu_median:.3f} | {min(s.wall):.3f} "
                   f"| {STOP / s.median:.0f} "
                   f"| {s.median / n * 1e6:.1f} | {s.median / base.sample.median:.2f} "
                   f"| {s.result.tracking_error():.4f} | {fmt(diff) if ref else ''} | {r.reference or ''} |")
    out += ["", "Where the wall time of this master's runs goes (`simulate(..., timing=True)`, which reads the "
            f"clock around every doStep, set and get call of the steps; medians of {repeats}). Set-up is "
            "instantiation to the first row (the SSP's unpacking and checks come before it), finish is "
            "termination and freeing. Per-call columns are us per base step. The clock's own cost (measured "
            "when the run starts, times the number of timed calls) is taken out of the steps: *rest* is the "
            "master's loop and the recording, *outside doStep* = 1 - doStep / steps, everything but the "
            "components' fmi2DoStep calls.",
            "",
            "| algorithm, h | set-up ms | steps ms | finish ms | us per step | doStep us: scenario / controller "
            "/ plant | set inputs us | get outputs us | rest (master loop, recording) us | outside doStep |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for (algorithm, step), results in m["breakdown"].items():
        n = results[0].grid.n_steps
        med = lambda f: statistics.median(f(r) for r in results)  # noqa: E731
        setup, steps_t, finish = (med(lambda r: r.timing.setup), med(lambda r: r.timing.steps_untimed()),
                                  med(lambda r: r.timing.finish))
        names = list(results[0].timing.calls.do_step)
        do = {c: med(lambda r, c=c: r.timing.calls.do_step[c]) for c in names}
        sets = sum(med(lambda r, c=c: r.timing.calls.set_inputs[c]) for c in names)
        gets = sum(med(lambda r, c=c: r.timing.calls.get_outputs[c]) for c in names)
        rest = med(lambda r: r.timing.steps_untimed() - sum(r.timing.calls.do_step.values())
                   - sum(r.timing.calls.set_inputs.values()) - sum(r.timing.calls.get_outputs.values()))
        outside = med(lambda r: r.timing.outside_do_step())
        out.append(f"| {algorithm}, {step * 1e3:g} ms | {setup * 1e3:.1f} | {steps_t * 1e3:.1f} | {finish * 1e3:.1f} "
                   f"| {steps_t / n * 1e6:.1f} | {' / '.join(f'{do[c] / n * 1e6:.2f}' for c in names)} "
                   f"| {sets / n * 1e6:.2f} | {gets / n * 1e6:.2f} | {rest / n * 1e6:.2f} | {outside * 100:.0f} % |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--build-dir", type=Path, help="built FMUs and SSPs (default: build into a temporary folder)")
    ap.add_argument("--libcosim-thread-pool", action="store_true", help="also libcosim with its default thread pool")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="dmservo_bench_build_") as tmp:
        build_dir = args.build_dir or build(Path(tmp))
        print(f"machine: {machine()}; load average {load_average()}")
        m = measure(build_dir, args.repeats, args.libcosim_thread_pool)
    print("\n".join(tables(m, args.repeats)))
    print(f"load average after: {load_average()}")


if __name__ == "__main__":
    main()
