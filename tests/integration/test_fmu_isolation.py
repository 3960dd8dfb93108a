"""Each FMU instance runs the Python code inside its own FMU, and sys.path is left alone
(the loader is ``fmus/common/native/slave_loader.py``).

Probe FMUs (pythonfmu slaves with the project's wrapper) test the loader's rules one by one;
the project's own FMUs and SSPs, re-zipped with modified code, test what a user of the plant
sees: a modified plant gives its own answer in any order and side by side, in the master, in
``dmservo simulate`` and in the sweep's worker function, in a process that imported the
checkout's ``fmus.plant`` first.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import zipfile
from ctypes import byref
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.logging import addLoggerProxy

from dmservo.build.native import compile_wrapper

pytestmark = pytest.mark.integration

#: the probe: its output y = x * SCALE, SCALE from a module shipped beside it (helper_mod.py),
#: imported absolutely, as the project's FMUs import fmus.plant
PROBE = textwrap.dedent('''
    from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Real

    import helper_mod
    from helper_mod import SCALE


    class IsoProbe(Fmi2Slave):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.x, self.y, self.lazy = 1.0, 0.0, 0.0
            self.register_variable(Real("x", causality=Fmi2Causality.input))
            self.register_variable(Real("y", causality=Fmi2Causality.output, initial=Fmi2Initial.exact))
            self.register_variable(Real("lazy", causality=Fmi2Causality.output, initial=Fmi2Initial.exact))

        def do_step(self, current_time, step_size):
            self.y = self.x * SCALE * helper_mod.factor()
            if self.x < 0:  # imported only now: after the first extraction may be gone
                from helper_pkg.late import LATE
                self.lazy = LATE
            if self.x > 1e6:  # the user's Ctrl-C comes while this Python code runs
                import os, signal, time
                os.kill(os.getpid(), signal.SIGINT)
                end = time.monotonic() + 10
                while time.monotonic() < end:
                    pass
            return True
''')
HELPER = "SCALE = {scale}\n\ndef factor():\n    return 1.0\n"
X, Y, LAZY = range(3)
STARTUP_PATH = list(sys.path)  # before any FMU is built or loaded
LOG: list[tuple[str, int, str]] = []


@fmi2CallbackLoggerTYPE
def _logger(env, instance, status, category, message):
    LOG.append((instance.decode(), status, message.decode()))


def _callbacks() -> fmi2CallbackFunctions:
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = _logger
    addLoggerProxy(byref(callbacks))
    return callbacks


def messages(name: str) -> list[str]:
    return [m for i, _, m in LOG if i == name]


def rezip(fmu: Path, dest: Path, replace: dict[str, bytes | None]) -> Path:
    """A copy of the archive ``fmu`` with the entries of ``replace`` replaced (None: removed) or added."""
    with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
        names = set()
        for item in zin.infolist():
            names.add(item.filename)
            if item.filename in replace:
                if replace[item.filename] is not None:
                    zout.writestr(item, replace[item.filename])
            else:
                zout.writestr(item, zin.read(item))
        for name, data in replace.items():
            if name not in names and data is not None:
                zout.writestr(name, data)
    return dest


def patched(fmu: Path, dest: Path, entry: str, old: str, new: str) -> Path:
    """``fmu`` with ``old`` replaced by ``new`` in ``entry`` (which must contain it once)."""
    with zipfile.ZipFile(fmu) as z:
        text = z.read(entry).decode()
    assert text.count(old) == 1, (entry, old)
    return rezip(fmu, dest, {entry: text.replace(old, new).encode()})


@pytest.fixture(scope="module")
def probe_fmu(tmp_path_factory) -> Path:
    """The probe FMU (SCALE = 2), with the wrapper as its binary."""
    from pythonfmu.builder import FmuBuilder

    root = tmp_path_factory.mktemp("iso_probe")
    wrapper = compile_wrapper(root / "build")
    src = root / "src"
    (src / "helper_pkg").mkdir(parents=True)
    (src / "IsoProbe.py").write_text(PROBE)
    (src / "helper_mod.py").write_text(HELPER.format(scale=2.0))
    (src / "helper_pkg" / "__init__.py").write_text("")
    (src / "helper_pkg" / "late.py").write_text("LATE = 2.0\n")
    raw = FmuBuilder.build_FMU(src / "IsoProbe.py", dest=root / "raw",
                               project_files=[src / "helper_mod.py", src / "helper_pkg"])
    sys.path[:] = [p for p in sys.path if p != str(src)]  # the builder put it there
    for name in ("IsoProbe", "helper_mod", "helper_pkg", "helper_pkg.late"):
        sys.modules.pop(name, None)
    return rezip(raw, root / "IsoProbe.fmu", {
        **{n: None for n in zipfile.ZipFile(raw).namelist() if n.startswith("binaries/")},
        "binaries/linux64/IsoProbe.so": wrapper.read_bytes()})


def variant(probe_fmu: Path, dest: Path, scale: float, late: float = 2.0) -> Path:
    return rezip(probe_fmu, dest, {"resources/helper_mod.py": HELPER.format(scale=scale).encode(),
                                   "resources/helper_pkg/late.py": f"LATE = {late}\n".encode()})


class Opened:
    """FMUs extracted and instantiated with fmpy; freed (and their folders removed) at the end."""

    def __init__(self, root: Path):
        self.root, self.slaves, self.n = root, [], 0

    def __call__(self, fmu: Path, name: str, guid: str | None = None, start: bool = True,
                 prepare=None) -> FMU2Slave:
        self.n += 1
        folder = fmpy.extract(fmu, unzipdir=self.root / f"x{self.n}")
        if prepare is not None:
            prepare(Path(folder))
        md = fmpy.read_model_description(fmu, validate=False)
        slave = FMU2Slave(guid=guid or md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                          instanceName=name)
        slave.folder = Path(folder)
        slave.instantiate(callbacks=_callbacks())
        self.slaves.append(slave)
        if start:
            slave.setupExperiment(startTime=0.0)
            slave.enterInitializationMode()
            slave.exitInitializationMode()
        return slave

    def free(self, slave: FMU2Slave) -> None:
        slave.freeInstance()
        self.slaves.remove(slave)
        shutil.rmtree(slave.folder)


@pytest.fixture
def opened(tmp_path):
    o = Opened(tmp_path)
    yield o
    for slave in list(o.slaves):
        o.free(slave)


def y_of(slave: FMU2Slave, x: float = 1.0, t: float = 0.0) -> float:
    slave.setReal([X], [x])
    slave.doStep(t, 0.1)
    return slave.getReal([Y])[0]


def private_packages() -> list[str]:
    return sorted(n for n in sys.modules if n.startswith("_dmservo_fmu_") and "." not in n
                  and not n.startswith("_dmservo_fmu_loader_"))


# -- the loader's rules, on the probe ---------------------------------------------------------------
def test_two_versions_of_one_model_side_by_side_each_run_their_own_code(probe_fmu, opened, tmp_path):
    """Same model name, same module names, different code: before, the second instance ran the
    first one's helper_mod (SCALE 2 for both)."""
    other = variant(probe_fmu, tmp_path / "IsoProbe3.fmu", scale=3.0)
    a = opened(probe_fmu, "a")
    b = opened(other, "b")
    c = opened(probe_fmu, "c")
    assert [y_of(a), y_of(b), y_of(c)] == [2.0, 3.0, 2.0]
    assert [y_of(b, 2.0, 0.1), y_of(a, 2.0, 0.1)] == [6.0, 4.0]


def test_a_module_of_the_host_with_the_same_name_does_not_shadow_the_fmus(probe_fmu, opened, monkeypatch):
    planted = type(sys)("helper_mod")
    planted.SCALE = 1000.0
    planted.factor = lambda: 1000.0
    monkeypatch.setitem(sys.modules, "helper_mod", planted)  # as dmservo.studies.paper imports fmus.plant
    assert y_of(opened(probe_fmu, "shadowed")) == 2.0


def test_sys_path_is_left_alone(probe_fmu, opened):
    """Before, each instance put its resources folder at sys.path[0] and left it there."""
    before = list(sys.path)
    for i in range(50):
        slave = opened(probe_fmu, f"cycle{i}")
        assert sys.path == before
        assert y_of(slave) == 2.0
        opened.free(slave)
    assert sys.path == before
    assert not [p for p in sys.path if str(opened.root) in p]


def test_identical_code_shares_one_copy_different_code_never(probe_fmu, opened, tmp_path):
    before = set(private_packages())
    a, b = opened(probe_fmu, "share_a"), opened(probe_fmu, "share_b")  # two extractions, same bytes
    shared = set(private_packages()) - before
    assert y_of(a) == y_of(b) == 2.0
    assert len(shared) <= 1 and len(set(private_packages())) == len(before | shared)
    opened(variant(probe_fmu, tmp_path / "v.fmu", scale=5.0), "share_c")
    assert len(set(private_packages()) - before - shared) == 1


def test_a_deleted_first_extraction_does_not_break_a_later_lazy_import(probe_fmu, opened, tmp_path):
    fmu = variant(probe_fmu, tmp_path / "lazy.fmu", scale=7.0, late=-4.0)  # code of its own
    first = opened(fmu, "lazy_first")
    second = opened(fmu, "lazy_second")
    opened.free(first)  # its folder is gone: the shared package must look in the second's
    second.setReal([X], [-1.0])
    second.doStep(0.0, 0.1)
    assert second.getReal([Y, LAZY]) == [-7.0, -4.0]


def test_a_planted_pycache_is_not_run(probe_fmu, opened, tmp_path):
    """A .pyc beside the source whose header matches the source's mtime and size (what an archive
    with fixed dates and an extractor that keeps them give) is not what the digest covers: the
    source is compiled instead."""
    import importlib.util
    import marshal

    def plant(folder: Path) -> None:
        source = folder / "resources" / "helper_mod.py"
        st = source.stat()
        header = (importlib.util.MAGIC_NUMBER + b"\0\0\0\0" + int(st.st_mtime).to_bytes(4, "little")
                  + st.st_size.to_bytes(4, "little"))
        code = compile(HELPER.format(scale=99.0), str(source), "exec")
        cache = Path(importlib.util.cache_from_source(str(source)))
        cache.parent.mkdir()
        cache.write_bytes(header + marshal.dumps(code))

    fmu = rezip(probe_fmu, tmp_path / "pyc.fmu", {"resources/extra.txt": b"content of its own\n"})
    assert y_of(opened(fmu, "pyc", prepare=plant)) == 2.0


def test_a_wrong_guid_is_refused(probe_fmu, opened):
    with pytest.raises(Exception, match="Failed to instantiate"):
        opened(probe_fmu, "zero_guid", guid="{00000000-0000-0000-0000-000000000000}", start=False)
    assert "is not the GUID of this FMU" in messages("zero_guid")[0]


def _sigint_default() -> None:
    """preexec_fn of a child that must see Ctrl-C (see sigint_handled)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_a_ctrl_c_in_fmu_code_is_the_hosts_keyboard_interrupt(probe_fmu, opened, sigint_handled):
    """The interrupt comes while the FMU's Python code runs; the wrapper returns
    fmi2Error and re-arms it, so that the host's next bytecode raises KeyboardInterrupt (before,
    the host saw only a failed call, which a loop that treats failures as data swallows)."""
    slave = opened(probe_fmu, "interrupted")
    slave.setReal([X], [2e6])
    failed = []
    with pytest.raises(KeyboardInterrupt):
        for t in (0.0, 0.1, 0.2):
            try:
                slave.doStep(t, 0.1)  # fmpy raises FMICallException for the fmi2Error
            except FMICallException as exc:
                failed.append(exc)
    assert failed == []
    assert messages("interrupted")[-1].startswith("KeyboardInterrupt")


def test_a_ctrl_c_in_fmu_code_stops_a_loop_of_runs_and_frees_the_fmus(probe_fmu, sigint_handled):
    from orchestrator.errors import SimulationError
    from orchestrator.fmu import FmuComponent
    from orchestrator.master import Master

    failed, components = 0, []
    with pytest.raises(KeyboardInterrupt):
        for _ in range(3):  # a study that counts a failed run and goes on
            components.append(FmuComponent("probe", probe_fmu))
            try:
                Master(components[-1:], [], stop_time=0.3, step_size=0.1, parameters={"probe": {"x": 2e6}}).run()
            except SimulationError:
                failed += 1
    assert failed == 0 and len(components) == 1
    assert components[0]._unzipdir is None  # freed, its folder removed


# -- the project's plant, modified, in the master, the CLI and the sweep's worker ------------------
#: how long the closed-loop runs are: the modified systems differ from the original within it
STOP = 1.0


@pytest.fixture(scope="module")
def systems(built_fmus, tmp_path_factory) -> dict[str, Path]:
    """The step_acac SSP as built and with its plant's theta_m output scaled by 1000; the sine_acac
    SSP as built and with its plant's integrator driven by u/2 (both in the FMU's own
    fmus/plant/kernel.py, which the FMU then runs as its source: its compiled kernel was built
    from another kernel.py); and the plant FMUs themselves."""
    root = tmp_path_factory.mktemp("modified")
    plant = built_fmus["DualMotorPlant"]
    ssp = plant.parent.parent / "ssp" / "step_acac.ssp"
    sine = ssp.with_name("sine_acac.ssp")
    (root / "scaled").mkdir()
    scaled = patched(plant, root / "scaled" / "DualMotorPlant.fmu", "resources/fmus/plant/kernel.py",
                     "            V[out[i]] = x[i]\n", "            V[out[i]] = 1000.0 * x[i] if i == THM else x[i]\n")
    (root / "halved").mkdir()
    halved = patched(plant, root / "halved" / "DualMotorPlant.fmu", "resources/fmus/plant/kernel.py",
                     "advance(t + h, V[self.vr_u],", "advance(t + h, 0.5 * V[self.vr_u],")
    return {"original": ssp, "sine": sine, "plant": plant, "scaled_plant": scaled, "halved_plant": halved,
            "scaled": rezip(ssp, root / "step_acac_scaled.ssp", {"resources/DualMotorPlant.fmu": scaled.read_bytes()}),
            "halved": rezip(sine, root / "sine_acac_halved.ssp", {"resources/DualMotorPlant.fmu": halved.read_bytes()})}


def max_abs(ssp: Path, name: str) -> float:
    from orchestrator import simulate

    data = simulate(ssp, stop_time=STOP, record=[name]).data
    return float(np.max(np.abs(data[name])))


def run_alone(ssp: Path, name: str) -> float:
    """max |name| of a run in a fresh process (nothing else loaded before)."""
    code = ("import sys, numpy as np; from orchestrator import simulate; "
            f"d = simulate(sys.argv[1], stop_time={STOP!r}, record=[{name!r}]).data; "
            f"print(repr(float(np.max(np.abs(d[{name!r}])))))")
    out = subprocess.run([sys.executable, "-c", code, str(ssp)], capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def test_a_modified_plant_gives_its_own_answer_in_any_order(systems):
    """Before the private packages, the modified plant run after the original returned the
    original's theta_m (and the reverse)."""
    theta = "plant.theta_m"
    alone = run_alone(systems["scaled"], theta)
    original = max_abs(systems["original"], theta)
    assert alone > 10 * original  # the closed loop sees theta_m * 1000: nothing like the original
    assert max_abs(systems["scaled"], theta) == alone  # after the original
    assert max_abs(systems["original"], theta) == original  # after the modified one
    assert max_abs(systems["scaled"], theta) == alone


def test_a_modified_plant_and_the_original_side_by_side(systems):
    from orchestrator.fmu import FmuComponent

    plants = [FmuComponent("plant_a", systems["plant"]), FmuComponent("plant_b", systems["scaled_plant"])]
    try:
        for p in plants:
            p.instantiate(0.0, 1.0)
            p.enter_initialization_mode()
            p.exit_initialization_mode()
        set_u = [p.setter(["u"]) for p in plants]
        get = [p.getter(["theta_m", "omega_m"]) for p in plants]
        for k in range(20):
            for p, s in zip(plants, set_u):
                s([50.0])
                p.do_step(k * 0.01, 0.01)
            (theta_a, omega_a), (theta_b, omega_b) = get[0](), get[1]()
            assert theta_b == 1000.0 * theta_a and omega_b == omega_a
        assert theta_a != 0.0
    finally:
        for p in plants:
            p.free()


def test_the_sweep_worker_runs_the_ssps_code_not_the_checkouts(systems, tmp_path):
    """The sweep's worker imports dmservo.studies.paper, hence the checkout's
    fmus.plant; before, the FMU's ``from fmus.plant.integrator import`` then got those, and
    the system whose bundled integrator halves u gave the unmodified result."""
    import csv

    import dmservo.studies.paper  # noqa: F401 - what the worker imports: fmus.plant from the checkout
    from dmservo.studies.sweep import register_ssp, run_sample

    assert "fmus.plant.integrator" in sys.modules
    out = tmp_path / "halved.csv"
    subprocess.run([sys.executable, "-m", "dmservo.cli", "simulate", str(systems["halved"]), "--stop-time", str(STOP),
                    "--output-file", str(out)], check=True, capture_output=True)
    with out.open() as f:
        rows = list(csv.DictReader(f))
    cli = max(abs(float(r["plant.theta_m"]) - float(r["scenario.theta_ref"])) for r in rows)

    def sweep(ssp: Path) -> float:
        data = ssp.read_bytes()
        digest = hashlib.sha256(data).hexdigest()
        register_ssp(digest, data)
        row = run_sample({"system": "sine_acac", "digest": digest, "sample_id": 0, "parameters": {},
                          "stop_time": STOP, "step_size": None, "algorithm": "gauss-seidel",
                          "divergence_bound": 1e9})
        assert row["status"] == "ok", row
        return row["max_abs_e"]

    original = sweep(systems["sine"])
    assert sweep(systems["halved"]) == pytest.approx(cli, rel=1e-12, abs=1e-15)
    assert abs(cli - original) > 1e-3
    assert sweep(systems["sine"]) == original  # both systems on one worker, either order


def test_sys_path_and_modules_after_50_runs(systems):
    """Before the private packages, each run left its three deleted resources folders at the head of
    sys.path; now nothing is added, and identical FMUs share their loaded code."""
    from orchestrator import simulate

    simulate(systems["original"], stop_time=0.01)
    before, packages = list(sys.path), private_packages()
    for _ in range(50):
        simulate(systems["original"], stop_time=0.01)
    assert sys.path == before
    assert not [p for p in sys.path if p and not os.path.exists(p) and p not in STARTUP_PATH]
    assert private_packages() == packages


def test_ctrl_c_during_dmservo_simulate_is_an_interrupt_not_an_fmu_failure(systems, tmp_path):
    """Before, Ctrl-C mostly came while FMU code ran and the CLI reported an FMU failure."""
    import time

    out = tmp_path / "long.csv"
    proc = subprocess.Popen([sys.executable, "-m", "dmservo.cli", "simulate", str(systems["original"]),
                             "--stop-time", "1000", "--output-file", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_sigint_default)
    try:
        while not list(tmp_path.glob(".long.csv.*.partial")):  # the run is under way
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.05)
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert (proc.returncode, stderr) == (130, "dmservo simulate: interrupted\n")
    assert not out.exists()


def _loader():
    """The loader module the wrapper runs (created by the first instance of this session)."""
    return next(m for n, m in sys.modules.items() if n.startswith("_dmservo_fmu_loader_"))


def test_when_code_cannot_be_isolated_the_instance_is_refused_naming_both(probe_fmu, opened, tmp_path, monkeypatch):
    """Never the wrong code: a digest-prefix collision (simulated) refuses the second FMU and
    names the first; a private name taken by something else in sys.modules is refused too."""
    first = opened(probe_fmu, "collide_a")
    loader = _loader()
    digest_a = loader.content_digest(str(first.folder / "resources"))
    other = variant(probe_fmu, tmp_path / "other.fmu", scale=13.0)
    real = loader.content_digest
    monkeypatch.setattr(loader, "content_digest", lambda r, digests=None: digest_a[:16] + "f" * 48)  # same name, other code
    with pytest.raises(Exception, match="Failed to instantiate"):
        opened(other, "collide_b", start=False)
    text = messages("collide_b")[0]
    assert "FmuIsolationError" in text and "have different code under the same private name" in text
    assert str(first.folder / "resources") in text and "/x2/resources" in text  # both FMUs named
    monkeypatch.setattr(loader, "content_digest", real)
    third = variant(probe_fmu, tmp_path / "third.fmu", scale=17.0)
    folder = Path(fmpy.extract(third, unzipdir=tmp_path / "third"))
    name = "_dmservo_fmu_" + loader.content_digest(str(folder / "resources"))[:16]
    monkeypatch.setitem(sys.modules, name, type(sys)(name))
    with pytest.raises(Exception, match="Failed to instantiate"):
        opened(third, "taken", start=False)
    assert f"the private module name {name} is taken in sys.modules" in messages("taken")[0]
