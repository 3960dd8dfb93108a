"""The same sources build the same FMU bytes wherever the checkout is: two copies of the sources in
folders of different names and depths, each with a cache of its own (so that each compiles its
models itself), build byte-identical FMUs (the wrapper embeds no source path: Python's headers
expand __FILE__, which ``-ffile-prefix-map`` makes relative; the compiled models are compiled in a
temporary folder under fixed names)."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
#: import name -> folder of the checkout (pyproject.toml's package-dir)
PACKAGES = {"dmservo": "dmservo", "fmus.common": "fmus/common", "fmus.plant": "fmus/plant",
            "fmus.controller": "fmus/controller", "fmus.scenario": "fmus/scenario",
            "orchestrator": "orchestrator", "ssp": "ssp"}
BUILD = """
import sys
from pathlib import Path
from dmservo.build.fmu import NativeBinaries, build_fmu
from dmservo.build.targets import TARGETS
out = Path(sys.argv[1])
target = next(t for t in TARGETS if t.model_identifier == "ServoScenario")
print(build_fmu(target, out / "fmus", NativeBinaries.compile(out), work_dir=out))
"""


def _checkout(root: Path) -> Path:
    for name, folder in PACKAGES.items():
        shutil.copytree(ROOT / folder, root / name,
                        ignore=shutil.ignore_patterns("__pycache__", "*.so", "_*_aot.sha256"))
    return root


@pytest.mark.integration
def test_two_checkouts_in_different_folders_build_byte_identical_fmus(tmp_path):
    fmus = []
    for where in (tmp_path / "a", tmp_path / "another" / "much" / "longer" / "checkout"):
        src = _checkout(where / "src")
        cache = where / "cache"
        cache.mkdir(mode=0o700, parents=True)
        env = {**os.environ, "PYTHONPATH": str(src), "DMSERVO_CACHE_DIR": str(cache)}
        done = subprocess.run([sys.executable, "-c", BUILD, str(where / "build")], env=env, cwd=where,
                              capture_output=True, text=True, timeout=900)
        assert done.returncode == 0, done.stderr
        fmu = Path(done.stdout.strip().splitlines()[-1])
        assert fmu.is_relative_to(where)
        fmus.append(fmu)
    a, b = (zipfile.ZipFile(f) for f in fmus)
    assert a.namelist() == b.namelist()
    assert "resources/fmus/scenario/_signals_aot.abi3.so" in a.namelist()
    different = [n for n in a.namelist() if a.read(n) != b.read(n)]
    assert different == []
    assert fmus[0].read_bytes() == fmus[1].read_bytes()
    wrapper = a.read("binaries/linux64/fmi2_python.so")
    assert str(tmp_path).encode() not in wrapper and str(ROOT).encode() not in wrapper
