"""Each FMU instance reads only files of its own resources folder, with the bytes digested when it
was loaded.

The instances of one FMU content share its loaded code (``fmus/common/native/slave_loader.py``),
whose module files are in the first instance's folder; the host deletes that folder when the
first instance is freed, and anyone may create a folder of the same (listable) name again in the
shared temporary folder. Neither the loader of the compiled models (``fmus/common/compiled.py``: it
reads a model's source and its compiled module once, when the FMU's class is imported) nor a later
lazy import (the loader's finder: only bytes with the digested SHA-256 run) takes anything from
such a folder.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from test_fmu_isolation import X, messages, opened, probe_fmu, variant  # noqa: F401  (fixtures)

pytestmark = pytest.mark.integration

#: both runs run the same compiled kernel
SAME_KERNEL = 0.0

_TWO_RUNS = """
import json, os, sys
from pathlib import Path
from orchestrator import simulate_fmu

plant, marker = sys.argv[1], Path(sys.argv[2])
first = simulate_fmu(plant, stop_time=0.05, step_size=0.01)
loader = next(m for n, m in sys.modules.items() if n.startswith("_dmservo_fmu_") and n.endswith(".compiled"))
folder = Path(loader.__file__).parents[2] / "fmus" / "plant"  # the first run's extraction, removed
assert not folder.exists(), folder
folder.mkdir(parents=True)  # the same name again, with someone else's kernel
(folder / "kernel.py").write_text(f"open({str(marker)!r}, 'w').close()\\n")
(folder / "_kernel_aot.abi3.so").write_text("planted")
second = simulate_fmu(plant, stop_time=0.05, step_size=0.01)
print(json.dumps({"first": first.data["theta_m"].tolist(), "second": second.data["theta_m"].tolist()}))
"""


def test_a_later_instance_does_not_read_the_kernel_from_the_first_ones_folder(built_fmus, tmp_path):
    marker = tmp_path / "planted-kernel-ran"
    scratch = tmp_path / "tmp"  # the extractions and the planted folder stay in this test's folder
    scratch.mkdir()
    r = subprocess.run([sys.executable, "-c", _TWO_RUNS, str(built_fmus["DualMotorPlant"]), str(marker)],
                       capture_output=True, text=True, timeout=600, cwd=tmp_path,
                       env={**os.environ, "TMPDIR": str(scratch)})
    assert not marker.exists(), "the kernel planted in the first instance's folder ran"
    assert r.returncode == 0, r.stderr
    runs = json.loads(r.stdout.splitlines()[-1])
    first, second = np.array(runs["first"]), np.array(runs["second"])
    assert np.abs(first - second).max() <= SAME_KERNEL * max(1.0, np.abs(first).max())


def test_a_lazy_import_is_not_served_from_a_re_created_folder(probe_fmu, opened, tmp_path):
    fmu = variant(probe_fmu, tmp_path / "lazy.fmu", scale=3.0, late=-6.0)  # code of its own
    first = opened(fmu, "recreated_first")
    second = opened(fmu, "recreated_second")
    first_folder = first.folder
    opened.free(first)  # its folder is removed
    marker = tmp_path / "planted-module-ran"
    planted = first_folder / "resources" / "helper_pkg"
    planted.mkdir(parents=True)
    (planted / "__init__.py").write_text("")  # the same bytes as the FMU's: may be served
    (planted / "late.py").write_text(f"open({str(marker)!r}, 'w').close()\nLATE = 99.0\n")
    shutil.rmtree(second.folder / "resources")  # the live instance's own files go too (a host that cleans up early)
    second.setReal([X], [-1.0])
    with pytest.raises(FMICallException):  # the lazy import has nothing it may run
        second.doStep(0.0, 0.1)
    assert not marker.exists(), "the module planted in the first instance's folder ran"
    text = messages("recreated_second")[-1]
    assert "helper_pkg/late.py" in text and "differs from the file digested when the FMU was loaded" in text, text
