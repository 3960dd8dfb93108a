"""Run FMUs' cross-check cases in fmpy, in whichever Python runs this file; print one JSON line.

    python crosscheck_in_python.py CROSS_CHECK_FOLDER MODEL...

For each MODEL: ``<folder>/<MODEL>/<MODEL>.fmu`` simulated as a cross-check importer does (inputs
from ``_in.csv``, settings from ``_ref.opt``: ``tests/interop/test_compliance.py``'s replay), then compared
with ``_ref.csv``. Reports per model the largest |difference| of each output, the seconds of
``simulate_fmu``, every message the FMU logged, and the compiled model libraries mapped into this
process afterwards (the private copies ``fmus.common.compiled`` loads: proof that the
compiled models ran, not their sources). Standard library, numpy and fmpy only: it runs in a
venv that holds nothing else (``tests/interop/test_python_versions.py``). Python 3.9 syntax.
"""
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
from fmpy import simulate_fmu
from fmpy.util import read_csv, read_ref_opt_file


def mapped_models():
    with open("/proc/self/maps") as f:
        names = {line.split("/")[-1].split()[0] for line in f if "_aot.abi3.so" in line}
    return sorted({name.rpartition(".")[0].rpartition(".")[0].rpartition(".")[2] for name in names})


def run(folder, model):
    case = folder / model
    opts = read_ref_opt_file(str(case / f"{model}_ref.opt"))
    ref = read_csv(str(case / f"{model}_ref.csv"))
    in_csv = case / f"{model}_in.csv"
    inputs = read_csv(str(in_csv)) if in_csv.exists() else None
    messages = []

    def logger(env, instance, status, category, message):
        messages.append([int(status), (category or b"").decode(errors="replace"),
                         (message or b"").decode(errors="replace")])

    start = time.perf_counter()
    result = simulate_fmu(str(case / f"{model}.fmu"), start_time=opts["StartTime"], stop_time=opts["StopTime"],
                          output_interval=opts["StepSize"], relative_tolerance=opts["RelTol"], input=inputs,
                          output=list(ref.dtype.names[1:]), logger=logger)
    seconds = time.perf_counter() - start
    if len(result) != len(ref):
        raise SystemExit(f"{model}: {len(result)} rows, the reference has {len(ref)}")
    diff = {name: float(np.max(np.abs(result[name].astype(float) - ref[name].astype(float))))
            for name in ref.dtype.names}
    return {"max_abs_diff": diff, "seconds": seconds, "messages": messages}


def main(argv):
    folder = Path(argv[1])
    out = {"python": platform.python_version(), "executable": sys.executable, "models": {}}
    for model in argv[2:]:
        out["models"][model] = run(folder, model)
    out["compiled_models_mapped"] = mapped_models()
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv)
