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

from ..errors import ConfigError, check_choice
from ..params import STAGE_NAMES, StageErrors, StageGeometry

__all__ = ["LoadLaw", "StageEffects", "Scenario", "SCENARIOS", "get_scenario"]


@dataclass(frozen=True)
class LoadLaw:
    """The twin's elastic response of one stage to its load (what the stage really does).

    A force of ``load_n`` newtons at the stage end, in the stage plane at ``direction_deg``
    from +x, twists each disc's drive train (belt and gearhead) against its torsional spring.
    The twin solves the equilibrium at the *deflected* pose, τ = J(θ + δθ)ᵀ F, δθ_i = τ_i / k_i
    (a fixed point, not the calibration model's linearisation at the commanded pose); with
    ``hardening_nmm`` finite the springs stiffen, δθ_i = (τ_i/k_i)/sqrt(1 + |τ_i|/τ0)
    (a belt's tooth engagement and a preloaded gearhead). ``hinge_sag_mm`` adds the links'
    own bending at the hinges, along the load, ∝ the scissor's extension squared (largest
    at full extension: a shape the drive model does not have).

    Attributes
    ----------
    load_n : float
        Load at the stage end, N (the needle driver's weight share, 0.5–1 kg: 5–10 N).
    direction_deg : float
        In-plane direction of the load, degrees from +x (−90: gravity on an upright robot).
    stiffness_nmm_per_rad : tuple of 2 float
        Torsional stiffness of the θ1 and θ2 drive trains at the disc, N·mm/rad.
    hardening_nmm : float
        τ0 of the hardening springs, N·mm (inf: linear springs).
    hinge_sag_mm : float
        Link bending at full extension along the load, mm.
    """

    load_n: float = 0.0
    direction_deg: float = -90.0
    stiffness_nmm_per_rad: tuple[float, float] = (3.0e5, 3.0e5)
    hardening_nmm: float = float("inf")
    hinge_sag_mm: float = 0.0

    def __post_init__(self) -> None:
        k = self.stiffness_nmm_per_rad
        if not (len(k) == 2 and all(np.isfinite(v) and v > 0 for v in k)):
            raise ConfigError(f"LoadLaw.stiffness_nmm_per_rad = {k} needs two finite values > 0 N·mm/rad")
        for name in ("load_n", "hinge_sag_mm"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ConfigError(f"LoadLaw.{name} = {v} must be a finite number >= 0")
        if not self.hardening_nmm > 0:
            raise ConfigError(f"LoadLaw.hardening_nmm = {self.hardening_nmm} must be > 0 N·mm (inf: linear)")

    def force(self) -> np.ndarray:
        """The load vector F in the stage plane, N, shape (2,)."""
        a = np.radians(self.direction_deg)
        return self.load_n * np.array([np.cos(a), np.sin(a)])

    def twist(self, joints_cmd: np.ndarray, geometry: StageGeometry, errors: StageErrors) -> np.ndarray:
        """The drives' twist δθ (…, 2), rad, at equilibrium for commanded joints (…, 2)."""
        from ..kinematics.stage_fk import stage_jacobian_joints
        q = np.asarray(joints_cmd, float)
        F = self.force()
        k = np.asarray(self.stiffness_nmm_per_rad, float)
        twist = np.zeros(q.shape)
        for _ in range(30):  # the deflected pose's Jacobian: a contraction (|δθ| ~ 1e-3 rad)
            tau = np.einsum("...ki,k->...i", stage_jacobian_joints(q + twist, geometry, errors), F)
            new = tau / k
            if np.isfinite(self.hardening_nmm):
                new = new / np.sqrt(1.0 + np.abs(tau) / self.hardening_nmm)
            done = np.nanmax(np.abs(new - twist), initial=0.0) < 1e-15
            twist = new
            if done:
                break
        return twist

    def hinge_offset(self, joints_true: np.ndarray, geometry: StageGeometry,
                     errors: StageErrors) -> np.ndarray:
        """The links' bending (…, 2), mm: along F, ∝ (extension / full extension)²."""
        if self.hinge_sag_mm == 0 or self.load_n == 0:
            return np.zeros(np.shape(joints_true))
        e = _extension_ratio(joints_true, geometry, errors)
        return self.hinge_sag_mm * e[..., None] ** 2 * (self.force() / self.load_n)


def _extension_ratio(joints_true: np.ndarray, geometry: StageGeometry, errors: StageErrors) -> np.ndarray:
    """The scissor's extension (d1 + 2 d2)·sqrt(1 − (r/d1)² sin²(Δ/2)) over its value at the smallest Δ."""
    q = np.asarray(joints_true, float)
    r, d1, d2 = geometry.r_mm + errors.dr, geometry.d1_mm + errors.dd1, geometry.d2_mm + errors.dd2

    def extension(delta):
        return (d1 + 2 * d2) * np.sqrt(np.clip(1 - (r / d1 * np.sin(0.5 * delta)) ** 2, 0, None))
    return extension(q[..., 1] - q[..., 0]) / extension(geometry.delta_limits_rad[0])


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
    load : LoadLaw, optional
        The load's elastic deflection (drive trains and hinges), None for none.
    """

    sag_mm: float = 0.0
    backlash_rad: float = 0.0
    repeatability_mm: float = 0.0
    load: LoadLaw | None = None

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
        e = _extension_ratio(q, geometry, errors)
        out = np.zeros(q.shape)
        out[..., 1] = -self.sag_mm * e**3
        return out


@dataclass(frozen=True)
class Scenario:
    """A named set of unmodeled effects for both stages, and of the assembled robot.

    Attributes
    ----------
    name : str
    top, bottom : StageEffects
    description : str
    assembled_sag_mm : float
        A sag of the assembled robot only (its frame and the needle guide's mount bending
        under the driver; a stage alone on the calibration bench does not show it): each
        stage end drops along −y by ``assembled_sag_mm · |p| / R``, p the end in its plane and
        R the stage's reach radius (:func:`~trusbot.kinematics.stage_fk.stage_reach`), mm. A
        shape neither the stage model (eq. 3, the compliance's J W Jᵀ g) nor the assembly's
        constant offsets has: only a misfit test sees it.
    """

    name: str
    top: StageEffects = field(default_factory=StageEffects)
    bottom: StageEffects = field(default_factory=StageEffects)
    description: str = ""
    assembled_sag_mm: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.assembled_sag_mm) and self.assembled_sag_mm >= 0):
            raise ConfigError(f"Scenario.assembled_sag_mm = {self.assembled_sag_mm} must be a finite number >= 0")

    def stage(self, name: str) -> StageEffects:
        check_choice("stage", name, STAGE_NAMES)
        return getattr(self, name)

    def assembled_offset(self, points_xy: np.ndarray, geometry: StageGeometry) -> np.ndarray:
        """The assembled robot's sag at stage ends ``points_xy`` (..., 2), as (..., 3) mm in the base frame."""
        from ..kinematics.stage_fk import stage_reach
        p = np.asarray(points_xy, float)
        out = np.zeros(p.shape[:-1] + (3,))
        if self.assembled_sag_mm:
            out[..., 1] = -self.assembled_sag_mm * np.linalg.norm(p, axis=-1) / stage_reach(geometry).outer_mm
        return out


SCENARIOS: dict[str, Scenario] = {
    "ideal": Scenario("ideal", description="tracker noise only: eq. (3) is exact"),
    "paper": Scenario(
        "paper",
        top=StageEffects(sag_mm=0.8, backlash_rad=0.004, repeatability_mm=1.0),
        bottom=StageEffects(sag_mm=0.5, backlash_rad=0.003, repeatability_mm=0.65),
        description="load sag, backlash and pose repeatability sized to the paper's Tables 2-3"),
    # the same table sizes, told the other way: mostly the load's compliance (the drive trains
    # twisting under the needle driver's weight, the robot standing 20° tilted so the load acts
    # at -70°), with a belt drive's small play and a realistic 0.1-mm pose repeatability
    "paper-load": Scenario(
        "paper-load",
        top=StageEffects(backlash_rad=0.0005, repeatability_mm=0.1,
                         load=LoadLaw(load_n=8.0, direction_deg=-70.0,
                                      stiffness_nmm_per_rad=(1.0e5, 1.2e5))),
        bottom=StageEffects(backlash_rad=0.0005, repeatability_mm=0.1,
                            load=LoadLaw(load_n=7.0, direction_deg=-70.0,
                                         stiffness_nmm_per_rad=(1.2e5, 1.4e5))),
        description="the load's compliance (drive trains under the needle driver's weight, load at "
                    "-70 deg), 0.1-mm repeatability: Tables 2-3's sizes from a load"),
    # a load law of another shape than the calibration's model and paper-load's, for tests
    # and the bench study only: hardening springs, unequal drives, the links bending (∝
    # extension²) and the load at -105°
    "load-other": Scenario(
        "load-other",
        top=StageEffects(repeatability_mm=0.1,
                         load=LoadLaw(load_n=9.0, direction_deg=-105.0,
                                      stiffness_nmm_per_rad=(0.8e5, 1.6e5), hardening_nmm=400.0,
                                      hinge_sag_mm=0.25)),
        bottom=StageEffects(repeatability_mm=0.1,
                            load=LoadLaw(load_n=6.0, direction_deg=-105.0,
                                         stiffness_nmm_per_rad=(1.0e5, 1.8e5), hardening_nmm=400.0,
                                         hinge_sag_mm=0.15)),
        description="test-only load law of another shape (hardening drive springs, link bending "
                    "along a load at -105 deg), 0.1-mm repeatability"),
}


# an effect of a shape the model does not have, for tests and the budget's coverage study only:
# the ideal robot whose assembled frame sags along -y in proportion to the stage end's radius
SCENARIOS["assembled-sag"] = Scenario(
    "assembled-sag", assembled_sag_mm=0.9,
    description="test-only: the ideal robot, but assembled it sags along -y by 0.9 mm x radius / reach "
                "(neither a stage nor the assembly model has that shape)")


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name`` (a key of :data:`SCENARIOS`)."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ConfigError(f"unknown scenario '{name}'; expected one of {', '.join(SCENARIOS)}") from None
