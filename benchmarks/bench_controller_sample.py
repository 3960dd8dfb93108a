"""Cost of one AcacLaw.sample (the controller's work per sample instant), median of 5 repeats.

Run:  python benchmarks/bench_controller_sample.py
"""
from __future__ import annotations

import math
import statistics
import time

from fmus.controller.law import AcacLaw, AcacParameters


def one_run(n: int = 20_000, feedforward: bool = True) -> float:
    law = AcacLaw(AcacParameters(feedforward=feedforward))
    t0 = time.perf_counter()
    for k in range(n):
        law.sample(math.sin(0.01 * k), math.sin(0.01 * (k - 1)))
    return (time.perf_counter() - t0) / n


if __name__ == "__main__":
    for ff in (False, True):
        us = statistics.median(one_run(feedforward=ff) for _ in range(5)) * 1e6
        print(f"AcacLaw.sample ({'FACAC' if ff else 'ACAC'}): {us:.1f} us per call")
