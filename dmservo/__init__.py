"""dmservo: the ACAC/FACAC dual-motor servo as FMI 2.0 FMUs, an SSP master and the paper's scenarios."""


def __getattr__(name: str):
    # the one version (pyproject reads it too), looked up when asked for: importing dmservo must
    # not import fmus.common, whose copies run inside the FMUs a host may load
    if name == "__version__":
        from fmus.common.metadata import VERSION

        return VERSION
    raise AttributeError(f"module 'dmservo' has no attribute {name!r}")
