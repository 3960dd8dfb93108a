"""fmus.controller: the all-coefficient adaptive controller (ACAC/FACAC) of the paper.

``law`` is the pure law (RLS with forgetting and projection, golden-section control (15),
logical integral (16), feedforward (17), saturation with anti-windup); ``AcacController`` is
its FMI 2.0 co-simulation slave (sampled at Ts, zero-order hold).  The closed-loop study with
the pure plant that chose the default sample period is ``dmservo.studies.ts_study`` (README.md): it
needs the plant, which this package, shipped inside the FMU, does not import.
"""
