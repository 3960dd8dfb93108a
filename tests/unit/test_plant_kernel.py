"""The plant kernel compiled ahead of time (Cython) and its source give the same results; a model
module is loaded compiled only when it is valid, and an FMU says why it fell back.  No wall-clock
assertions."""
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
from test_plant_model import accuracy_scenario

from fmus.common import compiled
from fmus.plant import kernel as SOURCE_KERNEL
from fmus.plant.integrator import PlantIntegrator, default_kernel
from fmus.plant.model import PlantParameters, preloaded_state

# compiled vs source: the same arithmetic in the same order, IEEE doubles, libm's functions, no
# fused multiply-add (-ffp-contract=off), so bits apart at most (measured: 0)
SAME_KERNEL = 1e-12

COMPILED = compiled.load("fmus.plant.kernel")
PLANT_DIR = Path(__file__).resolve().parents[2] / "fmus" / "plant"


def _run(kernel, p, T=1.0, H=0.01, **kw):
    times, u, T_d = accuracy_scenario(T=T, H=H)
    integ = PlantIntegrator(p, preloaded_state(0.0, p), 0.0, kernel=kernel, **kw)
    X = [integ.x]
    for k in range(len(u)):
        integ.advance((k + 1) * H, u[k], T_d[k])
        X.append(integ.x)
    return np.array(X), integ


def test_the_checkout_runs_the_compiled_kernel():
    # pip install -e . compiled it beside kernel.py (tests/conftest.py compiles it again after a change)
    assert COMPILED.compiled and COMPILED.problem is None, COMPILED.problem
    assert default_kernel() is COMPILED.module
    K = COMPILED.module
    assert K.COMPILED and K.BACKEND.startswith("aot (Cython 3") and "stable ABI" in K.BACKEND
    assert K.SOURCE_SHA256 == __import__("hashlib").sha256((PLANT_DIR / "kernel.py").read_bytes()).hexdigest()
    assert COMPILED.origin.name == "_kernel_aot.abi3.so"


def test_the_source_kernel_runs_on_lists():
    assert not SOURCE_KERNEL.COMPILED and SOURCE_KERNEL.BACKEND == "python"
    plant = SOURCE_KERNEL.Plant()
    assert type(plant.x) is list and type(plant.P) is list


@pytest.mark.parametrize("variant", ["exact", "smooth backlash", "smooth friction"])
def test_compiled_and_source_kernels_agree(variant):
    changes = {"exact": {}, "smooth backlash": {"backlash_model": 1}, "smooth friction": {"friction_model": 1}}[variant]
    p = dataclasses.replace(PlantParameters(), **changes)
    X_c, a = _run(COMPILED.module, p, T=1.5, rtol=1e-8, atol=1e-10)
    X_py, b = _run(SOURCE_KERNEL, p, T=1.5, rtol=1e-8, atol=1e-10)
    assert np.abs(X_c - X_py).max() <= SAME_KERNEL * max(1.0, np.abs(X_py).max())
    assert (a.n_steps, a.n_rejected, a.n_events, a.modes) == (b.n_steps, b.n_rejected, b.n_events, b.modes)
    if variant == "exact":
        assert a.n_events > 0  # the run crossed contact and stick events


def test_compiled_and_source_elements_agree_on_random_states():
    rng = np.random.default_rng(2)
    cases = [(float(rng.uniform(0, 10)), rng.normal(size=8) * [1, 5, 1, 5, 1, 5, 20, 20],
              rng.integers(-1, 2, size=4), float(rng.normal() * 100)) for _ in range(50)]
    out = []
    for K in (COMPILED.module, SOURCE_KERNEL):
        rows = []
        for t, x, modes, u in cases:
            plant = K.Plant()
            plant.set_parameters(PlantParameters().packed())
            plant.set_scalar(0, t)
            for i, v in enumerate(x):
                plant.set_state(i, float(v))
            for j, m in enumerate(modes):
                plant.set_mode(j, int(m))
            rows.append(plant.derivatives(u, 3.0) + plant.event_indicators() + list(plant.torques()))
        out.append(np.array(rows, dtype=float))
    a, b = out
    assert np.all(np.abs(a - b) <= SAME_KERNEL * np.maximum(1.0, np.abs(b)))


def test_the_accessors_check_their_index():
    for K in (COMPILED.module, SOURCE_KERNEL):
        plant = K.Plant()
        for call in (lambda: plant.state(8), lambda: plant.set_state(-1, 0.0), lambda: plant.mode(4),
                     lambda: plant.counter(3), lambda: plant.switch(4), lambda: plant.parameter(27)):
            with pytest.raises(IndexError):
                call()
        with pytest.raises(ValueError, match="expected 27 parameters, got 2"):
            plant.set_parameters([1.0, 2.0])


def test_a_zero_divisor_gives_a_non_finite_state_not_an_exception_in_the_compiled_kernel():
    # C division (dmservo/build/aot.py): the step's finite check makes it the step's error
    p = PlantParameters()
    integ = PlantIntegrator(p, preloaded_state(0.0, p), 0.0, kernel=COMPILED.module)
    P = p.packed()
    P[SOURCE_KERNEL.PARAM_NAMES.index("J_m")] = 0.0
    integ.plant.set_parameters(P)
    assert integ.plant.advance_to(0.01, 1.0, 0.0) == SOURCE_KERNEL.ERR_NOT_FINITE


# ---------------------------------------------------------------------------------------------
# kernel.rhs inlines the contact and friction elements for speed: it must stay equal to them (the
# source's functions; the compiled rhs equals the source's, above)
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


@pytest.mark.parametrize("backlash_model, friction_model", [(0, 0), (1, 0), (0, 1), (1, 1)])
@pytest.mark.parametrize("c_w", ["= k_w", "!= k_w"])  # rhs shares sin(k_w t) with c(t) only when they are equal
def test_the_inlined_rhs_equals_the_element_functions(backlash_model, friction_model, c_w):
    K = SOURCE_KERNEL
    p = dataclasses.replace(PlantParameters(), backlash_model=backlash_model, friction_model=friction_model,
                            c_w=PlantParameters().k_w if c_w == "= k_w" else 2.3)
    P = p.packed()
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
                    xs, d = [float(v) for v in x], [0.0] * 8
                    K.rhs(t, xs, 0, d, 0, u, T_d, P, list(modes))
                    expected = _rhs_from_elements(K, t, xs, u, T_d, P, p, modes)
                    assert np.allclose(d, expected, rtol=SAME_KERNEL, atol=SAME_KERNEL), (t, list(x), u, modes)
                    compared += 1
    assert compared == 4 * 7 * 3 * 81


# ---------------------------------------------------------------------------------------------
# which module runs: in a copy of the package, and in a fresh FMU instance
# ---------------------------------------------------------------------------------------------
def _subprocess(code: str, env: dict[str, str], cwd: Path) -> dict:
    """Run ``code`` in a fresh interpreter; it prints one JSON line, returned parsed."""
    full_env = {k: v for k, v in os.environ.items() if k != "DMSERVO_PURE_PYTHON"}
    full_env.update(env)
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=full_env, cwd=cwd,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout.strip().splitlines()[-1])
    result["stderr"] = done.stderr
    return result


_COPY_RUN = """
    import json, math, sys
    sys.path.insert(0, {where!r})
    from fmus.common import compiled
    t = compiled.load("fmus.plant.kernel")
    print(json.dumps({{"compiled": t.compiled, "origin": str(t.origin), "problem": t.problem,
                      "package": sys.modules["fmus.plant"].__file__}}))
"""


@pytest.mark.parametrize("how", ["as built", "another source", "truncated", "no record", "missing"])
def test_a_copy_of_the_package_takes_its_compiled_module_only_when_it_is_valid(tmp_path, how):
    import shutil

    where = tmp_path / "copy"
    for package, folder in (("fmus.plant", PLANT_DIR), ("fmus.common", PLANT_DIR.parent / "common")):
        shutil.copytree(folder, where / package.replace(".", "/"), ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copyfile(PLANT_DIR.parent / "__init__.py", where / "fmus" / "__init__.py")
    plant = where / "fmus" / "plant"
    library = plant / "_kernel_aot.abi3.so"
    if how == "another source":
        (plant / "kernel.py").write_bytes((plant / "kernel.py").read_bytes() + b"\n# changed\n")
    elif how == "truncated":  # mapped as it was, its pages past the end of the file killed the host (SIGBUS)
        library.write_bytes(library.read_bytes()[: library.stat().st_size // 2])
    elif how == "no record":
        (plant / "_kernel_aot.sha256").unlink()
    elif how == "missing":
        library.unlink()
    r = _subprocess(_COPY_RUN.format(where=str(where)), {}, where)
    assert r["package"].startswith(str(where))
    expected = {"as built": None, "another source": "was built from another source",
                "truncated": "is not the library the build recorded in _kernel_aot.sha256",
                "no record": "has no readable record of its SHA-256 (_kernel_aot.sha256)",
                "missing": "_kernel_aot.abi3.so is missing beside kernel.py: compile it (pip install -e ."}[how]
    if expected is None:
        assert r["compiled"] and r["origin"] == str(library) and r["problem"] is None
        assert r["stderr"] == ""
    else:
        assert not r["compiled"] and r["origin"] == str(plant / "kernel.py")
        assert expected in r["problem"], r["problem"]
        # in-process, said once at warning level: what runs, how much slower, why
        assert r["stderr"] == (f"fmus.plant.kernel runs as its Python source, about 35 times slower than compiled: "
                               f"{r['problem']}\n"), r["stderr"]


