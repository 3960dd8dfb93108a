"""Throughput of ``dmservo sweep``: runs per second with 1 and 2 Dask workers, and what Dask adds
per run next to a bare in-process co-simulation.

    python benchmarks/bench_sweep.py [--samples 40] [--system sine_facac] [--stop-time 10] [--repeats 3]

Each study varies plant.w and plant.J_m (every run succeeds); the workers are warmed up first
(imports, the compiled models, the SSP unpacked into the per-process cache), and the cluster's
start-up is reported apart: the rates are those of a long study.  Measured:

* bare: :func:`dmservo.studies.sweep.run_sample` called in this process on the cached SSP (what one
  task does, without Dask), and ``simulate()`` of the .ssp archive (a naive loop: unpacks the
  archive every time);
* 1 and 2 workers: the wall time of :func:`dmservo.studies.sweep.run_study` (preflight, submission,
  results written to Parquet part files, consolidation; no plot) on a LocalCluster of that many
  worker processes;
* Dask's overhead per run = wall time x workers / runs - mean in-worker time of a run, with the
  full runs and with runs of a single 10 ms controller sample (where the co-simulation is almost
  nothing and what is left is the per-task cost).
"""
from __future__ import annotations

import argparse
import logging
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _study(system: str, samples: int, stop_time: float | None, seed: int):
    from dmservo.studies.sweep.spec import build_spec

    return build_spec(systems=[system], samples=samples, seed=seed, stop_time=stop_time,
                      vary=["plant.w=uniform:30:60", "plant.J_m=normal:0.028:0.002"])


def bare(system_file, spec, n: int) -> dict:
    """Seconds per run in this process: run_sample on the cached SSP, and simulate() of the archive."""
    from dmservo.studies.sweep import register_ssp, run_sample, warm_up
    from dmservo.studies.sweep.spec import design
    from orchestrator import simulate

    register_ssp(system_file.digest, system_file.data)
    warm_up([system_file.digest])
    rows = design(spec)[:n]
    times = []
    for i, params in enumerate(rows):
        t0 = time.perf_counter()
        r = run_sample({"system": system_file.name, "digest": system_file.digest, "sample_id": i, "parameters": params,
                        "stop_time": spec.stop_time, "step_size": None, "algorithm": "gauss-seidel",
                        "divergence_bound": 10.0})
        times.append(time.perf_counter() - t0)
        assert r["status"] == "ok", r
    archive = []
    for params in rows[: max(3, n // 4)]:
        t0 = time.perf_counter()
        simulate(system_file.path, parameters=params, stop_time=spec.stop_time)
        archive.append(time.perf_counter() - t0)
    return {"run_sample": statistics.median(times), "simulate_archive": statistics.median(archive)}


def _cpu_seconds() -> tuple[float, float]:
    """(busy CPU seconds of the whole machine, CPU seconds of this process and its children)."""
    import psutil  # a dependency of distributed

    t = psutil.cpu_times()
    busy = sum(t) - t.idle - getattr(t, "iowait", 0.0)
    procs = [psutil.Process()]
    procs += procs[0].children(recursive=True)
    own = 0.0
    for p in procs:
        try:
            c = p.cpu_times()
            own += c.user + c.system
        except psutil.Error:
            pass
    return busy, own


class Cluster:
    """A warmed-up LocalCluster of ``workers`` processes and a client."""

    def __init__(self, system_file, workers: int):
        from dask.distributed import Client, LocalCluster

        from dmservo.studies.sweep import ShipSsps, warm_up

        self.workers = workers
        t0 = time.perf_counter()
        self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                                    silence_logs=50)
        self.client = Client(self.cluster)
        self.startup = time.perf_counter() - t0
        self.client.register_plugin(ShipSsps({system_file.digest: system_file.data}), name="bench-warm-up")
        t0 = time.perf_counter()
        self.client.run(warm_up, [system_file.digest])
        self.warm_up = time.perf_counter() - t0

    def study(self, spec, build_dir: Path) -> tuple[float, float, float]:
        """(wall s of run_study, mean in-worker s per run, cores used by other processes meanwhile)."""
        from dmservo.studies.sweep import run_study

        with tempfile.TemporaryDirectory() as tmp:
            busy0, own0 = _cpu_seconds()
            t0 = time.perf_counter()
            outcome = run_study(spec, Path(tmp) / "bench.parquet", client=self.client, build_dir=build_dir,
                                progress=False, plot=False, log=lambda m: None)
            wall = time.perf_counter() - t0
            busy1, own1 = _cpu_seconds()
        rows = outcome.table.to_pylist()
        assert outcome.ran == len(rows) == spec.n_ids and all(r["status"] == "ok" for r in rows)
        others = max(0.0, (busy1 - busy0) - (own1 - own0)) / wall
        return wall, statistics.fmean(r["elapsed_s"] for r in rows), others

    def close(self):
        self.client.close()
        self.cluster.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=40)
    ap.add_argument("--system", default="sine_facac")
    ap.add_argument("--stop-time", type=float, default=None, help="s (default: the SSP's, 10 s)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--build-dir", default=str(REPO / "build"))
    args = ap.parse_args(argv)

    import os

    import dask
    import numpy

    from dmservo.studies.sweep import resolve_systems

    (system_file,) = resolve_systems([args.system], args.build_dir)
    spec = _study(args.system, args.samples, args.stop_time, seed=1)
    tiny = _study(args.system, args.samples, 0.01, seed=1)
    print(f"machine: {platform.machine()}, {len(os.sched_getaffinity(0))} CPUs, Python "
          f"{platform.python_version()}, dask {dask.__version__}, numpy {numpy.__version__}")
    print(f"date: {time.strftime('%Y-%m-%d')}; command: python benchmarks/bench_sweep.py "
          + " ".join(sys.argv[1:]))
    stop = "SSP default (10 s)" if args.stop_time is None else f"{args.stop_time:g} s"
    print(f"study: {args.system}, {args.samples} samples of plant.w ~ U(30, 60), plant.J_m ~ N(0.028, 0.002), "
          f"stop time {stop}, base step of the SSP (1 ms); {args.repeats} studies per variant, interleaved")
    logging.getLogger("distributed").setLevel(logging.ERROR)  # no INFO lines of closing clusters in the table
    clusters = [Cluster(system_file, w) for w in (1, 2)]
    runs: dict[int, list[tuple[float, float, float]]] = {1: [], 2: []}  # (wall, inside, others' cores)
    bares, tiny_runs = [], []
    try:
        # interleaved, so that a burst of load from another process hits every variant alike
        for _ in range(args.repeats):
            bares.append(bare(system_file, spec, min(args.samples, 8)))
            for c in clusters:
                runs[c.workers].append(c.study(spec, Path(args.build_dir)))
        bt = bare(system_file, tiny, min(args.samples, 12))
        for _ in range(args.repeats):
            tiny_runs.append(clusters[0].study(tiny, Path(args.build_dir)))
    finally:
        for c in clusters:
            c.close()
    n = spec.n_ids
    b_run = min(x["run_sample"] for x in bares)
    b_arch = min(x["simulate_archive"] for x in bares)
    print()
    print(f"best of {args.repeats} (median in brackets); a study's wall time covers preflight, submission, "
          "Parquet part files and consolidation")
    print()
    print("| how | s per run | runs/s |")
    print("|---|---|---|")
    print(f"| bare run_sample in-process (cached SSP) | {b_run:.3f} | {1 / b_run:.2f} |")
    print(f"| bare simulate() of the .ssp archive | {b_arch:.3f} | {1 / b_arch:.2f} |")
    best = {}
    for w, rs in runs.items():
        walls = [r[0] for r in rs]
        best[w] = min(walls)
        print(f"| dmservo sweep, {w} worker{'s' if w > 1 else ''} | {best[w] / n:.3f} ({statistics.median(walls) / n:.3f}) "
              f"| {n / best[w]:.2f} ({n / statistics.median(walls):.2f}) |")
    print()
    print(f"speed-up 1 -> 2 workers: {best[1] / best[2]:.2f}x best against best "
          f"({statistics.median(r[0] for r in runs[1]) / statistics.median(r[0] for r in runs[2]):.2f}x median)")
    print()
    print("| workers | cluster start-up (s) | warm-up (s) | in-worker s per run | Dask overhead per run (ms) "
          "| overhead / bare run | cores busy with other processes, each study |")
    print("|---|---|---|---|---|---|---|")
    for c in clusters:
        rs = runs[c.workers]
        k = min(range(len(rs)), key=lambda i: rs[i][0])
        wall, inside, _ = rs[k]
        overhead = wall * c.workers / n - inside
        print(f"| {c.workers} | {c.startup:.2f} | {c.warm_up:.2f} | {inside:.3f} | {1000 * overhead:.1f} | "
              f"{100 * overhead / b_run:.1f} % | {', '.join(f'{r[2]:.2f}' for r in rs)} |")
    tw, ti, _ = min(tiny_runs)
    print()
    print(f"runs of one 10 ms sample (stop time 0.01 s), 1 worker, best of {args.repeats}: bare run_sample "
          f"{1000 * bt['run_sample']:.1f} ms, in-worker {1000 * ti:.1f} ms, through Dask {1000 * tw / n:.1f} ms per run "
          f"-> Dask overhead {1000 * (tw / n - ti):.1f} ms per run")
    print("cores busy with other processes: machine CPU time minus this benchmark's (process and children), "
          "per second of the study; above ~0.1 another job shared the 2 cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
