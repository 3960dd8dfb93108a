"""A step of each FMU, and the gets and sets of its numbers, do not enter the interpreter: they
complete while another thread holds Python's GIL (``native_fmus/gil_held.c``), and they would wait
for it if they needed it (the same FMU with its models as their sources, ``DMSERVO_PURE_PYTHON=1``,
waits). Each case runs in a fresh process: which modules an FMU runs is decided when it is loaded."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

SOURCE = Path(__file__).resolve().parents[1] / "native_fmus" / "gil_held.c"
#: what each FMU gets: Real inputs with a value per step, Real, Integer and Boolean outputs
CASES = {
    "DualMotorPlant": (("u", "T_d"), ("theta_m", "omega_m", "theta_1", "theta_2", "omega_1", "omega_2", "i_1", "i_2",
                                      "tau_1", "tau_2"), (), ()),
    "AcacController": (("theta_ref", "theta_m"), ("u", "e", "f1_hat", "f2_hat", "g0_hat", "g1_hat", "u_gs", "u_i",
                                                  "u_f"), ("n_samples",), ("saturated",)),
    "ServoScenario": ((), ("theta_ref", "T_d"), (), ()),
}
STEPS = 200
STEP = 0.001
#: ms the holder keeps the GIL at most: the compiled calls are done long before
HOLD_MS = 3000


@pytest.fixture(scope="module")
def helper(tmp_path_factory) -> Path:
    so = tmp_path_factory.mktemp("gil") / "gil_held.so"
    r = subprocess.run(["gcc", "-O2", "-shared", "-fPIC", "-std=c99", "-Wall", "-Wextra", "-Werror", str(SOURCE),
                        "-o", str(so)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return so


RUN = """
    import ctypes, json, math, sys, threading
    sys.path.insert(0, {tests!r})
    from fmu_harness import LoggedSlave, unpack
    from pathlib import Path
    model, helper = {model!r}, ctypes.CDLL({helper!r})
    holder = ctypes.PyDLL({helper!r}).dmservo_hold_gil  # a PyDLL call keeps the GIL
    ins, outs, ints, bools = {case!r}
    s = LoggedSlave(unpack(Path({fmu!r}), Path({where!r})), "held").start(logging=False)
    U = (ctypes.c_uint * 16)
    vr = lambda names: U(*[s.vr[n] for n in names])
    n = {steps}
    u = (ctypes.c_double * max(1, n * len(ins)))(*[math.sin(0.01 * k + j) for k in range(n) for j in range(len(ins))])
    y = (ctypes.c_double * (n * len(outs)))()
    yi = (ctypes.c_int * max(1, n * len(ints)))()
    yb = (ctypes.c_int * max(1, n * len(bools)))()
    fn = lambda name: ctypes.cast(getattr(s.dll, name), ctypes.c_void_p)
    flag = ctypes.c_int(0)

    def hold():  # once the stepping thread is inside its C call (the GIL released), take the GIL and keep it
        if helper.dmservo_wait_flag(ctypes.byref(flag), 5, {hold}):
            holder(ctypes.byref(flag), {hold})

    t = threading.Thread(target=hold)
    step = helper.dmservo_step_while_held
    step.restype = ctypes.c_int
    t.start()
    done = step(ctypes.byref(flag), {hold}, ctypes.c_void_p(s.component), fn("fmi2SetReal"), fn("fmi2DoStep"),
                fn("fmi2GetReal"), fn("fmi2GetInteger"), fn("fmi2GetBoolean"), n, ctypes.c_double({h}),
                vr(ins), ctypes.c_size_t(len(ins)), u, vr(outs), ctypes.c_size_t(len(outs)), y, vr(ints),
                ctypes.c_size_t(len(ints)), yi, vr(bools), ctypes.c_size_t(len(bools)), yb)
    t.join()
    last = list(y[(n - 1) * len(outs):])
    s.terminate()
    print(json.dumps({{"done": done, "last": last, "samples": list(yi)[-1:] if ints else [],
                      "messages": [m for _, _, m in s.messages]}}))
"""


def _run(helper: Path, fmu: Path, model: str, where: Path, **env: str) -> dict:
    code = RUN.format(tests=str(Path(__file__).parents[1]), model=model, helper=str(helper), case=CASES[model],
                      fmu=str(fmu), where=str(where), steps=STEPS, hold=HOLD_MS, h=STEP)
    full = {k: v for k, v in os.environ.items() if k != "DMSERVO_PURE_PYTHON"}
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env={**full, **env}, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("model", list(CASES))
def test_a_step_and_its_gets_and_sets_complete_while_another_thread_holds_the_gil(built_fmus, helper, tmp_path,
                                                                                   model):
    r = _run(helper, built_fmus[model], model, tmp_path / "fmu")
    assert r["done"] == STEPS, r  # every call returned while the GIL was held
    assert all(v == v and abs(v) < 1e6 for v in r["last"]) and any(v != 0.0 for v in r["last"]), r
    if model == "AcacController":
        assert r["samples"] == [STEPS // 10]  # Ts = 10 ms, steps of 1 ms: a sample every 10 steps
    assert r["messages"] == []


@pytest.mark.parametrize("model", ["DualMotorPlant"])
def test_the_same_calls_wait_for_the_gil_where_the_model_runs_as_python(built_fmus, helper, tmp_path, model):
    # the test can fail: an FMU that enters the interpreter is seen (its first call waits for the holder)
    r = _run(helper, built_fmus[model], model, tmp_path / "fmu", DMSERVO_PURE_PYTHON="1")
    assert r["done"] == -2, r
