"""Manufacturing and assembly tolerances: the prior of MAP, the scale of identifiability.

Each value is one standard deviation of the error it bounds. The defaults are
what a machined, belt-driven stage of this size holds: lengths to ±1–2 mm,
home switches to ±0.02 rad (1.1°), disc centres to ±2 mm, and the stage planes'
heights to ±5 mm (the paper found −2.15 and −4.85 mm). The class lives in
:mod:`trusbot.tolerances` (below ``io``, which checks calibration files against
the plausibility bounds derived from it); it is re-exported here.
"""

from __future__ import annotations

from ..tolerances import PHYSICAL_LENGTH_LIMIT_MM, ManufacturingTolerances

__all__ = ["ManufacturingTolerances", "PHYSICAL_LENGTH_LIMIT_MM"]
