"""First load: the cost of instantiating the plant FMU against the scenario FMU, in a fresh process.

The target: a tool instantiating the plant not wait for a compiler: in a fresh process with
an empty cache, instantiating the plant FMU through fmpy should cost at most twice as much as
instantiating the scenario FMU (which has no kernel). Each run is a new Python process with its
own empty ``DMSERVO_CACHE_DIR``; it imports fmpy, extracts the FMU, then times
``FMU2Slave.instantiate()`` (the wrapper starts the slave: imports the FMU's modules, loads its
compiled models) and, apart, everything up to the end of the first 10 ms step (setup,
initialization, one ``doStep``: what a tool waits for before its first result). The plant is timed
as built (its models compiled ahead of time by ``dmservo build``), and with its models as their
Python sources (``DMSERVO_PURE_PYTHON=1``). Medians of ``--repeats`` runs, interleaved.

Run:  python benchmarks/bench_first_load.py [--repeats 3] [--build-dir build]
(the FMUs are built into a temporary folder from the current sources unless --build-dir has them)
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import load_average, machine  # noqa: E402

CHILD = r"""
import json, sys, time
from pathlib import Path
import fmpy
from fmpy.fmi2 import FMU2Slave
fmu = Path(sys.argv[1])
where = fmpy.extract(str(fmu), unzipdir=sys.argv[2])
md = fmpy.read_model_description(str(fmu))
slave = FMU2Slave(guid=md.guid, unzipDirectory=where, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="first")
t0 = time.perf_counter()
slave.instantiate()
t1 = time.perf_counter()
slave.setupExperiment(startTime=0.0)
slave.enterInitializationMode()
slave.exitInitializationMode()
slave.doStep(0.0, 0.01)
t2 = time.perf_counter()
compiled = sorted(k.rpartition(".")[2] for k in sys.modules if k.startswith("_dmservo_fmu_") and k.endswith("_aot"))
slave.terminate()
slave.freeInstance()
print(json.dumps({"seconds": t1 - t0, "first_step": t2 - t0, "kernel": ", ".join(compiled) or "sources"}))
"""


def one_run(fmu: Path, cache: Path, env_extra: dict[str, str]) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "DMSERVO_PURE_PYTHON"}
    env.update(DMSERVO_CACHE_DIR=str(cache), **env_extra)
    with tempfile.TemporaryDirectory(prefix="dmservo_first_load_") as unzip:
        r = subprocess.run([sys.executable, "-c", CHILD, str(fmu), unzip], capture_output=True, text=True,
                           env=env, timeout=600)
    if r.returncode != 0:
        raise RuntimeError(f"the child failed on {fmu.name}:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--build-dir", type=Path, default=None)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="dmservo_bench_build_") as tmp:
        build = args.build_dir
        if build is None or not (build / "fmus" / "DualMotorPlant.fmu").is_file():
            from dmservo.build import build_all

            build = Path(tmp)
            build_all(build, only=["DualMotorPlant", "ServoScenario"])
        plant, scenario = build / "fmus" / "DualMotorPlant.fmu", build / "fmus" / "ServoScenario.fmu"
        cases = {
            "scenario FMU, empty cache": (scenario, {}, False),
            "plant FMU as built, empty cache": (plant, {}, False),
            "plant FMU, DMSERVO_PURE_PYTHON=1": (plant, {"DMSERVO_PURE_PYTHON": "1"}, False),
        }
        times: dict[str, list[float]] = {name: [] for name in cases}
        first: dict[str, list[float]] = {name: [] for name in cases}
        kernel: dict[str, str] = {}
        print(f"Machine: {machine()}")
        print(f"load average at the start: {load_average()}")
        for _ in range(args.repeats):
            for name, (fmu, env, warm) in cases.items():
                with tempfile.TemporaryDirectory(prefix="dmservo_cache_") as cache:
                    cache = Path(cache)
                    if warm:
                        one_run(fmu, cache, env)  # fills the cache
                    r = one_run(fmu, cache, env)
                times[name].append(r["seconds"])
                first[name].append(r["first_step"])
                kernel[name] = r["kernel"]
        print(f"load average at the end: {load_average()}\n")
        base = statistics.median(times["scenario FMU, empty cache"])
        base_first = statistics.median(first["scenario FMU, empty cache"])
        print("| fresh process, fmpy | compiled modules | instantiate, median s (runs) | x scenario | to the end of "
              "the first step, median s (runs) | x scenario |")
        print("|---|---|---|---|---|---|")
        for name in cases:
            med, med_first = statistics.median(times[name]), statistics.median(first[name])
            print(f"| {name} | {kernel[name]} | {med:.3f} ({', '.join(f'{t:.3f}' for t in times[name])}) | {med / base:.1f} | "
                  f"{med_first:.3f} ({', '.join(f'{t:.3f}' for t in first[name])}) | {med_first / base_first:.1f} |")
        ratio = statistics.median(times["plant FMU as built, empty cache"]) / base
        ratio_first = statistics.median(first["plant FMU as built, empty cache"]) / base_first
        print(f"\nplant / scenario, empty cache: instantiate {ratio:.1f}, to the first step {ratio_first:.1f} "
              "(the target for instantiate: <= 2)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
