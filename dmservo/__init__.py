"""dmservo: the ACAC/FACAC dual-motor servo as FMI 2.0 FMUs, an SSP master and the paper's scenarios."""


def __getattr__(name: str):
    # the one version (pyproject reads it too), looked up when asked for: importing dmservo must
    # not import dmservo_fmu_common, whose copies run inside the FMUs a host may load
    if name == "__version__":
        from dmservo_fmu_common.metadata import VERSION

        return VERSION
    raise AttributeError(f"module 'dmservo' has no attribute {name!r}")
