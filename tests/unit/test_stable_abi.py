"""Everything the FMUs load into a host's Python uses only CPython's stable ABI of 3.9 (abi3).

abi3audit (from the package registry, run on the local files, offline) reads each shared object's
imported symbols and fails any ``Py*``/``_Py*`` symbol that is not in the stable ABI, or that entered
it after the baseline 3.9, by the list abi3info ships (CPython's ``Misc/stable_abi.toml``). Audited:
the native wrapper ``fmi2_python.so``, the loader ``<model>.so`` (it uses no Python symbol at all:
it looks libpython up at run time) and every compiled model ``_<name>_aot.abi3.so`` of each FMU, and
the checkout's compiled models. That the audit can fail is shown on an object compiled here against
the full C API.
"""
from __future__ import annotations

import json
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from dmservo.build.aot import MODULES

BASELINE = "3.9"
ROOT = Path(__file__).resolve().parents[2]


def audit(paths: list[Path], tmp_path: Path) -> dict[str, dict]:
    """{file name: abi3audit's result} for each shared object (``non_abi3_symbols``, ``future_abi3_objects``)."""
    report = tmp_path / "abi3audit.json"
    r = subprocess.run([sys.executable, "-m", "abi3audit", "--strict", "--assume-minimum-abi3", BASELINE, "--report",
                        "--output", str(report), *map(str, paths)], capture_output=True, text=True, timeout=300)
    assert report.is_file(), f"abi3audit (pip install -e '.[test]') wrote no report (exit {r.returncode}): {r.stderr}"
    specs = json.loads(report.read_text())["specs"]
    return {Path(spec).name: entry["object"]["result"] for spec, entry in specs.items()}


def violations(result: dict) -> list[str]:
    return sorted(result["non_abi3_symbols"]) + [f"{name} (stable ABI from {added})"
                                                  for name, added in sorted(result["future_abi3_objects"].items())]


def test_the_checkouts_compiled_models_are_stable_abi_3_9(tmp_path):
    objects = [ROOT / m.folder / m.file_name for m in MODULES]
    missing = [str(p) for p in objects if not p.is_file()]
    if missing:
        pytest.skip(f"not compiled in this checkout (pip install -e .): {', '.join(missing)}")
    results = audit(objects, tmp_path)
    assert {name: violations(r) for name, r in results.items() if violations(r)} == {}


_FULL_API = """
#include <Python.h>
/* the full C API: PyUnicode_AsUTF8 is in no stable ABI, PyObject_VectorcallMethod only from 3.12 */
const char *name_of(PyObject *s, PyObject *o, PyObject *m) {
    PyObject *args[1] = {o};
    PyObject_VectorcallMethod(m, args, 1, NULL);
    return PyUnicode_AsUTF8(s);
}
"""


def test_the_audit_fails_an_object_built_against_the_full_c_api(tmp_path):
    source = tmp_path / "full_api.c"
    source.write_text(_FULL_API)
    so = tmp_path / "full_api.so"
    subprocess.run(["gcc", "-shared", "-fPIC", "-I", sysconfig.get_paths()["include"], str(source), "-o", str(so)],
                   check=True, capture_output=True, timeout=120)
    result = audit([so], tmp_path)["full_api.so"]
    assert "PyUnicode_AsUTF8" in result["non_abi3_symbols"], result
    assert result["future_abi3_objects"] == {"PyObject_VectorcallMethod": "3.12"}, result
    assert violations(result) == ["PyUnicode_AsUTF8", "PyObject_VectorcallMethod (stable ABI from 3.12)"]
