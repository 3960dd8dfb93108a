"""dmservo: the ACAC/FACAC dual-motor servo as FMI 2.0 FMUs, an SSP master and the paper's scenarios."""
from dmservo_fmu_common.metadata import VERSION as __version__  # the one version (pyproject reads it too)
