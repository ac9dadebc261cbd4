"""Manufacturing and assembly tolerances: the prior of MAP, the scale of identifiability.

Each value is one standard deviation of the error it bounds. The defaults are
what a machined, belt-driven stage of this size holds: lengths to ±1–2 mm,
home switches to ±0.02 rad (1.1°), disc centres to ±2 mm, and the stage planes'
heights to ±5 mm (the paper found −2.15 and −4.85 mm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..params import AssemblyErrors, StageErrors

__all__ = ["ManufacturingTolerances", "PHYSICAL_LENGTH_LIMIT_MM"]

#: A stage length error beyond this is not a manufacturing error but a model artefact.
PHYSICAL_LENGTH_LIMIT_MM = 5.0


@dataclass(frozen=True)
class ManufacturingTolerances:
    """1-σ tolerances of the error parameters (rad or mm, as the parameter)."""

    dtheta_rad: float = 0.02
    dr_mm: float = 2.0
    dd1_mm: float = 1.5
    dd2_mm: float = 1.0
    dxy_mm: float = 2.0
    assembly_xy_mm: float = 1.0
    assembly_z_mm: float = 5.0

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"tolerance {name} = {value} must be a positive number")

    def stage_sd(self) -> np.ndarray:
        """Prior standard deviations in ``StageErrors.NAMES`` order, shape (7,)."""
        return np.array([self.dtheta_rad, self.dtheta_rad, self.dr_mm, self.dd1_mm, self.dd2_mm,
                         self.dxy_mm, self.dxy_mm])

    def assembly_sd(self) -> np.ndarray:
        """Prior standard deviations in ``AssemblyErrors.NAMES`` order, shape (6,)."""
        xy, z = self.assembly_xy_mm, self.assembly_z_mm
        return np.array([xy, xy, z, xy, xy, z])

    def stage_dict(self) -> dict[str, float]:
        return dict(zip(StageErrors.NAMES, self.stage_sd().tolist()))

    def assembly_dict(self) -> dict[str, float]:
        return dict(zip(AssemblyErrors.NAMES, self.assembly_sd().tolist()))
