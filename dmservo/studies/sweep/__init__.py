"""``dmservo sweep``: robustness studies (Monte Carlo and grids) of the paper's systems on Dask.

One sample = one co-simulation of a packed SSP through its FMUs (``orchestrator.simulate``)
with the sample's parameter values as overrides, then the paper's metrics (``dmservo.studies.paper.
system_metrics``).  The package, by role:

* :mod:`.systems`: the systems and what a sample is (``--system`` names and SSP files, the
  preflight, the scenario values that choose the metrics, the statuses of a run);
* :mod:`.worker`: what runs in the Dask workers (the SSPs shipped to them, their scratch folders,
  one run);
* :mod:`.store`: the result table, its part files and its lock;
* :mod:`.execution`: the client and its cluster, the submission of the runs (:func:`run_study`);
* :mod:`.report`: the summary and the plots.

The pieces, in the order a study meets them:

* the spec and the table of parameter values: ``dmservo/studies/sweep/spec.py`` (all values are drawn up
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
  ``failed`` (the master raised: an FMU refused a value, returned Error, ...; the reason is its
  message) or ``diverged`` (a recorded signal is not finite, or ``|theta_m - theta_ref|`` exceeds
  the study's ``divergence_bound``, 10 rad by default); its metrics are those of its scenario
  (the ``scenario`` component's ``reference``: step or sum of sines;
  :func:`dmservo.studies.metrics.scenario_metrics`), never guessed from the SSP's file name;
* the results (:class:`ResultStore`): each batch of finished runs is written at once as a part
  file (``<output>.parts/part-NNNNNN.parquet``, renamed into place whole), so an interrupted
  study loses at most the runs in flight.  At the end the parts are merged into the output file
  (replaced whole), one row per (system, sample id).  A rerun with the same output file reads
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

# The public names, wherever they live: ``from dmservo.studies.sweep import X`` is the interface.  Code
# that replaces one of them for a test must patch the module that reads it (e.g.
# ``dmservo.studies.sweep.worker.run_sample``, read by ``run_task``), not this package.
from dmservo.studies.sweep.execution import (
                        CONNECT_TIMEOUT_S,
                        IN_FLIGHT_PER_THREAD,
                        MIN_IN_FLIGHT,
                        WAIT_FOR_WORKERS_S,
                        StudyOutcome,
                        check_workers,
                        default_workers,
                        run_study,
                        scheduler_problem,
                        start_client,
)
from dmservo.studies.sweep.report import PLOT_METRICS, format_summary, plot_study, study_title, summarize
from dmservo.studies.sweep.store import FORMAT, META_KEY, ResultStore, StudyBusyError, StudyMismatchError, flat_row, table_schema
from dmservo.studies.sweep.systems import (
                        DIVERGED,
                        ENDED,
                        FAILED,
                        INTERRUPTED,
                        OK,
                        RECORD,
                        SCENARIO,
                        STATUSES,
                        SystemFile,
                        metric_names,
                        preflight,
                        resolve_systems,
                        scenario_kinds,
                        scenario_values,
)
from dmservo.studies.sweep.worker import (
                        SCRATCH_PREFIX,
                        UNCLAIMED_AGE_S,
                        ShipSsps,
                        claim_scratch,
                        clean_leftovers,
                        register_ssp,
                        release_scratch,
                        run_sample,
                        run_task,
                        scratch_root,
                        system_folder,
                        system_scenario,
                        warm_up,
)

__all__ = [
    "CONNECT_TIMEOUT_S", "DIVERGED", "ENDED", "FAILED", "FORMAT", "INTERRUPTED", "IN_FLIGHT_PER_THREAD", "META_KEY",
    "MIN_IN_FLIGHT", "OK", "PLOT_METRICS", "RECORD", "SCENARIO", "SCRATCH_PREFIX", "STATUSES", "UNCLAIMED_AGE_S",
    "WAIT_FOR_WORKERS_S", "ResultStore", "ShipSsps", "StudyBusyError", "StudyMismatchError", "StudyOutcome",
    "SystemFile", "check_workers", "claim_scratch", "clean_leftovers", "default_workers", "flat_row",
    "format_summary", "metric_names", "plot_study", "preflight", "register_ssp", "release_scratch",
    "resolve_systems", "run_sample", "run_study", "run_task", "scenario_kinds", "scenario_values",
    "scheduler_problem", "scratch_root", "start_client", "study_title", "summarize", "system_folder",
    "system_scenario", "table_schema", "warm_up",
]
