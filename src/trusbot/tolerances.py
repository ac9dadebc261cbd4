"""How large the errors of this robot can be: tolerances, and the plausibility bounds they imply.

:class:`ManufacturingTolerances` holds one standard deviation per error parameter:
what a machined, belt-driven stage of this size holds (lengths to ±1–2 mm, home
switches to ±0.02 rad (1.1°), disc centres to ±2 mm, the stage planes' heights to
±5 mm; the paper found −2.15 and −4.85 mm). For the serial parts (our model; the paper
gives no numbers): axes aligned to ±0.005 rad (0.3°) and placed to ±0.5 mm, lead
screws to ±0.5 % of travel, the probe's home switches to ±0.02 rad and ±1 mm, the
needle's length beyond T2 to ±2 mm and its tip off its axis by ±0.5 mm. They are MAP's priors
(:func:`trusbot.calibration.fit_map`) and the scale of identifiability.

:func:`check_calibration` refuses a calibration no robot built to these tolerances
can have: an error beyond :data:`PLAUSIBILITY_FACTOR` (10) standard deviations
(e.g. |δr| > 20 mm, |δz_t| > 50 mm, |δθ| > 0.2 rad), or a modified mechanism that
cannot move (its singular Δ below the lower Δ limit) or whose stages swap planes.
Ten σ is generous on purpose: it refuses nonsense (``dz_t = -200``, ``dd1 = 1e6``),
never a real if poor calibration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError, DataFileError
from .params import STAGE_NAMES, AssemblyErrors, Calibration, NeedleErrors, ProbeErrors, RobotGeometry, StageErrors

__all__ = ["ManufacturingTolerances", "PHYSICAL_LENGTH_LIMIT_MM", "PLAUSIBILITY_FACTOR",
           "CalibrationBounds", "check_calibration"]

#: A stage length error beyond this is not a manufacturing error but a model artefact.
PHYSICAL_LENGTH_LIMIT_MM = 5.0

#: A calibration value beyond this many tolerance standard deviations is refused on read.
PLAUSIBILITY_FACTOR = 10.0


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
    axis_tilt_rad: float = 0.005
    axis_offset_mm: float = 0.5
    screw_scale: float = 0.005
    probe_zero_rad: float = 0.02
    probe_zero_mm: float = 1.0
    needle_zero_mm: float = 2.0
    needle_eccentricity_mm: float = 0.5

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

    def probe_sd(self) -> np.ndarray:
        """Prior standard deviations in ``ProbeErrors.NAMES`` order, shape (9,)."""
        tilt, off = self.axis_tilt_rad, self.axis_offset_mm
        return np.array([tilt, tilt, off, off, tilt, tilt, self.screw_scale, self.probe_zero_rad,
                         self.probe_zero_mm])

    def needle_sd(self) -> np.ndarray:
        """Prior standard deviations in ``NeedleErrors.NAMES`` order, shape (6,)."""
        tilt, ecc = self.axis_tilt_rad, self.needle_eccentricity_mm
        return np.array([self.needle_zero_mm, self.screw_scale, tilt, tilt, ecc, ecc])

    def probe_dict(self) -> dict[str, float]:
        return dict(zip(ProbeErrors.NAMES, self.probe_sd().tolist()))

    def needle_dict(self) -> dict[str, float]:
        return dict(zip(NeedleErrors.NAMES, self.needle_sd().tolist()))

    def stage_dict(self) -> dict[str, float]:
        return dict(zip(StageErrors.NAMES, self.stage_sd().tolist()))

    def assembly_dict(self) -> dict[str, float]:
        return dict(zip(AssemblyErrors.NAMES, self.assembly_sd().tolist()))


@dataclass(frozen=True)
class CalibrationBounds:
    """Largest plausible |value| per error parameter (rad or mm, as the parameter).

    Examples
    --------
    >>> b = CalibrationBounds.from_tolerances()
    >>> b.stage["dr"], b.stage["dtheta1"], b.assembly["dz_t"]
    (20.0, 0.2, 50.0)
    """

    stage: dict
    assembly: dict
    probe: dict
    needle: dict
    factor: float = PLAUSIBILITY_FACTOR

    @classmethod
    def from_tolerances(cls, tolerances: ManufacturingTolerances = ManufacturingTolerances(),
                        factor: float = PLAUSIBILITY_FACTOR) -> CalibrationBounds:
        """``factor`` × each 1-σ tolerance."""
        return cls(stage={n: factor * v for n, v in tolerances.stage_dict().items()},
                   assembly={n: factor * v for n, v in tolerances.assembly_dict().items()},
                   probe={n: factor * v for n, v in tolerances.probe_dict().items()},
                   needle={n: factor * v for n, v in tolerances.needle_dict().items()},
                   factor=factor)


def _show(value: float, unit: str) -> str:
    if unit == "rad":
        return f"{value:.6g} rad ({math.degrees(value):.3g}°)"
    if unit == "1":
        return f"{value:.6g} ({100 * value:.3g} %)"
    return f"{value:.6g} mm"


def _check_bounds(part: str, errors: StageErrors | AssemblyErrors | ProbeErrors | NeedleErrors,
                  limits: dict, factor: float, source: str, tolerance: str = "manufacturing tolerance") -> None:
    """Refuse the first parameter of ``errors`` beyond its bound, named as ``part.name``."""
    units = errors.units()
    for key, value in errors.as_dict().items():
        if abs(value) > limits[key]:
            unit = units[key]
            raise DataFileError(
                source, f"{part}.{key} = {_show(value, unit)} is beyond the plausible "
                f"±{_show(limits[key], unit)} ({factor:g} × the {tolerance}) by "
                f"{_show(abs(value) - limits[key], unit)}", column=f"{part}.{key}")


def check_calibration(calibration: Calibration, geometry: RobotGeometry = RobotGeometry(), *,
                      bounds: CalibrationBounds | None = None, source: str = "<calibration>") -> None:
    """Refuse a calibration that no robot of ``geometry`` built to tolerance can have.

    Parameters
    ----------
    calibration : Calibration
    geometry : RobotGeometry
        The designed robot the errors modify.
    bounds : CalibrationBounds, optional
        Default: :data:`PLAUSIBILITY_FACTOR` × the default tolerances.
    source : str
        File name for the message.

    Raises
    ------
    DataFileError
        Naming the parameter (as ``stages.top.dr``), its value, the bound and by how
        much it is exceeded; or the impossible mechanism (modified length ≤ 0, a stage
        that is singular over its whole Δ range, the top stage not above the bottom one).
    """
    b = bounds or CalibrationBounds.from_tolerances()
    for name in STAGE_NAMES:
        errors = calibration.stage(name)
        _check_bounds(f"stages.{name}", errors, b.stage, b.factor, source)
        g = geometry.stage(name)
        lengths = {"r": g.r_mm + errors.dr, "d1": g.d1_mm + errors.dd1, "d2": g.d2_mm + errors.dd2}
        for key, length in lengths.items():
            if not length > 0:
                raise DataFileError(source, f"stages.{name}: the calibrated {key} = {length:.6g} mm "
                                    "is not a length (must be > 0)", column=f"stages.{name}.d{key}")
        ratio = lengths["d1"] / lengths["r"]
        singular = 2.0 * math.asin(ratio) if ratio < 1 else math.pi
        low = g.delta_limits_rad[0] + errors.dtheta2 - errors.dtheta1
        if not singular > low:
            raise DataFileError(
                source, f"stages.{name}: with these errors the scissor is singular at Δ* = "
                f"{math.degrees(singular):.3f}°, at or below the lowest commanded Δ* = "
                f"{math.degrees(low):.3f}°: the mechanism could not move", column=f"stages.{name}")
    _check_bounds("assembly", calibration.assembly, b.assembly, b.factor, source, "assembly tolerance")
    _check_bounds("probe", calibration.probe, b.probe, b.factor, source)
    _check_bounds("needle", calibration.needle, b.needle, b.factor, source)
    z_t = geometry.z_t_mm + calibration.assembly.dz_t
    z_b = geometry.z_b_mm + calibration.assembly.dz_b
    if not z_b < z_t:
        raise DataFileError(source, f"the calibrated top stage plane z = {z_t:.3f} mm is not above the "
                            f"bottom one z = {z_b:.3f} mm", column="assembly")
