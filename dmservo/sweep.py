"""``dmservo sweep``: robustness studies (Monte Carlo and grids) of the paper's systems on Dask.

One sample = one co-simulation of a packed SSP through its FMUs (``dmservo_orchestrator.simulate``)
with the sample's parameter values as overrides, then the paper's metrics (``dmservo.paper.
system_metrics``).  The pieces, in the order a study meets them:

* the spec and the table of parameter values: ``dmservo/study_spec.py`` (all values are drawn up
  front in the client, so the table does not depend on the workers; a row is computed from the
  draws when its run is submitted, at most ``MIN_IN_FLIGHT`` or 4 per worker thread ahead of the
  results, and a study has at most ``study_spec.MAX_RUNS`` runs);
* the systems: each SSP is read once in the client and its bytes are **shipped to the workers
  in a Dask worker plugin** (:class:`ShipSsps`).  The scheduler keeps the plugin and hands it to
  every worker that joins, also to one restarted after a crash, so no shared file system is
  needed and ``--scheduler tcp://host:8786`` works unchanged.  Each worker process unpacks an SSP
  once, into a per-process cache in the worker's scratch folder, and reuses it for every sample
  (:func:`system_folder`); the plugin's teardown removes it.  The workers need this package
  installed (same version), as for any Dask task: :func:`check_workers` asks each worker before
  the study and names those without it (and waits at most ``WAIT_FOR_WORKERS_S`` for a cluster
  with no worker).  Each worker process keeps all its files (the unpacked SSPs, the master's FMU
  folders) in its own scratch folder, removed when it ends and, when it was killed, by the next
  worker that starts on the machine (:func:`claim_scratch`, :func:`clean_leftovers`);
* one task per run (:func:`run_task`, :func:`run_sample`): an interrupt is reported as such and
  never stored (the study stops as interrupted; resuming runs it); otherwise a run is ``ok``,
  ``failed`` (the
  master raised: an FMU refused a value, returned Error, ...; the reason is its message) or
  ``diverged`` (a recorded signal is not finite, or ``|theta_m - theta_ref|`` exceeds the study's
  ``divergence_bound``, 10 rad by default); its metrics are those of its scenario (the
  ``scenario`` component's ``reference``: step or sum of sines; :func:`dmservo.paper.scenario_metrics`),
  never guessed from the SSP's file name;
* the results (:class:`ResultStore`): each batch of finished runs is written at once as a part
  file (``<output>.parts/part-NNNNNN.parquet``, atomically renamed into place), so an interrupted
  study loses at most the runs in flight.  At the end the parts are merged into the output file
  (atomically replaced), one row per (system, sample id).  A rerun with the same output file reads
  what is there, checks that it was made by the same study (systems and their SSP bytes, seed,
  distributions, grid, times, algorithm, bound: a mismatch is refused, naming what differs) and
  runs only the missing rows; a larger ``--samples`` extends a study.  Each part file carries that
  record too, so a lost ``meta.json`` does not skip the check; a part file that cannot be read is
  set aside (``<output>.parts-corrupt/``, with a warning) and its runs are run again;
* a worker that dies (killed, out of memory, a crash in native code) loses only its task in
  flight: the scheduler runs it again elsewhere (after 3 deaths of the same task Dask gives up:
  that run is recorded as failed).  Results are keyed by (system, sample id) and each key is
  written once;
* the summary (success rate, median and 95th percentile of each metric per system, over the ok
  runs) and box plots comparing the systems: :func:`summarize`, :func:`plot_study`.

Every column of the table but ``elapsed_s`` (wall time of the run in its worker) is a function
of the study alone: the same seed gives the same table with 1 worker or 20.
"""
from __future__ import annotations

import atexit
import hashlib
import json
import logging
import math
import os
import shutil
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from .fileio import jsonable
from .study_spec import Design, StudySpec, StudySpecError, identity_json, parameter_kinds, workers_problem

OK, FAILED, DIVERGED = "ok", "failed", "diverged"
STATUSES = (OK, FAILED, DIVERGED)
#: what each run records (the metrics need no more)
RECORD = ("scenario.theta_ref", "scenario.T_d", "controller.u", "plant.theta_m")
FORMAT = "dmservo-sweep/1"
META_KEY = b"dmservo.sweep"
#: the metrics shown in the plots, when the systems have them (first the tracking, then the step ones)
PLOT_METRICS = ("rms_error_before", "rms_error_after", "max_error_disturbance_second",
                "settling_time", "overshoot", "disturbance_deviation")
LOG = logging.getLogger("dmservo.sweep")


# ----------------------------------------------------------------------------------------------
# The systems, in the client
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SystemFile:
    """A system of the study: its name (the SSP's stem), path, bytes and their SHA-256."""

    name: str
    path: Path
    data: bytes = field(repr=False)
    digest: str = ""


def resolve_systems(names: Sequence[str], build_dir: Path | str = "build") -> list[SystemFile]:
    """Each ``--system``: a name of ``ssp/`` (its packed SSP in BUILD_DIR/ssp, built if missing) or
    a path to an ``.ssp`` archive."""
    build_dir = Path(build_dir)
    from .paper import SYSTEMS

    out, problems = [], []
    paths = {}
    for name in names:
        p = Path(name)
        if p.suffix.lower() == ".ssp" or os.sep in name or "/" in name:
            paths[name] = p
        elif name in SYSTEMS:
            paths[name] = build_dir / "ssp" / f"{name}.ssp"
        else:
            problems.append(f"--system {name}: not one of the project's systems ({', '.join(SYSTEMS)}) "
                            "nor a path to an .ssp archive")
    if problems:
        raise StudySpecError(problems)
    if any(n in SYSTEMS and not paths[n].exists() for n in paths):
        from .paper import ensure_built

        ensure_built(build_dir, lambda msg: print(msg, file=sys.stderr, flush=True))
    stems = {}
    for name, path in paths.items():
        if not path.is_file():
            problems.append(f"--system {name}: {path}: no such file")
            continue
        if path.stem in stems:
            problems.append(f"--system {name}: another system is also named {path.stem!r} ({stems[path.stem]})")
            continue
        stems[path.stem] = name
        data = path.read_bytes()
        out.append(SystemFile(path.stem, path, data, hashlib.sha256(data).hexdigest()))
    if problems:
        raise StudySpecError(problems)
    return out


#: the component whose parameters say what a system's scenario is (its ``reference``: 0 step,
#: 1 sum of sines); the recorded signals name it too (RECORD)
SCENARIO = "scenario"


def metric_names(references: Sequence[int]) -> list[str]:
    """The metric columns of a system whose runs have these scenario reference kinds."""
    from .paper import scenario_metric_names

    out: list[str] = []
    for kind in references:
        out += [m for m in scenario_metric_names(kind) if m not in out]
    return out


def scenario_kinds(spec: StudySpec, base: dict[str, Any]) -> list[int]:
    """The reference kinds the runs of a system with scenario values ``base`` will have: its own,
    or every value the study gives ``scenario.reference``."""
    name = f"{SCENARIO}.reference"
    for v in spec.vary:
        if v.name == name:
            return sorted(set(v.distribution.args), key=repr)
    for g in spec.grid:
        if g.name == name:
            return sorted(set(g.values), key=repr)
    return [base["reference"]]


def scenario_values(loaded) -> dict[str, Any]:
    """The parameters of the ``scenario`` component of an open system (``open_system``): the
    SSP's parameter set, else the FMU's start values.  ValueError when there is no such component
    with a ``reference`` parameter (0 step, 1 sum of sines): then no metrics can be chosen."""
    from dmservo_orchestrator.parameters import resolve_parameters

    info = loaded.infos.get(SCENARIO)
    if info is None or "reference" not in info.variables:
        raise ValueError(f"no component {SCENARIO!r} with a parameter 'reference' (0 step, 1 sum of sines): "
                         "the sweep cannot tell which metrics apply")
    base = {n: v.start for n, v in info.variables.items() if v.causality == "parameter"}
    resolved, _ = resolve_parameters(loaded.structure, loaded.infos, {})
    base.update({n: r.value for n, r in resolved.get(SCENARIO, {}).items()})
    return base


def preflight(spec: StudySpec, systems: Sequence[SystemFile]) -> dict[str, dict[str, Any]]:
    """Every problem a study would meet in every sample, before anything runs: unknown or
    unsettable parameters, values of the wrong type or range, a time grid that does not fit, a
    system whose scenario cannot be told.  Returns each system's scenario values (its
    ``scenario`` component's parameters: the SSP's parameter set, else the FMU's start values),
    which choose its metrics (:func:`dmservo.paper.scenario_metrics`)."""
    from dmservo_orchestrator.algorithms import TimeGrid
    from dmservo_orchestrator.errors import SystemStructureError, errors_of
    from dmservo_orchestrator.parameters import resolve_parameters
    from dmservo_orchestrator.system import experiment_settings, open_system

    from .paper import scenario_metric_names

    problems = []
    scenarios: dict[str, dict[str, Any]] = {}
    items = [("--vary", v.name, v.distribution.text(), list(v.distribution.args) if v.distribution.kind == "choice"
              else [float(v.distribution.args[0])]) for v in spec.vary]
    items += [("--grid", g.name, ",".join(map(str, g.values)), list(g.values)) for g in spec.grid]
    for system in systems:
        try:
            with open_system(system.path) as loaded:
                errs = errors_of(loaded.problems)
                if errs:
                    problems.append(f"--system {system.name}: {system.path}: " + "; ".join(str(p) for p in errs))
                    continue
                bad_value = False
                for where, name, text, values in items:
                    comp, _, var = name.partition(".")
                    info = loaded.infos.get(comp)
                    vinfo = info.variables.get(var) if info is not None else None
                    if vinfo is not None and where == "--vary" and not text.startswith("choice") and vinfo.type != "Real":
                        problems.append(f"{where} {name}={text}: system {system.name}: {name} is {vinfo.type}, and "
                                        f"{text.partition(':')[0]} draws real numbers; use choice:... or --grid")
                        bad_value = True
                        continue
                    for value in values:
                        found = errors_of(resolve_parameters(None, loaded.infos, {name: value})[1])
                        if found:
                            problems.append(f"{where} {name}={text}: system {system.name}: " + "; ".join(p.message for p in found))
                            bad_value = True
                            break
                try:
                    start, stop, step = experiment_settings(loaded.structure, None, spec.stop_time, spec.step_size)
                    TimeGrid.from_seconds(start, stop, step)
                except ValueError as exc:
                    problems.append(f"--stop-time/--step-size: system {system.name}: {exc}")
                try:
                    base = scenario_values(loaded)
                except ValueError as exc:
                    problems.append(f"--system {system.name}: {exc}")
                    continue
                scenarios[system.name] = base
                if bad_value:
                    continue
                for kind in scenario_kinds(spec, base):
                    try:
                        scenario_metric_names(kind)
                    except ValueError as exc:
                        problems.append(f"--system {system.name}: {exc}")
        except SystemStructureError as exc:
            problems.append(f"--system {system.name}: {exc}")
        except ValueError as exc:  # ArchiveError
            problems.append(f"--system {system.name}: {exc}")
    if problems:
        raise StudySpecError(problems)
    return scenarios


# ----------------------------------------------------------------------------------------------
# The worker side: per-process cache of unpacked SSPs, one run
# ----------------------------------------------------------------------------------------------
_SSP_BYTES: dict[str, bytes] = {}
_SSP_FOLDERS: dict[str, Path] = {}
_CACHE_ROOT: list[Path] = []
_SSP_USERS: dict[str, int] = {}  # registered plugins per digest, in this worker process


def register_ssp(digest: str, data: bytes) -> None:
    """Make the SSP with SHA-256 ``digest`` available to :func:`run_sample` in this process."""
    if hashlib.sha256(data).hexdigest() != digest:
        raise ValueError(f"SSP bytes do not match their digest {digest[:12]}")
    _SSP_BYTES[digest] = data


def _cleanup_cache() -> None:
    for root in _CACHE_ROOT:
        shutil.rmtree(root, ignore_errors=True)
    _CACHE_ROOT.clear()
    _SSP_FOLDERS.clear()


def system_folder(digest: str) -> Path:
    """The unpacked SSP of ``digest`` in this process's cache (unpacked on first use)."""
    folder = _SSP_FOLDERS.get(digest)
    if folder is not None and folder.is_dir():
        return folder
    data = _SSP_BYTES.get(digest)
    if data is None:
        raise RuntimeError(f"SSP {digest[:12]} was not shipped to this worker (is the dmservo-sweep plugin registered?)")
    from dmservo_orchestrator.archive import safe_extract

    if not _CACHE_ROOT:  # outside a Dask worker (a bare call): a temporary folder of our own
        _CACHE_ROOT.append(Path(tempfile.mkdtemp(prefix=f"dmservo_sweep_{os.getpid()}_")))
        atexit.register(_cleanup_cache)
    _CACHE_ROOT[0].mkdir(parents=True, exist_ok=True)
    archive = _CACHE_ROOT[0] / f"{digest}.ssp"
    archive.write_bytes(data)
    folder = _CACHE_ROOT[0] / digest
    safe_extract(archive, folder)
    archive.unlink()
    _SSP_FOLDERS[digest] = folder
    return folder


_SCENARIOS: dict[str, dict[str, Any]] = {}


def system_scenario(digest: str) -> dict[str, Any]:
    """:func:`scenario_values` of the SSP ``digest`` in this process (read once per process)."""
    if digest not in _SCENARIOS:
        from dmservo_orchestrator.system import open_system

        with open_system(system_folder(digest)) as loaded:
            _SCENARIOS[digest] = scenario_values(loaded)
    return _SCENARIOS[digest]


# -- each worker's scratch folder: what a crashed worker leaves is removed by the next one ------
#: ``<tempdir>/dmservo-sweep-<uid>/``: one folder per worker process (``w<pid>-<random>``) holding
#: its unpacked SSPs and every temporary folder its runs make (``tempfile.tempdir`` points there
#: while the worker serves a study: the master's FMU folders, ...).  The worker holds an ``flock``
#: on ``.alive`` inside for as long as it lives; the kernel drops it when the process dies, however
#: it dies, so a folder whose ``.alive`` can be locked is a dead worker's: :func:`clean_leftovers`
#: removes it, at every worker's start and at the end of a study on a local cluster.
SCRATCH_PREFIX = "dmservo-sweep"
#: a folder without ``.alive`` is being created (or its creation crashed): removed once this old, s
UNCLAIMED_AGE_S = 3600.0
_SCRATCH: dict[str, Any] = {}  # folder, fd, users, tempdir (the one it replaced)


def scratch_root() -> Path | None:
    """The trusted per-user parent of the workers' scratch folders on this machine, or None."""
    from dmservo_fmu_common import cachedir

    try:
        return cachedir.private_folder(cachedir.shared_temp_root(SCRATCH_PREFIX), follow=False)
    except OSError as exc:  # Untrusted or not writable: then each worker gets a private folder
        LOG.warning("no shared scratch folder for sweep workers (%s): a crashed worker's files stay in %s", exc,
                    tempfile.gettempdir())
        return None


def clean_leftovers(root: Path | None = None) -> int:
    """Remove the scratch folders of dead workers under ``root`` (default :func:`scratch_root`);
    returns how many.  A live worker's folder is never touched (its ``.alive`` is locked)."""
    import fcntl

    root = scratch_root() if root is None else root
    if root is None:
        return 0
    removed = 0
    for d in root.iterdir():
        if d.is_symlink() or not d.is_dir() or not d.name.startswith("w"):
            continue
        try:
            fd = os.open(d / ".alive", os.O_RDWR | os.O_NOFOLLOW)
        except FileNotFoundError:
            try:
                if time.time() - d.stat().st_mtime > UNCLAIMED_AGE_S:
                    shutil.rmtree(d, ignore_errors=True)
                    removed += 1
            except OSError:
                pass
            continue
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            continue  # its worker is alive
        try:
            shutil.rmtree(d, ignore_errors=True)
            removed += 1
        finally:
            os.close(fd)
    return removed


def claim_scratch() -> Path:
    """This process's scratch folder (made on first use; see :data:`SCRATCH_PREFIX`), with
    ``tempfile.tempdir`` pointing at its ``tmp``; dead workers' folders are removed first."""
    import fcntl

    if _SCRATCH:
        _SCRATCH["users"] += 1
        return _SCRATCH["folder"]
    root = scratch_root()
    if root is not None:
        try:
            clean_leftovers(root)
        except OSError as exc:
            LOG.warning("cannot clean the sweep scratch folder %s: %s", root, exc)
    folder = Path(tempfile.mkdtemp(prefix=f"w{os.getpid()}-", dir=root))
    fd = os.open(folder / ".alive", os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o600)
    fcntl.flock(fd, fcntl.LOCK_EX)  # held until this process ends or releases it
    (folder / "tmp").mkdir(mode=0o700)
    _SCRATCH.update(folder=folder, fd=fd, users=1, tempdir=tempfile.tempdir)
    tempfile.tempdir = str(folder / "tmp")
    return folder


def release_scratch() -> None:
    """Undo one :func:`claim_scratch`; the last one removes the folder and restores ``tempfile``."""
    if not _SCRATCH:
        return
    _SCRATCH["users"] -= 1
    if _SCRATCH["users"] > 0:
        return
    tempfile.tempdir = _SCRATCH["tempdir"]
    shutil.rmtree(_SCRATCH["folder"], ignore_errors=True)
    os.close(_SCRATCH["fd"])
    _SCRATCH.clear()


try:  # the plugin base class only where Dask is installed; run_sample does not need Dask
    from distributed.diagnostics.plugin import WorkerPlugin as _WorkerPlugin
except ImportError:  # pragma: no cover
    _WorkerPlugin = object


class ShipSsps(_WorkerPlugin):
    """Carries the study's SSP bytes to every worker, also to workers that join later."""

    def __init__(self, ssps: dict[str, bytes]):
        self.ssps = dict(ssps)

    def setup(self, worker=None) -> None:
        for digest, data in self.ssps.items():
            register_ssp(digest, data)
            _SSP_USERS[digest] = _SSP_USERS.get(digest, 0) + 1
        # everything this worker writes goes into its scratch folder (see SCRATCH_PREFIX)
        folder = claim_scratch()
        if not _CACHE_ROOT:
            _CACHE_ROOT.append(folder / "ssp")

    def teardown(self, worker=None) -> None:
        for digest in self.ssps:
            _SSP_USERS[digest] = _SSP_USERS.get(digest, 1) - 1
            if _SSP_USERS[digest] > 0:
                continue  # another study on this cluster still uses it
            _SSP_USERS.pop(digest)
            _SSP_BYTES.pop(digest, None)
            _SCENARIOS.pop(digest, None)
            folder = _SSP_FOLDERS.pop(digest, None)
            if folder is not None:
                shutil.rmtree(folder, ignore_errors=True)
        if not _SSP_USERS and _SCRATCH and _SCRATCH["users"] == 1:
            _CACHE_ROOT.clear()
        release_scratch()


def _diverged(data: np.ndarray, bound: float) -> tuple[str | None, float]:
    """(why the run diverged or None, max |theta_m - theta_ref| in rad)."""
    t = data["time"]
    for name in RECORD:
        bad = ~np.isfinite(data[name])
        if bad.any():
            return f"{name} is not finite from t = {float(t[np.argmax(bad)]):g} s", math.inf
    e = np.abs(data["plant.theta_m"] - data["scenario.theta_ref"])
    i = int(np.argmax(e))
    if e[i] > bound:
        first = int(np.argmax(e > bound))
        return (f"|theta_m - theta_ref| = {float(e[first]):.4g} rad > {bound:g} rad at t = {float(t[first]):g} s "
                f"(largest {float(e[i]):.4g} rad)"), float(e[i])
    return None, float(e[i])


def run_sample(task: dict[str, Any]) -> dict[str, Any]:
    """One run: ``task`` has system, digest, sample_id, parameters ({"C.V": value}), stop_time,
    step_size, algorithm, divergence_bound.  Its metrics are those of its scenario
    (:func:`system_scenario` with the sample's ``scenario.*`` values).  A run that fails is data, not an exception: the status and reason say what
    happened.  An interrupt (KeyboardInterrupt) is not a failed run: it is raised, never caught."""
    from dmservo_orchestrator import simulate

    from .paper import scenario_metrics

    t0 = time.perf_counter()
    row: dict[str, Any] = {"system": task["system"], "sample_id": task["sample_id"], "status": OK, "reason": None,
                           "max_abs_e": math.nan, "metrics": {}}
    try:
        folder = system_folder(task["digest"])
        result = simulate(folder, parameters=task["parameters"], stop_time=task["stop_time"],
                          step_size=task["step_size"], algorithm=task["algorithm"], record=list(RECORD))
    except Exception as exc:  # noqa: BLE001 - every failure of a sample is data, not a stop
        row["status"], row["reason"] = FAILED, f"{type(exc).__name__}: {exc}"
        row["elapsed_s"] = time.perf_counter() - t0
        return row
    d = result.data
    why, row["max_abs_e"] = _diverged(d, task["divergence_bound"])
    if why is not None:
        row["status"], row["reason"] = DIVERGED, why
    run = {"time": np.asarray(d["time"], float), "theta_ref": np.asarray(d["scenario.theta_ref"], float),
           "theta_m": np.asarray(d["plant.theta_m"], float), "u": np.asarray(d["controller.u"], float),
           "T_d": np.asarray(d["scenario.T_d"], float)}
    run["e"] = run["theta_m"] - run["theta_ref"]
    try:
        # the scenario of this run: the system's own values with the sample's scenario.* on top
        scenario = dict(system_scenario(task["digest"]))
        scenario.update({k.partition(".")[2]: v for k, v in task["parameters"].items()
                         if k.partition(".")[0] == SCENARIO})
        with np.errstate(all="ignore"):
            row["metrics"] = {k: float(v) for k, v in scenario_metrics(scenario, run).items()}
    except Exception as exc:  # noqa: BLE001
        if row["status"] == OK:
            row["status"], row["reason"] = FAILED, f"metrics: {type(exc).__name__}: {exc}"
    row["elapsed_s"] = time.perf_counter() - t0
    return row


def warm_up(digests: Sequence[str]) -> float:
    """Unpack the SSPs and run each system for one base step (imports, numba's kernel): s taken."""
    from dmservo_orchestrator import simulate

    t0 = time.perf_counter()
    for d in digests:
        folder = system_folder(d)
        from dmservo_orchestrator.system import experiment_settings, open_system

        with open_system(folder) as loaded:
            _, _, step = experiment_settings(loaded.structure, None, None, None)
        simulate(folder, stop_time=10 * step, record=list(RECORD))
    return time.perf_counter() - t0


# ----------------------------------------------------------------------------------------------
# The results: part files while running, one table at the end
# ----------------------------------------------------------------------------------------------
class StudyMismatchError(ValueError):
    """The output file holds the results of another study."""


class StudyBusyError(RuntimeError):
    """Another process is writing the same output file."""


def _arrow_type(kind: str):
    import pyarrow as pa

    return {"float": pa.float64(), "int": pa.int64(), "bool": pa.bool_(), "string": pa.string()}[kind]


def table_schema(spec: StudySpec, metrics: Sequence[str]):
    """Columns: system, sample_id, the parameters, status, reason, max_abs_e, the metrics, elapsed_s."""
    import pyarrow as pa

    fields = [pa.field("system", pa.string()), pa.field("sample_id", pa.int64())]
    fields += [pa.field(name, _arrow_type(kind)) for name, kind in parameter_kinds(spec).items()]
    fields += [pa.field("status", pa.string()), pa.field("reason", pa.string()), pa.field("max_abs_e", pa.float64())]
    fields += [pa.field(m, pa.float64()) for m in metrics]
    fields += [pa.field("elapsed_s", pa.float64())]
    return pa.schema(fields)


class ResultStore:
    """The output file ``path`` (Parquet) and, while a study runs, its part files beside it."""

    def __init__(self, path: Path | str, schema, meta: dict[str, Any]):
        self.path = Path(path)
        self.parts = self.path.with_name(self.path.name + ".parts")
        self.schema = schema
        self.meta = meta
        self._seq = 0
        self._lock: tuple[int, Path] | None = None

    # -- one writer at a time ------------------------------------------------------------------
    def lock(self) -> None:
        """Take the output's lock (``.<name>.lock`` beside it; the kernel drops it when the process
        dies, so a killed study leaves no stale lock).

        :meth:`unlock` removes the lock file while it still holds the lock.  A process that opened
        the file just before may then lock the removed file, while a third one creates and locks a
        new one: two holders.  So after locking, the lock counts only if the file locked is still
        the one at the path (same device and inode); otherwise it is taken again on the new file."""
        import fcntl

        self.path.parent.mkdir(parents=True, exist_ok=True)
        lock_path = self.path.with_name(f".{self.path.name}.lock")
        while True:
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise StudyBusyError(f"{self.path} is being written by another dmservo sweep (lock {lock_path}); "
                                     "wait for it to end, or use another --output-file") from None
            mine = os.fstat(fd)
            try:
                now = os.stat(lock_path, follow_symlinks=False)
            except FileNotFoundError:
                now = None
            if now is not None and (now.st_dev, now.st_ino) == (mine.st_dev, mine.st_ino):
                break
            os.close(fd)  # we locked a file its holder has just removed: try the path's file again
        self._lock = (fd, lock_path)

    def unlock(self) -> None:
        if self._lock is not None:
            fd, lock_path = self._lock
            self._lock = None
            lock_path.unlink(missing_ok=True)  # while holding the lock: see lock()
            os.close(fd)

    # -- reading -----------------------------------------------------------------------------------
    def _stored_meta(self) -> tuple[dict | None, str]:
        """The record of the study that wrote what is there, and where it was read: ``meta.json``
        of the parts, else the output file's metadata, else the parts' own (each part carries it,
        so a deleted ``meta.json`` does not skip the check)."""
        import pyarrow.parquet as pq

        meta_file = self.parts / "meta.json"
        if meta_file.is_file():
            try:
                stored = json.loads(meta_file.read_bytes())
                if not isinstance(stored, dict):
                    raise ValueError(f"a JSON {type(stored).__name__}, not an object")
            except (ValueError, UnicodeDecodeError) as exc:
                raise StudyMismatchError(
                    f"{meta_file}: not a valid record of the study that wrote the part files beside it ({exc}); "
                    "delete it to check against the part files' own record, or use another --output-file") from None
            return stored, str(meta_file)
        if self.path.exists():
            try:
                md = pq.read_schema(self.path).metadata or {}
            except Exception as exc:  # noqa: BLE001 - pyarrow raises several types for a bad file
                raise StudyMismatchError(f"{self.path} exists and is not a Parquet file ({exc}); "
                                         "choose another --output-file") from None
            if META_KEY not in md:
                raise StudyMismatchError(f"{self.path} exists and is not a dmservo sweep table; "
                                         "choose another --output-file")
            return json.loads(md[META_KEY]), str(self.path)
        records = {}
        for f in self._part_files():
            try:
                md = pq.read_schema(f).metadata or {}
            except Exception:  # noqa: BLE001 - a corrupt part: set aside by done()
                continue
            if META_KEY in md:
                records.setdefault(md[META_KEY], f)
        if len(records) > 1:
            raise StudyMismatchError(f"{self.parts}: the part files were written by different studies "
                                     f"({', '.join(p.name for p in records.values())}); not resumed: "
                                     "delete the folder to start again, or use another --output-file")
        if records:
            (raw, f), = records.items()
            return json.loads(raw), str(f)
        if self._part_files():
            raise StudyMismatchError(f"{self.parts} holds part files but no {meta_file.name}: cannot check that they "
                                     "belong to this study; not resumed: restore the file, delete the folder to start "
                                     "again, or use another --output-file")
        return None, ""

    def check(self) -> None:
        """Refuse to resume another study's file, naming what differs."""
        stored, where = self._stored_meta()
        if stored is None:
            return
        if stored.get("format") != FORMAT:
            raise StudyMismatchError(f"{where}: format {stored.get('format')!r}, this dmservo writes {FORMAT!r}")
        diffs = []
        a, b = stored.get("identity", {}), self.meta["identity"]
        for key in sorted(set(a) | set(b)):
            if a.get(key) != b.get(key):
                diffs.append(f"{key}: {json.dumps(a.get(key))} there, {json.dumps(b.get(key))} here")
        da, db = stored.get("ssp_sha256", {}), self.meta["ssp_sha256"]
        for name in sorted(set(da) & set(db)):
            if da[name] != db[name]:
                diffs.append(f"the SSP of {name} differs (sha256 {da[name][:12]} there, {db[name][:12]} here: "
                             "rebuilt from other sources?)")
        if not diffs and stored.get("columns") != self.meta["columns"]:
            diffs.append("the table's columns differ (another version of the metrics?)")
        if diffs:
            raise StudyMismatchError(f"{self.path} holds the results of another study, not resumed:\n  "
                                     + "\n  ".join(diffs)
                                     + "\nrerun with the same options, another --output-file, or delete the file")
        if stored.get("samples", 0) > self.meta["samples"]:
            raise StudyMismatchError(f"{self.path} holds {stored['samples']} samples, this study asks for "
                                     f"{self.meta['samples']}: ask for at least {stored['samples']} (a study can be "
                                     "extended, not shrunk) or use another --output-file")

    def _part_files(self) -> list[Path]:
        return sorted(self.parts.glob("part-*.parquet")) if self.parts.is_dir() else []

    def done(self) -> set[tuple[str, int]]:
        """(system, sample_id) of every row already stored (output file and part files).  A part
        file that cannot be read whole is set aside (:meth:`set_aside`): its runs are run again."""
        import pyarrow.parquet as pq

        keys: set[tuple[str, int]] = set()
        if self.path.exists():
            t = pq.read_table(self.path, columns=["system", "sample_id"])
            keys.update(zip(t.column("system").to_pylist(), t.column("sample_id").to_pylist()))
        for f in self._part_files():
            try:
                t = pq.read_table(f).cast(self.schema)
            except Exception as exc:  # noqa: BLE001 - pyarrow raises several types for a bad file
                self.set_aside(f, exc)
                continue
            keys.update(zip(t.column("system").to_pylist(), t.column("sample_id").to_pylist()))
        return keys

    def set_aside(self, part: Path, why: BaseException) -> Path:
        """Move an unreadable part file out of the way (``<output>.parts-corrupt/``), say so."""
        aside = self.path.with_name(self.path.name + ".parts-corrupt")
        aside.mkdir(exist_ok=True)
        dest = aside / part.name
        n = 1
        while dest.exists():
            n += 1
            dest = aside / f"{part.stem}.{n}{part.suffix}"
        os.replace(part, dest)
        LOG.warning("%s cannot be read (%s: %s): set aside as %s; its runs are run again",
                    part, type(why).__name__, str(why)[:200], dest)
        return dest

    # -- writing -----------------------------------------------------------------------------------
    def start(self) -> None:
        self.parts.mkdir(parents=True, exist_ok=True)
        for stale in self.parts.glob(".*.tmp"):
            stale.unlink(missing_ok=True)
        _write_atomic(self.parts / "meta.json", json.dumps(self.meta, indent=1).encode())
        existing = [int(p.stem.split("-")[1]) for p in self._part_files()]
        self._seq = max(existing, default=0)

    def append(self, rows: Sequence[dict[str, Any]]) -> None:
        """Write ``rows`` (flat dicts, one per run) as one more part file, atomically."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        if not rows:
            return
        # each part carries the study's record, so that the check on resuming survives a lost meta.json
        table = pa.Table.from_pylist(list(rows), schema=self.schema).replace_schema_metadata(
            {META_KEY: json.dumps(self.meta).encode()})
        self._seq += 1
        final = self.parts / f"part-{self._seq:06d}.parquet"
        tmp = self.parts / f".{final.name}.{os.getpid()}.tmp"
        try:
            pq.write_table(table, tmp)
            with open(tmp, "rb") as f:  # on disk before it has its name: a crash leaves no empty part
                os.fsync(f.fileno())
            os.replace(tmp, final)
        finally:
            tmp.unlink(missing_ok=True)

    def consolidate(self, system_order: Sequence[str]):
        """Merge the output file and the parts into the output file (one row per key, sorted by
        system then sample id), atomically; remove the parts.  Returns the table."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        tables = [pq.read_table(self.path).cast(self.schema)] if self.path.exists() else []
        for f in self._part_files():
            try:
                tables.append(pq.read_table(f).cast(self.schema))
            except Exception as exc:  # noqa: BLE001 - damaged since done() read it: its runs are left to redo
                self.set_aside(f, exc)
        table = pa.concat_tables(tables) if tables else self.schema.empty_table()
        systems = table.column("system").to_pylist()
        ids = table.column("sample_id").to_pylist()
        rank = {s: i for i, s in enumerate(system_order)}
        first: dict[tuple[str, int], int] = {}
        for i, key in enumerate(zip(systems, ids)):
            first.setdefault(key, i)
        order = sorted(first.items(), key=lambda kv: (rank.get(kv[0][0], len(rank)), kv[0][0], kv[0][1]))
        table = table.take(pa.array([i for _, i in order], type=pa.int64()))
        table = table.replace_schema_metadata({META_KEY: json.dumps(self.meta).encode()})
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        try:
            pq.write_table(table, tmp)
            os.replace(tmp, self.path)
        finally:
            tmp.unlink(missing_ok=True)
        shutil.rmtree(self.parts, ignore_errors=True)
        return table


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def flat_row(result: dict[str, Any], parameters: dict[str, Any]) -> dict[str, Any]:
    """A worker's result plus the sample's parameter values, as one table row."""
    row = {"system": result["system"], "sample_id": result["sample_id"], **parameters,
           "status": result["status"], "reason": result["reason"], "max_abs_e": result.get("max_abs_e", math.nan),
           "elapsed_s": result.get("elapsed_s", math.nan)}
    row.update(result.get("metrics") or {})
    return row


# ----------------------------------------------------------------------------------------------
# Running a study
# ----------------------------------------------------------------------------------------------
@dataclass
class StudyOutcome:
    """What :func:`run_study` did; ``table`` is the whole output table (pyarrow.Table)."""

    table: Any
    output_file: Path
    ran: int
    skipped: int
    wall_time: float
    workers: int
    summary: dict
    plot_file: Path | None = None
    summary_file: Path | None = None
    interrupted: bool = False


def default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


#: how long a study waits for a cluster with no worker to get one, s
WAIT_FOR_WORKERS_S = 60.0
#: how long the connection to ``--scheduler`` may take, s
CONNECT_TIMEOUT_S = 20.0


def scheduler_problem(address: str) -> str | None:
    """Why ``address`` cannot be a Dask scheduler's address (found at once, without connecting:
    no port, an unknown host), or None."""
    from distributed.comm import resolve_address

    try:
        resolve_address(address)
    except ValueError as exc:
        return f"not a scheduler address ({exc}); expected e.g. tcp://host:8786"
    except OSError as exc:  # socket.gaierror: the host is unknown
        return f"cannot resolve its host ({exc.strerror or exc}); expected e.g. tcp://host:8786"
    return None


def start_client(workers: int | None = None, scheduler: str | None = None):
    """(client, cluster): a client of the cluster at ``scheduler``, else of a new LocalCluster
    with ``workers`` worker processes of one thread each (cluster None when not ours).  The client
    is not made the process's default, so that a caller's own client stays the default."""
    from dask.distributed import Client, LocalCluster

    if scheduler:
        why = scheduler_problem(scheduler)
        if why:
            raise RuntimeError(f"--scheduler {scheduler}: {why}")
        try:
            return Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S:g}s", set_as_default=False), None
        except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError and distributed's own kinds
            raise RuntimeError(f"--scheduler {scheduler}: cannot connect within {CONNECT_TIMEOUT_S:g} s: "
                               f"{type(exc).__name__}: {exc}") from None
    why = workers_problem(workers) if workers is not None else None
    if why:
        raise ValueError(f"--workers {workers!r}: {why}")
    n = workers or default_workers()
    # The worker processes are started with SIGINT ignored (they inherit it): a Ctrl-C at the
    # terminal reaches the whole process group, and the interrupt is the client's to handle (it
    # stores what is done and closes the cluster); workers killed by it would only print
    # tracebacks and could be restarted mid-shutdown.
    import signal
    import threading

    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                               silence_logs=logging.ERROR)
    finally:
        if main:
            signal.signal(signal.SIGINT, previous)
    return Client(cluster, set_as_default=False), cluster


def check_workers(client, where: str) -> int:
    """The number of worker threads, once there is at least one (waits up to
    :data:`WAIT_FOR_WORKERS_S`), each with this dmservo importable.  RuntimeError saying what is
    missing otherwise: without it a study would wait for ever or fail in every task."""
    import importlib.metadata
    import importlib.util

    if not client.nthreads():
        try:
            client.wait_for_workers(1, timeout=WAIT_FOR_WORKERS_S)
        except Exception:  # noqa: BLE001 - TimeoutError (distributed's or asyncio's)
            raise RuntimeError(f"the Dask cluster{where} has no worker (waited {WAIT_FOR_WORKERS_S:g} s); start "
                               "workers for it (dask worker ADDRESS) or use local ones (--workers N)") from None
    # the probes are importlib's own functions, so that they unpickle on a worker without dmservo
    found = client.run(importlib.util.find_spec, "dmservo", on_error="return")
    missing = sorted(w for w, spec in found.items() if spec is None or isinstance(spec, BaseException))
    other = []
    try:
        mine = importlib.metadata.version("dmservo")
    except importlib.metadata.PackageNotFoundError:  # run from a checkout: no version to compare
        mine = None
    if mine is not None and len(missing) < len(found):
        versions = client.run(importlib.metadata.version, "dmservo", workers=[w for w in found if w not in missing],
                              on_error="return")
        other = sorted(f"{w} ({v})" for w, v in versions.items() if not isinstance(v, BaseException) and v != mine)
    if missing or other:
        raise RuntimeError("dmservo must be installed on every Dask worker, in the same version as here"
                           + (f" ({mine})" if mine else "") + ": " + "; ".join(
                               ([f"not installed on {', '.join(missing)}"] if missing else [])
                               + ([f"another version on {', '.join(other)}"] if other else [])))
    return sum(client.nthreads().values())


def run_study(spec: StudySpec, output_file: Path | str, *, workers: int | None = None, scheduler: str | None = None,
              client=None, build_dir: Path | str = "build", progress: bool = True, plot_file: Path | str | None = None,
              plot: bool = True, log: Callable[[str], None] = print,
              on_batch: Callable[[int], None] | None = None) -> StudyOutcome:
    """Run (or resume) the study; write the table, the summary JSON and the plot; return the outcome.

    ``client``: an existing ``dask.distributed.Client`` (else one is started: ``scheduler``'s
    cluster or a LocalCluster of ``workers`` processes, closed afterwards).  ``plot_file``
    defaults to the output file with ``.png``; the summary goes to ``<stem>.summary.json``.
    ``on_batch(n_written)`` is called after each batch is stored (tests use it).
    """
    t_start = time.perf_counter()
    output_file = Path(output_file)
    # what the options say is checked before anything is built, opened or started
    if client is None and not scheduler and workers is not None and workers_problem(workers):
        raise StudySpecError([f"--workers {workers!r}: {workers_problem(workers)}"])
    if client is None and scheduler and scheduler_problem(scheduler):
        raise StudySpecError([f"--scheduler {scheduler}: {scheduler_problem(scheduler)}"])
    systems = resolve_systems(spec.systems, build_dir)
    scenarios = preflight(spec, systems)
    table_rows = Design(spec)
    by_system = {s.name: metric_names(scenario_kinds(spec, scenarios[s.name])) for s in systems}
    metrics: list[str] = []
    for names in by_system.values():
        metrics += [m for m in names if m not in metrics]
    schema = table_schema(spec, metrics)
    meta = {"format": FORMAT, "identity": spec.identity(), "samples": spec.samples,
            "ssp_sha256": {s.name: s.digest for s in systems}, "columns": schema.names}
    meta["fingerprint"] = hashlib.sha256(identity_json({k: meta[k] for k in ("identity", "ssp_sha256", "columns")})
                                         .encode()).hexdigest()
    store = ResultStore(output_file, schema, meta)
    store.lock()
    try:
        store.check()
        done = store.done()
        names = {s.name for s in systems}
        skipped = sum(1 for name, i in done if name in names and 0 <= i < spec.n_ids)
        n_todo = spec.n_ids * len(systems) - skipped
        # generated as the runs are submitted: a large study is never listed whole
        todo = ((s, i) for i in range(spec.n_ids) for s in systems if (s.name, i) not in done)
        log(f"study: {len(systems)} system{'s' if len(systems) != 1 else ''} ({', '.join(s.name for s in systems)}) x "
            f"{spec.n_ids} sample ids = {spec.n_ids * len(systems)} runs, seed {spec.seed}"
            + (f"; {skipped} already in {output_file}, {n_todo} to run" if skipped else ""))
        store.start()
        ran, interrupted, n_workers = 0, False, 0
        if n_todo:
            own_client = client is None
            cluster = None
            if own_client:
                if scheduler and workers:
                    log(f"--workers {workers} is ignored with --scheduler: the cluster has its own workers")
                client, cluster = start_client(workers, scheduler)
            plugin_name = f"dmservo-sweep-{uuid.uuid4().hex[:12]}"
            futures: dict = {}
            try:
                where = f" at {scheduler}" if scheduler else ""
                n_threads = check_workers(client, where)
                client.register_plugin(ShipSsps({s.digest: s.data for s in systems}), name=plugin_name)
                n_workers = len(client.nthreads())
                log(f"running on {n_workers} Dask worker{'s' if n_workers != 1 else ''}"
                    + (where or " (local processes)"))
                settings = {"stop_time": spec.stop_time, "step_size": spec.step_size, "algorithm": spec.algorithm,
                            "divergence_bound": float(spec.divergence_bound)}
                tasks = ({"system": system.name, "digest": system.digest, "sample_id": i, "parameters": table_rows[i],
                          **settings} for system, i in todo)
                ran, interrupted = _execute(client, tasks, n_todo, table_rows, store, progress, on_batch, futures,
                                            window=max(MIN_IN_FLIGHT, IN_FLIGHT_PER_THREAD * n_threads))
            finally:
                if futures:  # left over after an interruption: one message for all
                    try:
                        client.cancel(list(futures))
                    except Exception:  # noqa: BLE001 - best effort: the cluster may be gone
                        pass
                futures.clear()
                try:
                    client.unregister_worker_plugin(plugin_name)
                except Exception:  # noqa: BLE001 - best effort: the cluster may be gone
                    pass
                if own_client:
                    client.close()
                    if cluster is not None:
                        cluster.close()
                        # our workers are gone: whatever a killed one left on this machine goes too
                        try:
                            clean_leftovers()
                        except OSError as exc:
                            LOG.warning("cannot clean the sweep workers' scratch folders: %s", exc)
        table = store.consolidate([s.name for s in systems])
    finally:
        store.unlock()
    wall = time.perf_counter() - t_start
    summary = summarize(table, by_system)
    summary.update({"runs_this_time": ran, "skipped": skipped, "wall_time_s": wall, "workers": n_workers,
                    "spec": spec.identity(), "samples": spec.samples, "output_file": str(output_file)})
    summary_file = output_file.with_name(output_file.stem + ".summary.json")
    _write_atomic(summary_file, (json.dumps(jsonable(summary), indent=1) + "\n").encode())
    plot_path = None
    if plot and table.num_rows:
        # plot_study returns None when no metric has a finite value in an ok run: nothing drawn
        plot_path = plot_study(table, [s.name for s in systems], Path(plot_file) if plot_file
                               else output_file.with_suffix(".png"), title=_title(spec))
    log(format_summary(summary))
    if plot and table.num_rows and plot_path is None:
        log("no plot: no run is ok with a finite metric")
    log(f"table: {output_file} ({table.num_rows} rows); summary: {summary_file}"
        + (f"; plot: {plot_path}" if plot_path else ""))
    if interrupted:
        log(f"interrupted: {table.num_rows} of {spec.n_ids * len(systems)} runs stored; rerun the same command to resume")
    return StudyOutcome(table, output_file, ran, skipped, wall, n_workers, summary, plot_path, summary_file, interrupted)


#: runs submitted ahead of the results, per worker thread (and at least MIN_IN_FLIGHT): enough to
#: keep every worker busy, while a study of a million runs is not handed to Dask at once
IN_FLIGHT_PER_THREAD = 4
MIN_IN_FLIGHT = 32
#: the status of a run interrupted in its worker: no result, never stored (resuming runs it)
INTERRUPTED = "interrupted"


def run_task(task: dict[str, Any]) -> dict[str, Any]:
    """The Dask task of one run: :func:`run_sample`, with an interrupt in the worker reported as
    such (raised, it would kill the worker and, after 3 deaths, come back as a failed run)."""
    try:
        return run_sample(task)
    except KeyboardInterrupt:
        return {"system": task["system"], "sample_id": task["sample_id"], "status": INTERRUPTED,
                "reason": "interrupted in its worker"}


def _execute(client, tasks, n_todo, table_rows, store, progress, on_batch, futures, window) -> tuple[int, bool]:
    """Submit ``tasks`` (at most ``window`` in flight), store each batch of results as it comes.
    Returns (runs stored, interrupted)."""
    import itertools

    from dask.distributed import as_completed

    def submit(k: int) -> list:
        new = []
        for task in itertools.islice(tasks, k):
            key = (task["system"], task["sample_id"])
            fut = client.submit(run_task, task, pure=False,
                                key=f"dmservo-sample-{key[0]}-{key[1]}-{uuid.uuid4().hex[:8]}")
            futures[fut] = key
            new.append(fut)
        return new

    bar = _progress_bar(n_todo, progress)
    written: set[tuple[str, int]] = set()
    bad = 0
    interrupted = False
    try:
        pending = as_completed(submit(window), loop=client.loop)
        # Results are fetched per batch with one gather (as_completed(with_results=True) fetches
        # each future on its own; it was seen to hang with many quick tasks under heavy load).
        for batch in pending.batches():
            finished = [f for f in batch if f.status == "finished"]
            results = dict(zip(finished, client.gather(finished))) if finished else {}
            rows = []
            for fut in batch:
                key = futures.pop(fut, None)
                if key is None or key in written:
                    continue  # counted once, whatever Dask does
                if fut in results:
                    result = results[fut]
                else:  # the task itself failed: the worker died 3 times running it (KilledWorker), ...
                    exc = fut.exception()
                    if not isinstance(exc, Exception):  # KeyboardInterrupt, SystemExit: no result
                        result = {"status": INTERRUPTED}
                    else:
                        result = {"system": key[0], "sample_id": key[1], "status": FAILED,
                                  "reason": f"{type(exc).__name__}: {exc}"}
                if result["status"] == INTERRUPTED:
                    interrupted = True  # not stored: resuming runs it again
                    continue
                written.add(key)
                bad += result["status"] != OK
                rows.append(flat_row(result, table_rows[key[1]]))
            store.append(rows)
            if bar is not None:
                bar.update(len(rows))
                bar.set_postfix_str(f"not ok {bad}", refresh=False)
            if on_batch is not None:
                on_batch(len(written))
            if interrupted:
                break
            for fut in submit(len(batch)):
                pending.add(fut)
    except KeyboardInterrupt:
        return len(written), True
    finally:
        if bar is not None:
            bar.close()
    return len(written), interrupted


def _progress_bar(total: int, enabled: bool):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency; without it no bar
        return None
    return tqdm(total=total, unit="run", desc="sweep", file=sys.stderr, dynamic_ncols=True)


# ----------------------------------------------------------------------------------------------
# Summary and plots
# ----------------------------------------------------------------------------------------------
def summarize(table, metrics: dict[str, Sequence[str]]) -> dict:
    """Per system of ``metrics`` ({system: its metric columns}): runs, counts per status, success
    rate, the commonest reasons of the runs not ok, and per metric the number of finite values,
    the median and the 95th percentile over the ok runs."""
    # column by column as numpy arrays (a table of a million rows as Python objects would take GBs)
    system = _strings(table, "system")
    status = _strings(table, "status")
    reason = _strings(table, "reason")
    out = {"systems": {}}
    for name, names in metrics.items():
        mine = system == name
        counts = {s: int(np.count_nonzero(mine & (status == s))) for s in STATUSES}
        runs = int(np.count_nonzero(mine))
        why, n = np.unique(reason[mine & (status != OK)].astype(str), return_counts=True)
        reasons = {str(w): int(k) for w, k in sorted(zip(why, n), key=lambda wk: -wk[1])[:5]}
        ok = mine & (status == OK)
        per_metric = {}
        for m in names:
            values = _floats(table, m)[ok]
            values = values[np.isfinite(values)]
            per_metric[m] = {"n": int(len(values)),
                             "median": float(np.median(values)) if len(values) else math.nan,
                             "p95": float(np.percentile(values, 95)) if len(values) else math.nan}
        out["systems"][name] = {
            "runs": runs, **counts, "success_rate": counts[OK] / runs if runs else math.nan,
            "reasons": reasons, "metrics": per_metric,
        }
    return out


def _strings(table, name: str) -> np.ndarray:
    """A string column as a numpy object array (None where null)."""
    return np.array(table.column(name).to_pylist(), dtype=object)


def _floats(table, name: str) -> np.ndarray:
    """A float column as a numpy array, nan where null (or where the table has no such column)."""
    if name not in table.column_names:
        return np.full(table.num_rows, math.nan)
    return np.asarray(table.column(name).to_numpy(zero_copy_only=False), dtype=float)


def _g(x: float) -> str:
    return "nan" if x is None or not math.isfinite(x) else f"{x:.4g}"


def format_summary(summary: dict) -> str:
    """The summary as the plain-text tables ``dmservo sweep`` prints."""
    lines = []
    runs = summary.get("runs_this_time")
    if runs is not None:
        wall = summary.get("wall_time_s", math.nan)
        lines.append(f"ran {runs} run{'s' if runs != 1 else ''} in {wall:.1f} s on {summary.get('workers', 0)} worker"
                     f"{'s' if summary.get('workers', 0) != 1 else ''}"
                     + (f" ({runs / wall:.2f} runs/s overall)" if runs and wall > 0 else "")
                     + (f"; {summary['skipped']} taken from the earlier run" if summary.get("skipped") else ""))
    lines += ["", f"{'system':<14}{'runs':>6}{'ok':>6}{'failed':>8}{'diverged':>10}{'success':>10}"]
    for name, s in summary["systems"].items():
        lines.append(f"{name:<14}{s['runs']:>6}{s['ok']:>6}{s['failed']:>8}{s['diverged']:>10}"
                     f"{100 * s['success_rate']:>9.1f}%")
    for name, s in summary["systems"].items():
        for reason, n in s["reasons"].items():
            lines.append(f"  {name}: {n} x {reason}")
    names = list(summary["systems"])
    metrics: list[str] = []
    for v in summary["systems"].values():
        metrics += [m for m in v["metrics"] if m not in metrics]
    head = f"{'metric, ok runs':<36}" + "".join(f"{n + ' median':>20}{'p95':>10}" for n in names)
    lines += ["", head]
    for m in metrics:
        cells = []
        for n in names:
            v = summary["systems"][n]["metrics"].get(m)
            cells.append(f"{'-':>20}{'-':>10}" if v is None else f"{_g(v['median']):>20}{_g(v['p95']):>10}")
        lines.append(f"{m + ' (' + _UNITS.get(m, '') + ')':<36}" + "".join(cells))
    return "\n".join(lines)


_UNITS = {"rms_error_before": "rad", "rms_error_after": "rad", "max_error_disturbance_second": "rad",
          "max_error_before": "rad", "max_error_after": "rad", "settling_time": "s", "rise_time": "s",
          "recovery_time": "s", "overshoot": "%", "disturbance_deviation": "rad", "steady_state_error": "rad",
          "u_max_abs": "V", "u_rms": "V"}


def _title(spec: StudySpec) -> str:
    varied = ", ".join(f"{v.name} ~ {v.distribution.text()}" for v in spec.vary)
    grid = ", ".join(f"{g.name} in {{{','.join(map(str, g.values))}}}" for g in spec.grid)
    return f"{spec.samples} samples, seed {spec.seed}" + (f"; {varied}" if varied else "") + (f"; {grid}" if grid else "")


def plot_study(table, systems: Sequence[str], path: Path | str, metrics: Sequence[str] = PLOT_METRICS,
               title: str = "") -> Path | None:
    """Box plots (with the runs as dots) of ``metrics`` per system, ok runs only; one panel per
    metric that has data.  PNG; returns the path, or None when no metric has data."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    system = _strings(table, "system")
    ok = _strings(table, "status") == OK
    panels = []
    for m in metrics:
        if m not in table.column_names:
            continue
        column = _floats(table, m)
        data = {}
        for name in systems:
            v = column[ok & (system == name)]
            v = v[np.isfinite(v)]
            if len(v):
                data[name] = v
        if data:
            panels.append((m, data))
    if not panels:
        return None
    n = len(panels)
    ncols = min(n, 3)
    nrows = math.ceil(n / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.6 * ncols, 3.3 * nrows + 0.4), squeeze=False,
                             layout="constrained")
    rng = np.random.default_rng(0)  # jitter of the dots only
    for ax, (m, data) in zip(axes.flat, panels):
        names = list(data)
        ax.boxplot([data[k] for k in names], showfliers=False, widths=0.5)
        ax.set_xticks(range(1, len(names) + 1), [f"{k}\n(n = {len(data[k])})" for k in names], fontsize=8)
        for j, k in enumerate(names, 1):
            ax.plot(j + rng.uniform(-0.15, 0.15, len(data[k])), data[k], ".", ms=3, alpha=0.45, color=f"C{j - 1}")
        ax.set_title(f"{m} ({_UNITS.get(m, '')})", fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    if title:
        import textwrap

        fig.suptitle(textwrap.fill(title, width=62 * ncols), fontsize=8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, path)
    return path

