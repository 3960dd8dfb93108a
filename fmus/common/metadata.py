"""The project's one version, licence and copyright: what every FMU's modelDescription states.

``VERSION`` is the package's version too (pyproject.toml reads it from here, and
``dmservo.__version__`` is it), so that an FMU, the wheel and the command line never disagree.
The FMI 2.0 slaves set their ``version``, ``license``, ``copyright`` and ``author`` from here; an
FMI 3.0 writer states the same values (FMI 3.0's fmiModelDescription has the same attributes).
"""
VERSION = "0.1.0"
#: the SPDX identifier of the licence (LICENSE at the top of the project)
LICENSE = "MIT"
COPYRIGHT = "Copyright (c) 2026 the dmservo authors"
AUTHOR = "dmservo"

#: each FMU's DefaultExperiment (startTime, stopTime, stepSize, tolerance; s, s, s, 1): its
#: cross-check case (``dmservo/build/crosscheck.py`` reads them from here), so that ``dmservo simulate
#: X.fmu`` or fmpy's ``simulate_fmu`` with nothing set runs what ``_ref.csv`` records; the step is
#: the controller's sample period Ts; the tolerance is the plant's integrator's (its ``rtol``
#: start value, which it integrates with in co-simulation; a Model Exchange importer's solver
#: gets it), stated for the controller and the scenario too (they integrate nothing: it changes
#: nothing there), because the FMI Library warns on every load of an FMU without one
DEFAULT_EXPERIMENTS = {
    "DualMotorPlant": (0.0, 2.0, 0.01, 1e-8),
    "AcacController": (0.0, 2.0, 0.01, 1e-8),
    "ServoScenario": (0.0, 10.0, 0.01, 1e-8),
}


def default_experiment(model: str):
    """pythonfmu's DefaultExperiment of ``model`` (from :data:`DEFAULT_EXPERIMENTS`)."""
    from pythonfmu import DefaultExperiment

    start, stop, step, tolerance = DEFAULT_EXPERIMENTS[model]
    return DefaultExperiment(start_time=start, stop_time=stop, step_size=step, tolerance=tolerance)
