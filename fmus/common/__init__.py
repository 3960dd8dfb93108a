"""fmus.common: the FMI glue shared by the project's pythonfmu slaves (spec, units, base slave)."""
