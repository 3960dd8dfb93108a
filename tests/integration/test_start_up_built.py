"""What a run's start does not repeat: parsed model descriptions and fmpy's findings are kept in the
trusted cache (``modeldescription.stored``) and only what was stored by this code is used; the
FMUs' log messages are formatted by the compiled loop's C logger; a one-step run imports nothing
it does not need (fmpy, lxml for an FMU alone, scipy, matplotlib, Dask, pyarrow, numba).

On the built FMUs; the tests that build nothing are in ``tests/unit/test_start_up.py``.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

_IMPORTS = """
import json, sys
from dmservo import cli
try:
    cli.main(sys.argv[1:])
except SystemExit:
    pass
print(json.dumps(sorted(m for m in ("fmpy", "lxml", "scipy", "matplotlib", "dask", "pyarrow", "numba", "pandas")
                        if m in sys.modules)))
"""


@pytest.mark.parametrize("what", ["fmu", "ssp"])
def test_a_one_step_run_imports_only_what_it_needs(built_fmus, tmp_path, what):
    build = next(iter(built_fmus.values())).parent.parent
    source = build / "fmus" / "DualMotorPlant.fmu" if what == "fmu" else build / "ssp" / "sine_facac.ssp"
    args = ["simulate", str(source), "--stop-time", "0.01", "--step-size", "0.01", "-q",
            "--output-file", str(tmp_path / "one.csv")]
    env = {k: v for k, v in os.environ.items() if k != "DMSERVO_CACHE_DIR"}
    env["DMSERVO_CACHE_DIR"] = str(tmp_path / "cache")
    imported = []
    for _ in range(2):  # the first fills the cache
        r = subprocess.run([sys.executable, "-c", _IMPORTS, *args], capture_output=True, text=True, timeout=600,
                           env=env, cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        imported.append(json.loads(r.stdout.splitlines()[-1]))
    assert imported[1] == ([] if what == "fmu" else ["lxml"])  # the SSD is parsed and checked by lxml
