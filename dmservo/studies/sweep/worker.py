"""The worker side of a study: the SSPs shipped to every Dask worker (:class:`ShipSsps`), each
worker's scratch folder, and one run (:func:`run_sample`, :func:`run_task`).

Dask imports these functions on the workers by this module's path (``dmservo.studies.sweep.worker``):
the workers need this package installed, in the same version as the client.
"""
from __future__ import annotations

import atexit
import hashlib
import logging
import math
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from dmservo.studies.sweep.systems import (
    DIVERGED,
    ENDED,
    FAILED,
    INTERRUPTED,
    OK,
    RECORD,
    SCENARIO,
    saturated_from_command,
    scenario_metrics,
    scenario_values,
)

LOG = logging.getLogger(__name__)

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
    from orchestrator.archive import safe_extract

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
        from orchestrator.system import open_system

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
    from fmus.common import cachedir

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
        if d.is_symlink() or not d.is_dir():
            continue
        if d.name.startswith(".w"):  # being made by claim_scratch, or its maker crashed: by age
            try:
                if time.time() - d.stat().st_mtime > UNCLAIMED_AGE_S:
                    shutil.rmtree(d, ignore_errors=True)
                    removed += 1
            except OSError:
                pass
            continue
        if not d.name.startswith("w"):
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
    # made under a hidden name and renamed once its .alive is locked: another worker's
    # clean_leftovers could otherwise lock the new .alive first and remove the folder being made
    staging = Path(tempfile.mkdtemp(prefix=f".w{os.getpid()}-", dir=root))
    fd = os.open(staging / ".alive", os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o600)
    fcntl.flock(fd, fcntl.LOCK_EX)  # held until this process ends or releases it
    (staging / "tmp").mkdir(mode=0o700)
    folder = staging.with_name(staging.name[1:])
    os.rename(staging, folder)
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
    (:func:`system_scenario` with the sample's ``scenario.*`` values).  A run that fails is data,
    not an exception: the status and reason say what happened.  An interrupt (KeyboardInterrupt)
    is not a failed run: it is raised, never caught."""
    from orchestrator import simulate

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
    elif result.end is not None:  # an FMU ended the run early: the metrics cover [start, end]
        row["status"], row["reason"] = ENDED, str(result.end)
    run = {"time": np.asarray(d["time"], float), "theta_ref": np.asarray(d["scenario.theta_ref"], float),
           "theta_m": np.asarray(d["plant.theta_m"], float), "u": np.asarray(d["controller.u"], float),
           "T_d": np.asarray(d["scenario.T_d"], float)}
    run["e"] = run["theta_m"] - run["theta_ref"]
    run["saturated"] = saturated_from_command(run["u"])  # for the limit-cycle columns, any controller FMU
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
    """Unpack the SSPs and run each system for one base step (imports, the compiled models): s taken."""
    from orchestrator import simulate

    t0 = time.perf_counter()
    for d in digests:
        folder = system_folder(d)
        from orchestrator.system import experiment_settings, open_system

        with open_system(folder) as loaded:
            _, _, step = experiment_settings(loaded.structure, None, None, None)
        simulate(folder, stop_time=10 * step, record=list(RECORD))
    return time.perf_counter() - t0



def run_task(task: dict[str, Any]) -> dict[str, Any]:
    """The Dask task of one run: :func:`run_sample`, with an interrupt in the worker reported as
    such (raised, it would kill the worker and, after 3 deaths, come back as a failed run)."""
    try:
        return run_sample(task)
    except KeyboardInterrupt:
        return {"system": task["system"], "sample_id": task["sample_id"], "status": INTERRUPTED,
                "reason": "interrupted in its worker"}

