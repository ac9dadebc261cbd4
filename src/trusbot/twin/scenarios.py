"""Unmodeled effects of a real stage, so that the twin shows the paper's error sizes.

The 7-parameter model of eq. (3) is exact for a rigid, backlash-free stage. The
paper's stages are not: its residuals after calibration (Tables 2–3, 1.50 mm top,
0.98 mm bottom) are far above the tracker's 0.015 mm. The ``paper`` scenario adds
three effects the paper names or implies, each with a magnitude per stage:

- **load sag** along gravity (−y): the needle driver's weight bends the scissor by
  ``sag_mm · (e/e_max)³``, e the scissor's extension (d1 + 2 d2)·sqrt(1 − (r/d1)² sin²(Δ/2)),
  a cantilever's cube law; larger on the top stage, which carries the driver (§4.1);
- **backlash** of belt and gearhead: each disc lags its command by half the play,
  against its last direction of motion, so a point depends on how it was approached;
- **pose repeatability**: an independent offset per move (σ per axis), what is
  left of friction, hinge clearance and belt creep.

The numbers in :data:`SCENARIOS` were chosen so that on the 288-pose protocol the
twin's zero-parameter average error and full least-squares residual come within
25 % of Tables 2–3 (see the test ``test_paper_scenario_reproduces_tables_2_3``).
Over 12 seeds (mean ± sd, truth = Table 5):

=========  ===========================  ==================================
stage      zero-parameter error (mm)    residual after a 7-parameter LM fit
=========  ===========================  ==================================
top        2.770 ± 0.064 (paper 2.778)  1.461 ± 0.038 (paper 1.499)
bottom     1.665 ± 0.035 (paper 1.543)  0.960 ± 0.025 (paper 0.975)
=========  ===========================  ==================================

The bottom stage's zero-parameter error is 8 % above the paper's: its true errors
alone (Table 3) already give 1.42 mm on this protocol, leaving little room for the
unmodeled part that its 0.975 mm residual needs. The LM fits that produce these
residuals all slide into the unphysical valley (δr of tens to hundreds of mm),
as the paper's traditional PSO did.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import ConfigError
from ..params import STAGE_NAMES, StageErrors, StageGeometry

__all__ = ["StageEffects", "Scenario", "SCENARIOS", "get_scenario"]


@dataclass(frozen=True)
class StageEffects:
    """Unmodeled effects of one stage.

    Attributes
    ----------
    sag_mm : float
        Gravity sag (−y) at full scissor extension, mm.
    backlash_rad : float
        Total play of each disc's drive, rad (the disc lags by half of it).
    repeatability_mm : float
        σ per axis of the random pose error of each move, mm.
    """

    sag_mm: float = 0.0
    backlash_rad: float = 0.0
    repeatability_mm: float = 0.0

    def __post_init__(self) -> None:
        for name in ("sag_mm", "backlash_rad", "repeatability_mm"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ConfigError(f"StageEffects.{name} = {v} must be a finite number >= 0")

    def lag_rad(self, approach_sign: np.ndarray) -> np.ndarray:
        """Angle error of a disc that last moved in direction ``approach_sign`` (±1)."""
        return -0.5 * self.backlash_rad * np.asarray(approach_sign, float)

    def sag_offset(self, joints_true: np.ndarray, geometry: StageGeometry,
                   errors: StageErrors) -> np.ndarray:
        """Sag displacement (…, 2) at the true joint angles (θ + δθ already added)."""
        q = np.asarray(joints_true, float)
        r, d1, d2 = geometry.r_mm + errors.dr, geometry.d1_mm + errors.dd1, geometry.d2_mm + errors.dd2
        def extension(delta):
            return (d1 + 2 * d2) * np.sqrt(np.clip(1 - (r / d1 * np.sin(0.5 * delta)) ** 2, 0, None))
        e = extension(q[..., 1] - q[..., 0]) / extension(geometry.delta_limits_rad[0])
        out = np.zeros(q.shape)
        out[..., 1] = -self.sag_mm * e**3
        return out


@dataclass(frozen=True)
class Scenario:
    """A named set of unmodeled effects for both stages."""

    name: str
    top: StageEffects = field(default_factory=StageEffects)
    bottom: StageEffects = field(default_factory=StageEffects)
    description: str = ""

    def stage(self, name: str) -> StageEffects:
        if name not in STAGE_NAMES:
            raise ConfigError(f"unknown stage '{name}'")
        return getattr(self, name)


SCENARIOS: dict[str, Scenario] = {
    "ideal": Scenario("ideal", description="tracker noise only: eq. (3) is exact"),
    "paper": Scenario(
        "paper",
        top=StageEffects(sag_mm=0.8, backlash_rad=0.004, repeatability_mm=1.0),
        bottom=StageEffects(sag_mm=0.5, backlash_rad=0.003, repeatability_mm=0.65),
        description="load sag, backlash and pose repeatability sized to the paper's Tables 2-3"),
}


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name`` (``ideal`` or ``paper``)."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ConfigError(f"unknown scenario '{name}'; expected one of {', '.join(SCENARIOS)}") from None
