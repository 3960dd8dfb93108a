"""Running a study on Dask: the client and its cluster, the check that every worker can run the
tasks, submitting the runs a window at a time and storing each batch of results
(:func:`run_study`)."""
from __future__ import annotations

import hashlib
import json
import logging
import os
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from dmservo.fileio import jsonable, write_atomic
from dmservo.studies.claim_shares import paired_metrics, plot_paired
from dmservo.studies.sweep.report import PLOT_METRICS, format_summary, plot_study, study_title, summarize
from dmservo.studies.sweep.spec import Design, StudySpec, StudySpecError, applied, identity_json, workers_problem
from dmservo.studies.sweep.store import FORMAT, ResultStore, flat_row, table_schema
from dmservo.studies.sweep.systems import FAILED, INTERRUPTED, OK, metric_names, preflight, resolve_systems, scaled_nominals, scenario_kinds
from dmservo.studies.sweep.worker import ShipSsps, clean_leftovers, run_task
from orchestrator.fileio import inputs_problem

LOG = logging.getLogger(__name__)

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
    #: the signal that stopped the runs (SIGTERM, SIGHUP, SIGQUIT), None for Ctrl-C or none
    signal: int | None = None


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
    from dask.distributed import Client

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
    cluster = _local_cluster(workers or default_workers())
    try:
        return Client(cluster, set_as_default=False), cluster
    except BaseException:
        cluster.close()
        raise


#: the signals a terminal sends to its whole process group (Ctrl-C, a closed terminal, Ctrl-\)
_GROUP_SIGNALS = ("SIGINT", "SIGHUP", "SIGQUIT")


def _local_cluster(n: int):
    """A LocalCluster of ``n`` worker processes of one thread each, started from a thread of its
    own that blocks the terminal's signals (:data:`_GROUP_SIGNALS`).

    The worker processes inherit that thread's signal mask, so those signals, which reach the
    whole process group, are the client's to handle (it stores what is done and closes the
    cluster): workers killed by them would only print tracebacks and be restarted mid-shutdown.
    The main thread meanwhile waits with every signal deliverable, so a Ctrl-C while the cluster
    starts stops the study at once.  (Ignoring SIGINT while the cluster started, as before, made
    Ctrl-C do nothing for as long as that took.)  A cluster that was being started when the
    interrupt came is closed once it is up."""
    import signal
    import threading

    from dask.distributed import LocalCluster

    made: dict = {}
    # multiprocessing's resource tracker, started on first use, unblocks SIGINT in the thread that
    # starts it (resource_tracker.ensure_running): started here, it is running before the mask is set
    from multiprocessing import resource_tracker

    resource_tracker.ensure_running()

    def start() -> None:
        if hasattr(signal, "pthread_sigmask"):
            signal.pthread_sigmask(signal.SIG_BLOCK, [getattr(signal, name) for name in _GROUP_SIGNALS])
        try:
            made["cluster"] = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                                           silence_logs=logging.ERROR)
        except BaseException as exc:  # noqa: BLE001 - handed to the main thread
            made["error"] = exc

    starter = threading.Thread(target=start, name="dmservo-sweep-cluster", daemon=True)
    starter.start()
    try:
        while starter.is_alive():
            starter.join(0.1)
    except BaseException:
        # interrupted while the workers start: let them come up, then close them (a second
        # interrupt gives up waiting; the workers end when this process does)
        starter.join()
        if "cluster" in made:
            made["cluster"].close()
        raise
    if "error" in made:
        raise made["error"]
    return made["cluster"]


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
    plot_path = Path(plot_file) if plot_file else output_file.with_suffix(".png")
    summary_file = output_file.with_name(output_file.stem + ".summary.json")
    # what the options say is checked before anything is built, opened or started
    why = output_names_problem(output_file, plot_path if plot else None)
    if why:
        raise StudySpecError([why])
    if client is None and not scheduler and workers is not None and workers_problem(workers):
        raise StudySpecError([f"--workers {workers!r}: {workers_problem(workers)}"])
    if client is None and scheduler and scheduler_problem(scheduler):
        raise StudySpecError([f"--scheduler {scheduler}: {scheduler_problem(scheduler)}"])
    systems = resolve_systems(spec.systems, build_dir)
    why = inputs_problem({"--output-file": output_file, "--plot-file": plot_path if plot else None,
                          "the summary file": summary_file}, {f"--system {s.name}": s.path for s in systems})
    if why:
        raise StudySpecError([why])
    scenarios = preflight(spec, systems)
    table_rows = Design(spec)
    nominals = scaled_nominals(spec, systems)

    def run_values(system: str, i: int) -> dict:
        """What run i of ``system`` sets (a scale's factor turned into its parameters' values)."""
        return applied(spec, table_rows[i], nominals[system])

    def row_values(system: str, i: int) -> dict:
        """The table row's parameter columns: the design's, and the values a scale set."""
        values = table_rows[i]
        if spec.scaled:
            values.update({k: v for k, v in run_values(system, i).items() if k in spec.scaled})
        return values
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
        stopped_by: list[int] = []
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
                tasks = ({"system": system.name, "digest": system.digest, "sample_id": i,
                          "parameters": run_values(system.name, i), **settings} for system, i in todo)
                ran, interrupted = _execute(client, tasks, n_todo, row_values, store, progress, on_batch, futures,
                                            window=max(MIN_IN_FLIGHT, IN_FLIGHT_PER_THREAD * n_threads),
                                            stopped_by=stopped_by)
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
    summary["paired"] = paired_metrics(table)  # ACAC against FACAC plant by plant, where the study has both
    summary.update({"runs_this_time": ran, "skipped": skipped, "wall_time_s": wall, "workers": n_workers,
                    "spec": spec.identity(), "samples": spec.samples, "output_file": str(output_file)})
    write_atomic(summary_file, json.dumps(jsonable(summary), indent=1) + "\n", "summary file")
    plotted = None
    if plot and table.num_rows:
        # plot_study returns None when no plotted metric has a finite value in an ok run: nothing drawn
        plotted = plot_study(table, [s.name for s in systems], plot_path, title=study_title(spec))
        if summary["paired"]:
            paired_path = plot_paired(table, Path(plotted or plot_path).with_suffix(".paired.png"),
                                      title=study_title(spec))
            if paired_path:
                summary["paired_plot"] = str(paired_path)
    log(format_summary(summary))
    if plot and table.num_rows and plotted is None:
        log(no_plot_reason(table, metrics))
    plot_path = plotted
    log(f"table: {output_file} ({table.num_rows} rows); summary: {summary_file}"
        + (f"; plot: {plot_path}" if plot_path else "")
        + (f"; paired plot: {summary['paired_plot']}" if summary.get("paired_plot") else ""))
    if interrupted:
        how = f"stopped by {signal_name(stopped_by[0])}" if stopped_by else "interrupted"
        log(f"{how}: {table.num_rows} of {spec.n_ids * len(systems)} runs stored; rerun the same command to resume")
    return StudyOutcome(table, output_file, ran, skipped, wall, n_workers, summary, plot_path, summary_file, interrupted,
                        stopped_by[0] if stopped_by else None)


def no_plot_reason(table, metrics) -> str:
    """Why :func:`plot_study` drew nothing for ``table`` (a study's table with ``metrics``): no run
    is ok, or none of the metrics it plots (:data:`PLOT_METRICS`) has a finite value in one (others,
    such as u_rms, may)."""
    if OK not in table.column("status").to_pylist():
        return "no plot: no run is ok"
    shown = [m for m in PLOT_METRICS if m in metrics]
    return (f"no plot: none of the plotted metrics ({', '.join(shown) or 'none is in this study'}) has a finite value "
            "in an ok run")


def output_names_problem(output_file: Path, plot_file: Path | None) -> str | None:
    """Why the study's file names cannot hold what is written to them, or None: the table is
    Parquet (a ``.csv`` name would hold Parquet, a ``.png`` one be overwritten by the plot), the
    plot PNG."""
    if output_file.suffix.lower() not in (".parquet", ".pq"):
        return (f"--output-file {output_file}: the study's table is a Parquet file: give a name ending in .parquet "
                "or .pq")
    if plot_file is not None and plot_file.suffix.lower() != ".png":
        return f"--plot-file {plot_file}: the box plots are a PNG image: give a name ending in .png"
    return None


def signal_name(signum: int) -> str:
    import signal

    return signal.Signals(signum).name


#: runs submitted ahead of the results, per worker thread (and at least MIN_IN_FLIGHT): enough to
#: keep every worker busy, while a study of a million runs is not handed to Dask at once
IN_FLIGHT_PER_THREAD = 4
MIN_IN_FLIGHT = 32


def _execute(client, tasks, n_todo, row_values, store, progress, on_batch, futures, window,
             stopped_by: list | None = None) -> tuple[int, bool]:
    """Submit ``tasks`` (at most ``window`` in flight), store each batch of results as it comes.
    Returns (runs stored, interrupted); ``stopped_by`` gets the signal that stopped it, if not Ctrl-C."""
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
    ctrl_c = _CtrlC()
    try:
        ctrl_c.arm()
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
                rows.append(flat_row(result, row_values(*key)))
            store.append(rows)
            if bar is not None:
                bar.update(len(rows))
                bar.set_postfix_str(f"not ok {bad}", refresh=False)
            if on_batch is not None:
                on_batch(len(written))
            if interrupted or ctrl_c.pressed:
                interrupted = True
                break
            for fut in submit(len(batch)):
                pending.add(fut)
    except KeyboardInterrupt:
        return len(written), True
    finally:
        ctrl_c.disarm()
        if stopped_by is not None and ctrl_c.signum is not None:
            stopped_by.append(ctrl_c.signum)
        if bar is not None:
            bar.close()
    return len(written), interrupted


class _CtrlC:
    """Ctrl-C during the study: raises KeyboardInterrupt at once, as Python's own handler does,
    and remembers it.  Python drops an exception raised inside a finalizer (seen: a Dask
    ``Future.__del__`` took the KeyboardInterrupt, printed "Exception ignored" and the study ran
    to its end); the loop then stops at the next batch because :attr:`pressed` is set.
    SIGTERM, SIGHUP and SIGQUIT stop the runs the same way (what is done is stored, the cluster
    closed, its workers' files removed); :attr:`signum` says which came."""

    def __init__(self) -> None:
        self.pressed = False
        self.signum: int | None = None
        self._previous: dict = {}

    def _handler(self, signum, frame):
        import signal

        self.pressed = True
        if signum != signal.SIGINT and self.signum is None:
            self.signum = signum
        raise KeyboardInterrupt

    def arm(self) -> None:
        import signal
        import threading

        if threading.current_thread() is not threading.main_thread():
            return
        for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT):
            if signal.getsignal(signum) is signal.SIG_IGN:  # started ignoring it (nohup, a background job): keep so
                continue
            self._previous[signum] = signal.signal(signum, self._handler)

    def disarm(self) -> None:
        import signal

        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous = {}


def _progress_bar(total: int, enabled: bool):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency; without it no bar
        return None
    return tqdm(total=total, unit="run", desc="sweep", file=sys.stderr, dynamic_ncols=True)

