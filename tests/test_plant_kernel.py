"""The plant kernel: compiled ahead of time (Cython), compiled by numba and plain Python give the
same results; the loader takes the ahead-of-time kernel only when it is valid and says why it fell
back; numba's cache location is stable; the plant works without numba.  No wall-clock assertions."""
from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from dmservo_plant import kernel_loader
from dmservo_plant.integrator import PlantIntegrator
from dmservo_plant.model import PlantParameters, preloaded_state
from test_plant_model import accuracy_scenario

# Tolerances, named once
# compiled (Cython or numba) vs Python kernel: the same arithmetic in the same order, IEEE doubles,
# libm's functions, no fused multiply-add (-ffp-contract=off), so bits apart at most (measured: 0)
SAME_KERNEL = 1e-12

COMPILED = kernel_loader.backend()
PYTHON = kernel_loader.backend(python=True)
needs_numba = pytest.mark.skipif(not COMPILED.compiled, reason="numba is not installed (or DMSERVO_NO_NUMBA is set)")
PLANT_DIR = Path(__file__).resolve().parent.parent / "fmus" / "plant"


@pytest.fixture(scope="module")
def aot(tmp_path_factory):
    """The ahead-of-time kernel, compiled by dmservo build's own function (cached per input)."""
    from dmservo.kernel_aot import compile_kernel

    return kernel_loader.load_aot(compile_kernel(tmp_path_factory.mktemp("aot")))


def _run(be, p, T=1.0, H=0.01, **kw):
    times, u, T_d = accuracy_scenario(T=T, H=H)
    integ = PlantIntegrator(p, preloaded_state(0.0, p), 0.0, backend=be, **kw)
    X = [integ.x]
    for k in range(len(u)):
        integ.advance((k + 1) * H, u[k], T_d[k])
        X.append(integ.x)
    return np.array(X), integ


def test_the_python_kernel_runs_on_lists():
    assert not PYTHON.compiled and PYTHON.name == "python"
    integ = PlantIntegrator(PlantParameters(), preloaded_state(0.0, PlantParameters()), 0.0, backend=PYTHON)
    assert type(integ._x) is list and type(integ._P) is list


@needs_numba
@pytest.mark.parametrize("variant", ["exact", "smooth backlash", "smooth friction"])
def test_compiled_and_python_kernels_agree(variant):
    changes = {"exact": {}, "smooth backlash": {"backlash_model": 1}, "smooth friction": {"friction_model": 1}}[variant]
    p = dataclasses.replace(PlantParameters(), **changes)
    X_nb, a = _run(COMPILED, p, T=1.5, rtol=1e-8, atol=1e-10)
    X_py, b = _run(PYTHON, p, T=1.5, rtol=1e-8, atol=1e-10)
    assert np.abs(X_nb - X_py).max() <= SAME_KERNEL * max(1.0, np.abs(X_py).max())
    assert (a.n_steps, a.n_rejected, a.n_events, a.modes) == (b.n_steps, b.n_rejected, b.n_events, b.modes)
    if variant == "exact":
        assert a.n_events > 0  # the run crossed contact and stick events


@pytest.mark.parametrize("variant", ["exact", "smooth backlash", "smooth friction"])
def test_aot_and_python_kernels_agree(aot, variant):
    changes = {"exact": {}, "smooth backlash": {"backlash_model": 1}, "smooth friction": {"friction_model": 1}}[variant]
    p = dataclasses.replace(PlantParameters(), **changes)
    X_aot, a = _run(aot, p, T=1.5, rtol=1e-8, atol=1e-10)
    X_py, b = _run(PYTHON, p, T=1.5, rtol=1e-8, atol=1e-10)
    assert np.abs(X_aot - X_py).max() <= SAME_KERNEL * max(1.0, np.abs(X_py).max())
    assert (a.n_steps, a.n_rejected, a.n_events, a.modes) == (b.n_steps, b.n_rejected, b.n_events, b.modes)
    if variant == "exact":
        assert a.n_events > 0


@needs_numba
def test_aot_and_numba_kernels_agree(aot):
    X_aot, a = _run(aot, PlantParameters(), T=2.0, rtol=1e-8, atol=1e-10)
    X_nb, b = _run(COMPILED, PlantParameters(), T=2.0, rtol=1e-8, atol=1e-10)
    assert np.abs(X_aot - X_nb).max() <= SAME_KERNEL * max(1.0, np.abs(X_nb).max())
    assert (a.n_steps, a.n_rejected, a.n_events) == (b.n_steps, b.n_rejected, b.n_events)


def test_the_aot_kernel_is_compiled_code_without_numba(aot):
    assert aot.kind == "aot" and aot.compiled and aot.name.startswith("aot (Cython 3")
    assert type(aot.kernel.advance).__name__ == "cython_function_or_method"
    assert aot.kernel.SOURCE_SHA256 == __import__("hashlib").sha256(kernel_loader.SOURCE.read_bytes()).hexdigest()
    # a wrong container is refused by the typed signature, not read out of bounds
    with pytest.raises((TypeError, ValueError)):
        aot.kernel.stiffness(0.0, [1.0, 2.0])


def test_the_aot_kernel_propagates_a_zero_division(aot):
    # Python's division, on purpose (dmservo/kernel_aot.py): an exception, as the Python kernel raises
    P = PlantParameters().packed(aot)
    P[kernel_loader.backend(python=True).kernel.PARAM_NAMES.index("J_1")] = 0.0
    x, d, modes = aot.vector(preloaded_state(0.0, PlantParameters())), aot.zeros(8), aot.ivector([1, -1, 1, 1])
    with pytest.raises(ZeroDivisionError):
        aot.kernel.rhs(0.0, x, 0, d, 0, 1.0, 0.0, P, modes)


def test_the_aot_kernel_refuses_another_source(aot, tmp_path, monkeypatch):
    changed = tmp_path / "kernel.py"
    changed.write_bytes(kernel_loader.SOURCE.read_bytes() + b"\n# changed\n")
    monkeypatch.setattr(kernel_loader, "SOURCE", changed)
    with pytest.raises(kernel_loader.KernelUnavailable, match="was built from another kernel.py"):
        kernel_loader.load_aot(aot.origin, name=f"test_refuses.{kernel_loader.AOT_MODULE}")


def test_a_bad_kernel_choice_is_one_clear_error(monkeypatch):
    monkeypatch.setenv("DMSERVO_KERNEL", "fortran")
    with pytest.raises(kernel_loader.KernelUnavailable, match="DMSERVO_KERNEL='fortran' is not a plant kernel: "
                                                               "expected one of aot, numba, python"):
        kernel_loader.forced_kind()


# the AOT kernel is compiled as dmservo build compiles it: that case is in the integration tier
@pytest.mark.parametrize("backend_kind", [pytest.param("aot", marks=pytest.mark.integration), "numba"])
def test_compiled_and_python_elements_agree_on_random_states(request, backend_kind):
    if backend_kind == "numba" and not COMPILED.compiled:
        pytest.skip("numba is not installed (or DMSERVO_NO_NUMBA is set)")
    aot = request.getfixturevalue("aot") if backend_kind == "aot" else None
    rng = np.random.default_rng(2)
    cases = [(float(rng.uniform(0, 10)), rng.normal(size=8) * [1, 5, 1, 5, 1, 5, 20, 20],
              rng.integers(-1, 2, size=4), float(rng.normal() * 100)) for _ in range(50)]
    out = []
    for be in (aot if backend_kind == "aot" else COMPILED, PYTHON):
        K, P = be.kernel, PlantParameters().packed(be)
        rows = []
        for t, x, modes, u in cases:
            x, modes, d, g = be.vector(x), be.ivector(modes), be.zeros(8), be.zeros(4)
            K.rhs(t, x, 0, d, 0, u, 3.0, P, modes)
            K.event_values(t, x, 0, P, modes, g, 0)
            rows.append(list(d) + list(g) + list(K.contact_torques(t, x, 0, P, modes)))
        out.append(np.array(rows, dtype=float))
    a, b = out
    assert np.all(np.abs(a - b) <= SAME_KERNEL * np.maximum(1.0, np.abs(b)))


def test_stable_copy_is_keyed_by_content_and_has_a_fixed_stamp(tmp_path, monkeypatch):
    monkeypatch.setenv("DMSERVO_CACHE_DIR", str(tmp_path))
    source = kernel_loader.SOURCE.read_bytes()
    path = kernel_loader.stable_copy(source)
    assert path is not None and path.is_relative_to(tmp_path)
    assert path.read_bytes() == source
    stamp = path.stat().st_mtime
    assert kernel_loader.stable_copy(source) == path and path.stat().st_mtime == stamp  # reused as is
    path.write_bytes(b"tampered = True\n")
    assert kernel_loader.stable_copy(source) == path and path.read_bytes() == source  # replaced
    other = kernel_loader.stable_copy(source + b"\n# changed\n")
    assert other != path and other.parent.name != path.parent.name  # another kernel, another folder


def test_stable_copy_falls_back_when_a_cache_root_is_not_writable(tmp_path, monkeypatch):
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    monkeypatch.setenv("DMSERVO_CACHE_DIR", str(blocked))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    path = kernel_loader.stable_copy(b"x = 1\n")
    assert path is not None and path.is_relative_to(tmp_path / "xdg")


def _subprocess(code: str, env: dict[str, str], cwd: Path) -> dict:
    """Run ``code`` in a fresh interpreter; it prints one JSON line, returned parsed."""
    full_env = {k: v for k, v in os.environ.items() if k not in ("DMSERVO_NO_NUMBA",)}
    full_env.update(env)
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=full_env, cwd=cwd,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout.strip().splitlines()[-1])
    result["stderr"] = done.stderr
    return result


_PLANT_RUN = """
    import json, math, sys
    {prelude}
    from dmservo_plant.integrator import PlantIntegrator
    from dmservo_plant.model import PlantParameters, preloaded_state
    p = PlantParameters()
    integ = PlantIntegrator(p, preloaded_state(0.0, p), 0.0)
    for k in range(100):
        integ.advance((k + 1) * 0.01, 250.0 * math.sin(2 * math.pi * k * 0.01), 0.0)
    K = integ.backend.kernel
    hits = getattr(K.advance, "stats", None)
    print(json.dumps({{"backend": integ.backend.name, "origin": str(integ.backend.origin), "x": integ.x,
                      "numba_imported": "numba" in sys.modules and sys.modules["numba"] is not None,
                      "cache_hits": sum(hits.cache_hits.values()) if hits else None,
                      "package": sys.modules["dmservo_plant"].__file__}}))
"""


@pytest.mark.parametrize("how", ["DMSERVO_NO_NUMBA=1", "numba not importable"])
def test_the_plant_runs_without_numba(how, tmp_path):
    env = {"DMSERVO_NO_NUMBA": "1"} if how.startswith("DMSERVO") else {}
    prelude = "sys.modules['numba'] = None  # import numba raises ImportError" if how.startswith("numba") else ""
    r = _subprocess(_PLANT_RUN.format(prelude=prelude), env, tmp_path)
    assert r["backend"] == "python" and not r["numba_imported"]
    assert r["stderr"] == ""  # nothing scary: no warning, no traceback
    X, _ = _run(PYTHON, PlantParameters(), T=1.0)  # the integrator's defaults, as the subprocess
    assert np.abs(np.array(r["x"]) - X[-1]).max() <= SAME_KERNEL * max(1.0, np.abs(X[-1]).max())


@needs_numba
@pytest.mark.slow
def test_a_fresh_copy_of_the_package_hits_the_compiled_cache(tmp_path):
    # As an FMU extracted into a new temporary folder: the same package in two new places.
    import shutil

    results = []
    for name in ("first", "second"):
        where = tmp_path / name
        shutil.copytree(PLANT_DIR, where / "dmservo_plant", ignore=shutil.ignore_patterns("__pycache__"))
        prelude = f"sys.path.insert(0, {str(where)!r})"
        results.append(_subprocess(_PLANT_RUN.format(prelude=prelude), {}, where))
    first, second = results
    for r, name in zip(results, ("first", "second")):
        assert r["package"].startswith(str(tmp_path / name)), r["package"]  # the copy, not the repo
        assert r["backend"].startswith("numba") and r["stderr"] == ""
    assert first["origin"] == second["origin"]  # one stable location for both copies
    assert second["cache_hits"] >= 1  # loaded, not compiled (the first may have compiled)
    assert first["x"] == second["x"]


def test_a_copy_of_the_package_with_the_aot_module_beside_it_uses_it(aot, tmp_path):
    # as a regular package (not an FMU's private one): found beside kernel.py, checked, numba not imported
    import shutil

    from dmservo.kernel_aot import RECORD, record_text

    where = tmp_path / "copy"
    shutil.copytree(PLANT_DIR, where / "dmservo_plant", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copyfile(aot.origin, where / "dmservo_plant" / aot.origin.name)
    (where / "dmservo_plant" / RECORD).write_text(record_text(aot.origin))  # as dmservo build ships it
    r = _subprocess(_PLANT_RUN.format(prelude=f"sys.path.insert(0, {str(where)!r})"), {}, where)
    assert r["package"].startswith(str(where)) and r["backend"].startswith("aot (Cython")
    assert r["origin"] == str(where / "dmservo_plant" / aot.origin.name)
    assert not r["numba_imported"] and r["stderr"] == ""
    X, _ = _run(PYTHON, PlantParameters(), T=1.0)  # the integrator's defaults, as the subprocess
    assert np.abs(np.array(r["x"]) - X[-1]).max() <= SAME_KERNEL * max(1.0, np.abs(X[-1]).max())


_FMU_RUN = """
    import json, math, sys
    sys.path.insert(0, {tests!r})
    {prelude}
    from fmu_harness import LoggedSlave, unpack
    from pathlib import Path
    where = unpack(Path({fmu!r}), Path({where!r}))
    plant = Path(where) / "resources" / "dmservo_plant"
    {tamper}
    s = LoggedSlave(where, "fresh").start(logging=True)
    for k in range(100):
        s.set("u", 250.0 * math.sin(2 * math.pi * k * 0.01))
        s.doStep(k * 0.01, 0.01)
    out = s.get("theta_1", "omega_1", "theta_2", "omega_2", "theta_m", "omega_m", "i_1", "i_2")
    s.terminate()
    s.freeInstance()
    # the FMU's modules are in its private package _dmservo_fmu_<digest> (kernel copies excepted)
    private = {{k.partition(".")[2]: getattr(m, "__file__", "") for k, m in sys.modules.items()
               if k.startswith("_dmservo_fmu_") and k.partition(".")[2].startswith("dmservo_plant")}}
    kernels = {{k: getattr(m, "__file__", "") for k, m in sys.modules.items() if k.startswith("dmservo_plant_kernel_")}}
    host = [k for k in sys.modules if (k.startswith("dmservo_plant") or k == "_kernel_aot") and k not in kernels]
    print(json.dumps({{"x": out, "messages": s.messages, "modules": {{**private, **kernels}}, "host": host,
                      "numba_imported": "numba" in sys.modules and sys.modules["numba"] is not None}}))
"""

_NO_NUMBA = "sys.modules['numba'] = None  # import numba raises ImportError"
_OTHER_PYTHON = """for f in plant.glob("_kernel_aot.*.so"):
        f.rename(f.with_name("_kernel_aot.cpython-39-x86_64-linux-gnu.so"))"""
_OTHER_SOURCE = """(plant / "kernel.py").write_bytes((plant / "kernel.py").read_bytes() + b"# changed after the build\\n")"""
# a library cut short: mapped as it was, its pages past the end of the file killed the host (SIGBUS)
_TRUNCATED = """for f in plant.glob("_kernel_aot.*.so"):
        f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])"""
_NO_AOT = """for f in plant.glob("_kernel_aot.*.so"):
        f.unlink()"""
_NO_RECORD = """(plant / "_kernel_aot.sha256").unlink()"""
#: how -> (environment, prelude, tamper with the extracted FMU, kernel expected, warning expected or None)
FMU_CASES = {
    "default": ({}, "", "", "aot", None),
    "DMSERVO_NO_NUMBA=1": ({"DMSERVO_NO_NUMBA": "1"}, "", "", "aot", None),
    "numba not importable": ({}, _NO_NUMBA, "", "aot", None),
    "DMSERVO_KERNEL=numba": ({"DMSERVO_KERNEL": "numba"}, "", "", "numba", None),
    "DMSERVO_KERNEL=python": ({"DMSERVO_KERNEL": "python"}, "", "", "python",
                              "the plant kernel runs as plain Python, about 35 times slower than compiled "
                              "(DMSERVO_KERNEL=python); for the compiled kernel: "),
    "aot for another Python": ({}, "", _OTHER_PYTHON, "numba",
                               "the kernel compiled ahead of time (_kernel_aot.cpython-39-x86_64-linux-gnu.so) is "
                               "for another Python than this cpython 3."),
    "aot for another Python, no numba": ({}, _NO_NUMBA, _OTHER_PYTHON, "python",
                                         "the plant kernel runs as plain Python, about 35 times slower than compiled "
                                         "(the kernel compiled ahead of time (_kernel_aot.cpython-39-x86_64-linux-gnu.so)"
                                         " is for another Python"),
    "aot from another kernel.py, DMSERVO_NO_NUMBA=1": ({"DMSERVO_NO_NUMBA": "1"}, "", _OTHER_SOURCE, "python",
                                                       "the plant kernel runs as plain Python, about 35 times slower "
                                                       "than compiled (the kernel compiled ahead of time "
                                                       "(_kernel_aot.cpython-"),
    "aot truncated": ({}, "", _TRUNCATED, "numba", "the kernel compiled ahead of time (_kernel_aot.cpython-"),
    "aot missing from the FMU": ({}, "", _NO_AOT, "numba", "the FMU has no kernel compiled ahead of time "
                                                          "(_kernel_aot*.so beside kernel.py is missing)"),
    "aot without its record": ({}, "", _NO_RECORD, "numba", "the kernel compiled ahead of time (_kernel_aot.cpython-"),
}
#: what the warning says besides, for the cases that have more to say
FMU_WARNING_DETAIL = {"aot truncated": "is not the library the build recorded in _kernel_aot.sha256",
                      "aot without its record": "has no readable record of its SHA-256 (_kernel_aot.sha256)"}


@pytest.mark.integration
@pytest.mark.parametrize("how", list(FMU_CASES))
def test_a_fresh_fmu_instance_takes_the_right_kernel(built_fmus, tmp_path, how):
    env, prelude, tamper, kind, warning = FMU_CASES[how]
    if kind == "numba" and not COMPILED.compiled:
        pytest.skip("numba is not installed (or DMSERVO_NO_NUMBA is set)")
    code = _FMU_RUN.format(tests=str(Path(__file__).parent), prelude=prelude, tamper=tamper,
                           fmu=str(built_fmus["DualMotorPlant"]), where=str(tmp_path / "fmu"))
    r = _subprocess(code, env, tmp_path)
    # the FMU's own copy of the plant package ran, not the repository's, and nothing of it was
    # imported under the names of the repository's package (nor under the extension's own name)
    assert r["modules"]["dmservo_plant.model"].startswith(str(tmp_path / "fmu")), r["modules"]
    assert r["host"] == []
    kernel_modules = [k for k in r["modules"] if "kernel" in k and k != "dmservo_plant.kernel_loader"]
    if kind == "aot":  # loaded from the FMU's resources, under the private package
        assert kernel_modules == ["dmservo_plant._kernel_aot"], kernel_modules
        assert r["modules"]["dmservo_plant._kernel_aot"].startswith(str(tmp_path / "fmu" / "resources"))
        assert not r["numba_imported"]
    elif kind == "numba":
        assert r["numba_imported"] and [k for k in kernel_modules if k.startswith("dmservo_plant_kernel_")]
    else:
        assert kernel_modules == ["dmservo_plant._kernel_python"], kernel_modules
    assert r["stderr"] == ""  # nothing printed
    if warning is None:
        assert r["messages"] == []  # nothing logged
    else:  # one warning at instantiation: what it fell back to, why, what to do
        (status, category, message), = r["messages"]
        assert status == 1 and category == "logStatusWarning", r["messages"]  # fmi2Warning
        assert message.startswith("DualMotorPlant: " + warning), message
        if kind == "python":
            assert message.endswith("-m pip install numba"), message
        else:
            assert "rebuild the FMU" in message and "(dmservo build)" in message, message
            assert FMU_WARNING_DETAIL.get(how, "") in message, message
            assert message.endswith("the plant kernel is compiled by numba instead (its first use on this machine "
                                    "compiles it for seconds, then it is cached)"), message
    # the same numbers as the plant's integrator here, with the FMU's tolerances
    X, _ = _run(PYTHON, PlantParameters(), T=1.0, rtol=1e-8, atol=1e-10, h_max=0.01)
    assert np.abs(np.array(r["x"]) - X[-1]).max() <= SAME_KERNEL * max(1.0, np.abs(X[-1]).max())


_FORCED_RUN = """
    import json, sys
    sys.path.insert(0, {tests!r})
    from fmu_harness import LoggedSlave, unpack
    from pathlib import Path
    where = unpack(Path({fmu!r}), Path({where!r}))
    plant = Path(where) / "resources" / "dmservo_plant"
    {tamper}
    s = LoggedSlave(where, "forced")
    try:
        s.start(logging=True)
        started = True
    except Exception:
        started = False
    print(json.dumps({{"started": started, "messages": s.messages}}))
"""


@pytest.mark.integration
def test_a_forced_kernel_that_cannot_load_fails_instantiation_with_the_reason(built_fmus, tmp_path):
    code = _FORCED_RUN.format(tests=str(Path(__file__).parent), tamper=_OTHER_PYTHON,
                              fmu=str(built_fmus["DualMotorPlant"]), where=str(tmp_path / "fmu"))
    r = _subprocess(code, {"DMSERVO_KERNEL": "aot"}, tmp_path)
    assert not r["started"]  # no silent substitute for an explicit request
    text = "\n".join(m for _, _, m in r["messages"])
    assert "is for another Python than this cpython 3." in text, r["messages"]


# ---------------------------------------------------------------------------------------------
# kernel.rhs inlines the contact and friction elements for speed: it must stay equal to them
# ---------------------------------------------------------------------------------------------
def _rhs_from_elements(K, t, x, u, T_d, P, p, modes):
    """dx/dt assembled from the kernel's element functions, the equations of model.make_rhs."""
    k, c = K.stiffness(t, P), K.damping(t, P)
    U = K.drive_voltages(u, P)
    exact_friction = p.friction_model == 0
    thm, wm = x[4], x[5]
    out, taus = [0.0] * 8, []
    J, b = (p.J_1, p.J_2), (p.b_1, p.b_2)
    for j in range(2):
        th, w, i = x[2 * j], x[2 * j + 1], x[6 + j]
        tau = K.contact_torque(th - thm, w - wm, k, c, P, modes[j])
        taus.append(tau)
        if not (exact_friction and modes[2 + j] == 0):  # a stuck motor holds omega = 0
            out[2 * j] = w
            out[2 * j + 1] = (p.k_d * i - tau - K.friction_torque(w, P, modes[2 + j]) - b[j] * w) / J[j]
        out[6 + j] = (U[j] - p.R * i - p.C_e * w) / p.L
    out[4] = wm
    out[5] = (taus[0] + taus[1] - p.b_m * wm - T_d) / p.J_m
    return out


@pytest.mark.parametrize("backend", ["compiled", "python"])
@pytest.mark.parametrize("backlash_model, friction_model", [(0, 0), (1, 0), (0, 1), (1, 1)])
@pytest.mark.parametrize("c_w", ["= k_w", "!= k_w"])  # rhs shares sin(k_w t) with c(t) only when they are equal
def test_the_inlined_rhs_equals_the_element_functions(backend, backlash_model, friction_model, c_w):
    be = COMPILED if backend == "compiled" else PYTHON
    p = dataclasses.replace(PlantParameters(), backlash_model=backlash_model, friction_model=friction_model,
                            c_w=PlantParameters().k_w if c_w == "= k_w" else 2.3)
    K, P = be.kernel, p.packed(be)
    rng = np.random.default_rng(12)
    # deflections inside the gap and beyond each flank, relative speeds of both signs and exactly 0
    states = [rng.normal(size=8) * [0.8, 3, 0.8, 3, 0.3, 3, 10, 10] for _ in range(6)]
    states.append(np.array([0.7, 0.0, -0.7, 0.0, 0.0, 0.0, 2.5, -2.5]))
    compared = 0
    for t in (0.0, 0.37, 1.5, 4.2):  # k(t), c(t) at several phases
        for x in states:
            for u, T_d in ((0.0, 0.0), (37.0, 5.0), (-500.0, -8.0)):  # -500 V: beyond U_max
                for modes in ((m1, m2, s1, s2) for m1 in (-1, 0, 1) for m2 in (-1, 0, 1)
                              for s1 in (-1, 0, 1) for s2 in (-1, 0, 1)):
                    xs, ms, d = be.vector(x), be.ivector(modes), be.zeros(8)
                    K.rhs(t, xs, 0, d, 0, u, T_d, P, ms)
                    expected = _rhs_from_elements(K, t, [float(v) for v in x], u, T_d, P, p, modes)
                    assert np.allclose(list(d), expected, rtol=SAME_KERNEL, atol=SAME_KERNEL), (t, list(x), u, modes)
                    compared += 1
    assert compared == 4 * 7 * 3 * 81
