"""``dmservo sweep``: robustness studies (Monte Carlo and grids) of the paper's systems on Dask.

One sample is one co-simulation of a packed SSP with the sample's values as overrides, then the
metrics of its scenario. By role: :mod:`.spec` the study and its table of values, :mod:`.systems`
what a run is, :mod:`.worker` what runs in the Dask workers, :mod:`.store` the result table and
its part files, :mod:`.execution` the client and the submission (:func:`run_study`),
:mod:`.report` the summary and the plots. How a study runs: ``docs/sweep.md``, "Design".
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
