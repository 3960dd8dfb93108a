"""orchestrator: a fixed-step SSP co-simulation master on fmpy, split by role.

====================  =====================================================================
module                role
====================  =====================================================================
``structure``         read SystemStructure.ssd / .ssv (SSP 1.0, XSD-checked), all problems
``checks``            the structure against the FMUs: names, causality, types, units
``archive``           safe extraction of .ssp and .fmu archives, temporary folders
``parameters``        parameter precedence, in one place: command line > SSP > start value
``parameter_listing`` every parameter with its value, unit, origin, description (``dmservo params``)
``modeldescription``  what is read of an FMU's modelDescription.xml: variables, units
``components``        the Component protocol (what the master needs of a component)
``fmu``               the FMU adapter: the binary, values, steps; the one check of FMI statuses
``algorithms``        integer time grid, dependency order, Jacobi and Gauss-Seidel, decimation
``observers``         recording: CSV and Parquet (atomic), numpy structured array, progress bar
``inputs``            input tables for a single FMU run
``master``            the run: initialization, stepping, the one error boundary
``system``            an SSP end to end (``simulate``), one FMU (``simulate_fmu``), ``validate``
``validation``        the one table of checks: severity, whether a check affects the run
``ssp_pack``          packing the project's SSP sources with the built FMUs
``swap``              one component's FMU replaced, connected by variable names (``dmservo swap``)
====================  =====================================================================

See README.md in this folder for the semantics and the error messages.
"""
from .algorithms import GAUSS_SEIDEL, JACOBI, Link, TimeGrid, dependency_order
from .components import Component
from .errors import ArchiveError, FmiCallError, Problem, SimulationError, SystemStructureError
from .fmu import FmuComponent
from .master import Master, SimulationResult
from .modeldescription import ModelInfo, VariableInfo, read_model_info
from .observers import ArrayRecorder, Column, CsvWriter, Observer, ParquetWriter, ProgressBar, result_writer
from .system import open_system, simulate, simulate_fmu, system_problems, validate

__all__ = [
    "GAUSS_SEIDEL", "JACOBI", "Link", "TimeGrid", "dependency_order", "Component", "FmuComponent", "ModelInfo",
    "VariableInfo", "read_model_info", "ArchiveError", "FmiCallError", "Problem", "SimulationError",
    "SystemStructureError", "Master", "SimulationResult", "ArrayRecorder", "Column", "CsvWriter", "Observer",
    "ParquetWriter", "ProgressBar", "result_writer", "open_system", "simulate", "simulate_fmu", "system_problems",
    "validate",
]
