"""Every SSP of ``dmservo build`` in other masters: libcosim, Ecos (ecospy and the ``ecos`` program).

Reference: ``dmservo simulate SSP --algorithm jacobi`` (its CSV). The SSPs are run unchanged, with
their 1 ms base step, from 0 to 10 s; every output connector of the SSD is compared
at every one of the 10 000 steps: |other - ours| <= ATOL + RTOL*|ours|.

Why they can agree at all: libcosim's and Ecos' fixed-step algorithm is Jacobi, as is ours with
``--algorithm jacobi`` (every FMU gets the outputs all had at t_n, all step, outputs are read).
Alignment: our row n (n >= 1) holds the outputs read after the step that ended at t_n = n * 1 ms;
libcosim's sample of step n and Ecos' row with ``iterations = n`` hold the same thing (their row 0
is the initial value, like ours), so rows are matched by step number. fmpy's ``simulate_ssp``
instead stamps a row with the step's start time: its row n-1 is our row n
(tests/integration/test_master_fmus.py). libcosim counts time in integer nanoseconds, as we do: its results
are bit-identical. Ecos adds up its time in floats (9.999999999999897 s after 10 000 steps), so
the FMUs see t_n with rounding errors of ~1e-13 s (the scenario's step times have a 1e-9 s
tolerance for that reason) and the time-dependent signals (the sine reference, the plant's
k(t) and c(t)) move in their last bits: the differences, largest in the controller's u
(3.5e-10 of 50 V), are the same as with fmpy's simulate_ssp, which also adds up its time.

The subprocess runs (our CLI, the ``ecos`` program) go through one background worker started
by a module fixture, so that they overlap with the in-process runs on a 2-core machine.
"""
from __future__ import annotations

import csv
import os
import re
import shlex
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

import ecos_host
from fmu_harness import HAVE_NATIVE_WRAPPER
from ssp.catalogue import names

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(not HAVE_NATIVE_WRAPPER, reason="needs the project's native FMI wrapper (pythonfmu's stock "
                       "binary aborts a process that loaded two of its FMUs)"),
]

#: agreement with ``dmservo simulate --algorithm jacobi``: |y - y_ref| <= ATOL + RTOL * |y_ref|
ATOL = 1e-9
RTOL = 1e-9
#: ecos' own CSV (printf "%f": six decimals) is compared at its printing precision
PRINT_ATOL = 5.000001e-7
#: Ecos adds its time up in floats (fmpy too): in the default regime the contact events amplify
#: its 1e-10 s offsets to about 5e-9 V in u at 10-20 of 10000 samples, so it is compared to 1e-9
#: on the preloaded systems (the gears never open); libcosim counts integer time and is compared
#: on the default ones
SYSTEMS = names("alternating")
FLOAT_TIME_SYSTEMS = names("preloaded")
#: the one preloaded loop that amplifies rounding: with the paper's RLS (its forgetting, no trace
#: bound) sine_acac_preloaded grows a 1e-14 rad change of theta_m(0) to 1e-8 rad by 10 s
#: (`dmservo paper`'s report, "The FMU layer adds nothing"); Ecos' 1e-13 s time offsets reach
#: 1.8e-8 V in u at 100 of its 10000 samples, from 8.2 s.  A coupling error would be 1e-1.
AMPLIFYING_ATOL = {"sine_acac_preloaded": 1e-6}
N_STEPS = 10_000  # 10 s at the SSPs' 1 ms base step
README = Path(__file__).resolve().parents[2] / "README.md"
README_SECTION = "## Using the FMUs in another tool"


@pytest.fixture(scope="module")
def ssp_dir(built_fmus) -> Path:
    return next(iter(built_fmus.values())).parent.parent / "ssp"


def output_columns(ssp: Path, type_: str | None = None) -> list[str]:
    """``component.connector`` of every output connector of the SSD (of FMI type ``type_`` if
    given), in document order."""
    from orchestrator.archive import unpacked_ssp
    from orchestrator.structure import read_system_structure

    with unpacked_ssp(ssp) as ssd:
        structure, _ = read_system_structure(ssd)
    return [f"{c.name}.{k.name}" for c in structure.components for k in c.connectors.values()
            if k.kind == "output" and type_ in (None, k.type)]


def read_cli_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    values = np.array(rows[1:], dtype=float)
    return {n: values[:, i] for i, n in enumerate(rows[0])}


def run(cmd: list[str], **kwargs) -> subprocess.CompletedProcess:
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, **kwargs)
    assert r.returncode == 0, f"{' '.join(map(str, cmd))} failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r


class Background:
    """The subprocess runs, one after the other on a worker thread (results via futures)."""

    def __init__(self, ssp_dir: Path, work: Path):
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="subprocess-runs")
        self.cli = {s: self.pool.submit(self._cli, ssp_dir / f"{s}.ssp", work / "cli")
                    for s in SYSTEMS + FLOAT_TIME_SYSTEMS}
        self.ecos_ready = self.pool.submit(self._ecos_setup, work / "ecos-bin")
        self.ecos = {s: self.pool.submit(self._ecos, ssp_dir / f"{s}.ssp", work / "ecos" / s)
                     for s in FLOAT_TIME_SYSTEMS}

    @staticmethod
    def _cli(ssp: Path, out_dir: Path) -> dict[str, np.ndarray]:
        out_dir.mkdir(parents=True, exist_ok=True)
        out = out_dir / f"{ssp.stem}.csv"
        run([sys.executable, "-m", "dmservo.cli", "simulate", str(ssp), "--algorithm", "jacobi",
             "--output-file", str(out)])
        return read_cli_csv(out)

    def _ecos_setup(self, folder: Path):
        ecos_host.require("ecospy")
        lib = ecos_host.libpython()
        if lib is None:
            pytest.skip("this Python has no shared libpython (built without --enable-shared): a C host cannot "
                        "load pythonfmu FMUs")
        return ecos_host.ecos_binaries(folder), lib, ecos_host.precision_shim(folder)

    def _ecos(self, ssp: Path, cwd: Path) -> dict[str, np.ndarray]:
        ecos, lib, shim = self.ecos_ready.result()
        cwd.mkdir(parents=True, exist_ok=True)
        columns: dict[str, list[str]] = {}
        for col in output_columns(ssp):
            comp, var = col.split(".")
            columns.setdefault(comp, []).append(var)
        config = ecos_host.csv_config(cwd / "csv_config.xml", columns)
        run([str(ecos), "simulate", "--path", str(ssp), "--stepSize", "0.001", "--stopTime", "10",
             "--parameterSet", ssp.stem, "--csvConfig", str(config), "--logLevel", "warn"],
            cwd=cwd, env=ecos_host.host_environment(lib, shim))
        return ecos_host.read_ecos_csv(cwd / f"{ssp.stem}.csv")


@pytest.fixture(scope="module")
def background(ssp_dir, tmp_path_factory):
    bg = Background(ssp_dir, tmp_path_factory.mktemp("other-tools"))
    yield bg
    bg.pool.shutdown(wait=True, cancel_futures=True)


def compare(tool: str, system: str, ours: dict[str, np.ndarray], other: dict[str, np.ndarray], columns: list[str],
            atol: float = ATOL, rtol: float = RTOL) -> float:
    """Rows 1..N of ours against the other tool's steps 1..N; returns the largest |difference|."""
    worst, where = 0.0, ""
    for name in columns:
        ref, got = ours[name][1:], np.asarray(other[name])
        assert got.shape == ref.shape, f"{tool} {system} {name}: {got.shape[0]} samples, expected {ref.shape[0]}"
        diff = np.abs(got - ref)
        bad = diff > atol + rtol * np.abs(ref)
        assert not bad.any(), (f"{tool} {system} {name}: {bad.sum()} of {len(ref)} samples differ, the first at "
                               f"t = {ours['time'][1:][bad][0]} s, max |diff| {diff.max():.3g}")
        if diff.max() > worst:
            worst, where = float(diff.max()), f" ({name})"
    print(f"{tool} {system}: max |{tool} - dmservo jacobi| = {worst:.3g}{where}")
    return worst


# -- libcosim ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("system", SYSTEMS)
def test_libcosim_runs_the_ssp_as_dmservo_jacobi(system, ssp_dir, background):
    ecos_host.require("libcosimpy")
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    ssp = ssp_dir / f"{system}.ssp"
    columns = output_columns(ssp)
    execution = CosimExecution.from_ssp_file(str(ssp))  # step size from the SSD's OSP annotation
    # libcosim keeps time series of Reals and Integers only.  Its Booleans (the controller's
    # saturated) would need a last-value observer read after every single step; they are left out
    # here (the Reals they follow from are compared bit for bit) and compared in Ecos below.
    series = CosimObserver.create_time_series(buffer_size=N_STEPS + 10)
    execution.add_observer(series)
    kinds = {CosimVariableType.REAL.value: series.time_series_real_samples,
             CosimVariableType.INTEGER.value: series.time_series_integer_samples}
    refs = {}
    for info in execution.slave_infos():
        for v in execution.slave_variables(info.index):
            name = f"{info.name.decode()}.{v.name.decode()}"
            if name in columns and v.type in kinds:
                series.start_time_series(info.index, v.reference, CosimVariableType(v.type))
                refs[name] = (info.index, v.reference, kinds[v.type])
    booleans = output_columns(ssp, "Boolean")
    assert sorted(refs) == sorted(set(columns) - set(booleans))
    columns = list(refs)
    assert execution.simulate_until(10 * 10**9)
    ours = background.cli[system].result()
    got = {}
    for name, (index, vr, samples) in refs.items():
        times, _steps, values = samples(index, vr, from_step=1, sample_count=N_STEPS)
        assert np.array_equal(np.array(times) / 1e9, ours["time"][1:])  # integer ns: exactly our grid
        got[name] = np.array(values, dtype=float)
    compare("libcosim", system, ours, got, columns)  # measured 0 (bit-identical) for all four


# -- ecospy (Ecos in this process) ----------------------------------------------------------------------
@pytest.mark.parametrize("system", FLOAT_TIME_SYSTEMS)
def test_ecospy_runs_the_ssp_as_dmservo_jacobi(system, ssp_dir, background):
    ecos_host.require("ecospy")
    from ecospy.EcosSimulation import EcosSimulation

    ssp = ssp_dir / f"{system}.ssp"
    columns = output_columns(ssp)
    types = {c: t for t in ("Real", "Integer", "Boolean") for c in output_columns(ssp, t)}
    assert sorted(types) == sorted(columns)
    ids = [c.replace(".", "::") for c in columns]
    got = np.empty((N_STEPS, len(ids)))
    sim = EcosSimulation(ssp_path=str(ssp), step_size=0.001)
    getters = [{"Real": sim.get_real, "Integer": sim.get_integer, "Boolean": sim.get_bool}[types[c]] for c in columns]
    try:
        # Ecos applies parameters only as a named set, grouped by name across components: the
        # SSPs name every set after the system
        assert sim.init(parameter_set=system)
        for n in range(N_STEPS):
            sim.step(1)
            got[n] = [get(i) for get, i in zip(getters, ids)]
        assert abs(sim.get_time() - 10.0) < 1e-9  # ~1e-13 short: Ecos adds up its time
        sim.terminate()
    finally:
        sim.free()
    ours = background.cli[system].result()
    compare("ecospy", system, ours, {c: got[:, j] for j, c in enumerate(columns)}, columns,
            atol=AMPLIFYING_ATOL.get(system, ATOL))
    # measured 3.5e-10 (controller.u of sine_facac), from Ecos' accumulated time


# -- the ecos program: a C++ host with no Python of its own ---------------------------------------------
@pytest.mark.parametrize("system", FLOAT_TIME_SYSTEMS)
def test_ecos_program_runs_the_ssp_as_dmservo_jacobi(system, background):
    got = background.ecos[system].result()
    ours = background.cli[system].result()
    assert np.array_equal(got["iterations"], np.arange(N_STEPS + 1))
    assert np.abs(got["time"] - ours["time"]).max() < 1e-5  # ecos prints the time with 6 significant digits
    columns = [c for c in ours if c != "time"]
    compare("ecos", system, ours, {c: got[c][1:] for c in columns}, columns,
            atol=AMPLIFYING_ATOL.get(system, ATOL))  # same numbers as ecospy


def readme_commands() -> list[str]:
    """The shell lines of the README section (indented code lines starting with export/ecos/cp/chmod)."""
    text = README.read_text()
    assert README_SECTION in text, f"README.md has no section {README_SECTION!r}"
    section = text.split(README_SECTION, 1)[1].split("\n## ", 1)[0]
    return [line.strip() for line in section.splitlines()
            if line.startswith("    ") and re.match(r"\s+(export|ecos) ", line)]


def test_readme_ecos_recipe_runs_in_the_ecos_program(ssp_dir, background, tmp_path):
    """The README's command for a C/C++ host, run as written (six-decimal CSV, as a user gets it),
    in an environment with no Python set up: the FMUs load their Python themselves."""
    ecos, _lib, _shim = background.ecos_ready.result()
    lines = readme_commands()
    assert not any(line.startswith("export ") for line in lines), lines  # nothing to set any more
    assert any(line.startswith("ecos simulate") for line in lines), lines
    # the README's "ecos" is the copied binary; its build/ssp is ours
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "ecos").symlink_to(ecos)
    (tmp_path / "build").mkdir()
    (tmp_path / "build" / "ssp").symlink_to(ssp_dir)
    env = {k: v for k, v in os.environ.items()
           if k not in ("LD_PRELOAD", "PYTHONHOME", "PYTHONPATH", "DMSERVO_LIBPYTHON", "DMSERVO_PYTHON")}
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
    script = "set -euo pipefail\n" + "\n".join(lines) + "\n"
    run(["bash", "-c", script], cwd=tmp_path, env=env)
    system = shlex.split(next(line for line in lines if line.startswith("ecos simulate")))
    ssp = Path(system[system.index("--path") + 1])
    got = ecos_host.read_ecos_csv(tmp_path / f"{ssp.stem}.csv")
    ours = background.cli[ssp.stem].result()
    columns = output_columns(ssp_dir / ssp.name)
    compare("ecos (plain CSV)", ssp.stem, ours, {c: got[c][1:] for c in columns}, columns, atol=PRINT_ATOL)
