"""The plant's parameter sets: named overrides of the defaults of ``model.PlantParameters``.

Plain data, without the kernel, so that the catalogue of systems (``ssp/catalogue.py``) and the
tools read them without loading it.  ``model.py`` re-exports both names.
"""
from __future__ import annotations

#: The regime before that of Assumption 1, kept as its own parameter set (systems ``*_preloaded``): Table 1's
#: w = 50 N.m read as each motor's preload, with R = 1 Ohm, k_d = C_e = 1, L = 5 mH.  In the
#: paper's scenarios no gear ever leaves its flank there (the plant is, in effect, linear).
PRELOADED: dict[str, float] = {"w": 50.0, "R": 1.0, "L": 0.005, "C_e": 1.0, "k_d": 1.0}

#: The plant parameter sets of the systems: name -> overrides of the defaults ({} = defaults).
#: ``alternating`` is the default regime of Assumption 1 (README.md, "The regime of Assumption 1").
REGIMES: dict[str, dict[str, float]] = {"alternating": {}, "preloaded": PRELOADED}
