"""dmservo: the ACAC/FACAC dual-motor servo as FMI 2.0 FMUs, an SSP master and the paper's scenarios."""
__version__ = "0.1.0"
