"""Geometry and error parameters of the robot, as small frozen dataclasses.

Units are millimetres and radians everywhere inside trusbot (DESIGN.md §2); a
field whose name ends in ``_mm`` is in millimetres, ``_rad`` in radians. The
error-parameter names follow the paper's symbols: ``dtheta1`` is δθ1, ``dr`` is δr.

>>> StageGeometry().r_mm
66.0
>>> StageErrors(dr=1.5).as_array().tolist()[2]
1.5

Every geometry value carries, next to its design value, the range of what this robot
could physically be (``metadata=_LINK``, ``_PLACE``, ...): the robot stands beside the
patient within half a metre of its base frame (planes and positions within ±500 mm), its
parts are machined links of 1–300 mm, the needle has at most 300 mm of stroke beyond T2 and
never goes behind it, the probe travels at most ±300 mm and turns at most half a turn either
way (its cable), and the needle tilts at most 45° from −z (a perineal entry under the pubic
arch). A value outside its range is refused by name with the value and the range
(:class:`~trusbot.errors.ConfigError`, exit code 2): it is a typo or a unit slip, never a
robot. The calibration's errors have their own bound, ten tolerances (:mod:`trusbot.tolerances`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Self

import numpy as np

from . import paper
from .errors import ConfigError, check_choice

__all__ = [
    "StageGeometry",
    "StageErrors",
    "AssemblyErrors",
    "ProbeErrors",
    "NeedleErrors",
    "Calibration",
    "NeedleDriverGeometry",
    "ProbeGeometry",
    "RobotGeometry",
    "JOINT_NAMES",
    "STAGE_NAMES",
    "STAGE_JOINTS",
    "MIN_STAGE_SPACING_MM",
]

#: The robot's eight joints, in the order of DESIGN.md §1.
JOINT_NAMES: tuple[str, ...] = (
    "probe_rotation_rad", "probe_translation_mm",
    "theta_t1_rad", "theta_t2_rad", "theta_b1_rad", "theta_b2_rad",
    "needle_rotation_rad", "needle_insertion_mm",
)
STAGE_NAMES: tuple[str, ...] = ("top", "bottom")
#: Indices of each stage's (θ1, θ2) in the eight-joint vector.
STAGE_JOINTS: dict[str, list[int]] = {"top": [2, 3], "bottom": [4, 5]}


def _plausible(low: float, high: float, unit: str, why: str) -> dict[str, Any]:
    """Field metadata: every value of the field (each end of a range) lies in [low, high] ``unit``.

    ``unit`` is ``"mm"`` or ``"rad"`` (shown in degrees too); ``why`` says what the bound is.
    """
    return {"plausible": (low, high, unit, why)}


def _shown(value: float, unit: str) -> str:
    return f"{value:g} rad ({math.degrees(value):g}°)" if unit == "rad" else f"{value:g} {unit}"


def _check_plausible(obj: object) -> None:
    """Refuse a field value outside its plausible range, naming field, value and range."""
    for f in fields(obj):  # type: ignore[arg-type]
        bound = f.metadata.get("plausible")
        if bound is None:
            continue
        low, high, unit, why = bound
        value = getattr(obj, f.name)
        values = value if isinstance(value, tuple) else (value,)
        for k, v in enumerate(values):
            if not low <= v <= high:
                which = f"[{k}]" if isinstance(value, tuple) else ""
                raise ConfigError(f"{type(obj).__name__}.{f.name}{which} = {_shown(v, unit)} is outside "
                                  f"[{_shown(low, unit)}, {_shown(high, unit)}], what this robot "
                                  f"could physically be ({why})")


#: The plausible ranges, one per kind of geometry value (module docstring).
_LINK = _plausible(1.0, 300.0, "mm", "a machined link of 1-300 mm")
_PLACE = _plausible(-500.0, 500.0, "mm", "within half a metre of the base frame")
_HALF_TURN = _plausible(-math.pi, math.pi, "rad", "at most half a turn either way")
_NEEDLE_STROKE = _plausible(0.0, 300.0, "mm", "the needle never behind T2, at most 300 mm beyond")
_PROBE_STROKE = _plausible(-300.0, 300.0, "mm", "a probe stepper's travel, at most ±300 mm")
_TILT = _plausible(math.radians(1.0), math.radians(45.0), "rad",
                  "a perineal entry under the pubic arch: 1° to 45° from −z")
_MARGIN = _plausible(math.radians(0.1), math.radians(10.0), "rad", "0.1° to 10° from the singular Δ")
#: The two stage planes are this far apart at least, mm: closer, the guide line T1→T2 turns by
#: degrees for a tenth of a millimetre of stage error.
MIN_STAGE_SPACING_MM = 10.0


def _check_finite(obj: object) -> None:
    for f in fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        values = value if isinstance(value, tuple) else (value,)
        for v in values:
            if isinstance(v, (int, float)) and not math.isfinite(v):
                raise ConfigError(f"{type(obj).__name__}.{f.name} = {v} is not a finite number")


def _check_interval(obj: object, name: str) -> None:
    low, high = getattr(obj, name)
    if not low < high:
        raise ConfigError(f"{type(obj).__name__}.{name} = ({low}, {high}) is empty: low must be < high")


class _ErrorVector:
    """Shared array view of an error dataclass whose fields are listed in ``NAMES``."""

    NAMES: ClassVar[tuple[str, ...]] = ()
    UNITS: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        _check_finite(self)

    def as_array(self) -> np.ndarray:
        """The parameters as a float array of shape (len(NAMES),), in :attr:`NAMES` order.

        Returns
        -------
        ndarray, shape (len(NAMES),)
            A new array, units as :attr:`UNITS`.
        """
        return np.array([getattr(self, n) for n in self.NAMES], dtype=float)

    @classmethod
    def from_array(cls, x: np.ndarray) -> Self:
        """Build from an array of shape (len(NAMES),) in :attr:`NAMES` order.

        Parameters
        ----------
        x : array_like, len(NAMES) values
            In :attr:`NAMES` order and :attr:`UNITS` (any shape with that many elements).

        Returns
        -------
        Self
            The instance (its fields checked finite).

        Raises
        ------
        ConfigError
            The wrong number of values, or a value that is not finite.
        """
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (len(cls.NAMES),):
            raise ConfigError(f"{cls.__name__} needs {len(cls.NAMES)} values, got {x.shape[0]}")
        return cls(**{n: float(v) for n, v in zip(cls.NAMES, x)})

    def as_dict(self) -> dict[str, float]:
        """{name: value} in :attr:`NAMES` order.

        Returns
        -------
        dict of str to float
            Units as :attr:`UNITS`.
        """
        return {n: getattr(self, n) for n in self.NAMES}

    def is_zero(self) -> bool:
        """Whether every error is zero (the design: kinematics then take their plain path).

        Kept on the (frozen) instance after the first call: one plan() asks it seven times.

        Returns
        -------
        bool
            True when every field is exactly 0.
        """
        zero = self.__dict__.get("_is_zero")
        if zero is None:
            zero = not any(getattr(self, n) for n in self.NAMES)
            object.__setattr__(self, "_is_zero", zero)
        return zero

    @classmethod
    def array_from(cls, errors: Any) -> np.ndarray:
        """Errors as a float array (..., len(NAMES)): from an instance, an array, or None (zeros).

        The array form lets a kinematics function take a whole swarm ``(P, 1, n)`` at once.

        Parameters
        ----------
        errors : instance, array_like of shape (..., len(NAMES)), or None
            The errors, in :attr:`NAMES` order and :attr:`UNITS`.

        Returns
        -------
        ndarray, shape (..., len(NAMES))
            Zeros (len(NAMES),) for None; an array is returned as a float array (not copied
            when it already is one, and not checked finite).

        Raises
        ------
        ConfigError
            An array whose last axis is not len(NAMES).
        """
        if errors is None:
            return np.zeros(len(cls.NAMES))
        if isinstance(errors, cls):
            return errors.as_array()
        e = np.asarray(errors, dtype=float)
        if e.shape[-1:] != (len(cls.NAMES),):
            raise ConfigError(f"{cls.__name__} arrays need a last axis of {len(cls.NAMES)} "
                              f"({', '.join(cls.NAMES)}), got shape {e.shape}")
        return e

    def units(self) -> dict[str, str]:
        """{name: unit} ('rad', 'mm' or '1' for a dimensionless scale error).

        Returns
        -------
        dict of str to str
            In :attr:`NAMES` order.
        """
        return dict(zip(self.NAMES, self.UNITS))


@dataclass(frozen=True)
class StageGeometry:
    """Designed geometry of one scissor stage (paper Fig. 10a, eq. 1).

    Attributes
    ----------
    r_mm : float
        Radius of the circle on which the hinge points A and B turn, mm.
    d1_mm : float
        Arm length AC = BC, mm.
    d2_mm : float
        Arm length CD = DT = TE = EC, mm.
    delta_limits_rad : (float, float)
        Joint limits of Δ = θ2 − θ1, rad (default 30°–50°).
    """

    r_mm: float = field(default=66.0, metadata=_LINK)
    d1_mm: float = field(default=30.0, metadata=_LINK)
    d2_mm: float = field(default=45.0, metadata=_LINK)
    delta_limits_rad: tuple[float, float] = (math.radians(30.0), math.radians(50.0))

    def __post_init__(self) -> None:
        _check_finite(self)
        _check_plausible(self)  # lengths of 1 mm and more
        _check_interval(self, "delta_limits_rad")
        low, high = self.delta_limits_rad
        if low <= 0 or high >= self.delta_singular_rad:
            raise ConfigError(
                f"StageGeometry.delta_limits_rad = ({math.degrees(low):.2f}°, {math.degrees(high):.2f}°) "
                f"must lie inside (0°, {math.degrees(self.delta_singular_rad):.2f}°), "
                "the mechanism's singular Δ where AB = 2·d1")
        # IK finds Δ as the root of a monotone ρ(Δ): ρ' > 0 ⇔ L r cos(Δ/2) > d1² S(Δ). The ratio
        # cos(Δ/2)/S(Δ) is monotone in Δ, so checking both limits checks the whole range.
        length = self.d1_mm + 2.0 * self.d2_mm
        for delta in (low, high):
            s_half = math.sin(0.5 * delta)
            S = math.sqrt(max(0.0, 1.0 - (self.r_mm * s_half / self.d1_mm) ** 2))
            if not length * self.r_mm * math.cos(0.5 * delta) > self.d1_mm ** 2 * S:
                raise ConfigError(
                    f"StageGeometry r = {self.r_mm} mm, d1 = {self.d1_mm} mm, d2 = {self.d2_mm} mm: ρ(Δ) "
                    f"does not increase with Δ at Δ = {math.degrees(delta):.2f}° (needs (d1 + 2 d2)·r·cos(Δ/2)"
                    " > d1²·sqrt(1 − (r/d1)² sin²(Δ/2))): not a scissor this software can drive")

    @property
    def delta_singular_rad(self) -> float:
        """Δ at which AB = 2 d1 and the scissor is singular, rad (54.07° by design)."""
        ratio = self.d1_mm / self.r_mm
        return 2.0 * math.asin(ratio) if ratio < 1.0 else math.pi


@dataclass(frozen=True)
class StageErrors(_ErrorVector):
    """The seven error parameters of one stage (paper eq. 3).

    Attributes
    ----------
    dtheta1, dtheta2 : float
        Home-offset errors of discs 1 and 2, rad.
    dr, dd1, dd2 : float
        Errors of r, d1, d2, mm.
    dx, dy : float
        Disc-centre offset in the stage plane, mm.
    """

    dtheta1: float = 0.0
    dtheta2: float = 0.0
    dr: float = 0.0
    dd1: float = 0.0
    dd2: float = 0.0
    dx: float = 0.0
    dy: float = 0.0

    NAMES: ClassVar[tuple[str, ...]] = ("dtheta1", "dtheta2", "dr", "dd1", "dd2", "dx", "dy")
    UNITS: ClassVar[tuple[str, ...]] = ("rad", "rad", "mm", "mm", "mm", "mm", "mm")
    LENGTHS: ClassVar[tuple[str, ...]] = ("dr", "dd1", "dd2")

    def max_length_error_mm(self) -> float:
        """Largest absolute length error |dr|, |dd1|, |dd2|, mm."""
        return max(abs(getattr(self, n)) for n in self.LENGTHS)


@dataclass(frozen=True)
class AssemblyErrors(_ErrorVector):
    """Six offsets of the stage ends in the base frame (paper eq. 4), mm."""

    dx_t: float = 0.0
    dy_t: float = 0.0
    dz_t: float = 0.0
    dx_b: float = 0.0
    dy_b: float = 0.0
    dz_b: float = 0.0

    NAMES: ClassVar[tuple[str, ...]] = ("dx_t", "dy_t", "dz_t", "dx_b", "dy_b", "dz_b")
    UNITS: ClassVar[tuple[str, ...]] = ("mm",) * 6

    def top_offset(self) -> np.ndarray:
        """(dx_t, dy_t, dz_t), mm, shape (3,)."""
        return np.array([self.dx_t, self.dy_t, self.dz_t])

    def bottom_offset(self) -> np.ndarray:
        """(dx_b, dy_b, dz_b), mm, shape (3,)."""
        return np.array([self.dx_b, self.dy_b, self.dz_b])


@dataclass(frozen=True)
class ProbeErrors(_ErrorVector):
    """The nine error parameters of the probe manipulator (our model; the paper gives none).

    The manipulator is a prismatic joint (travel ``s``) carrying a revolute one (α).
    Its body frame {P} has its origin on the rotation axis at the probe tip and the
    columns (e_a, e_v, w) (DESIGN.md §3):

        R = R_axis · Rz(α + dalpha),   R_axis = Ry(daxis_x) · Rx(−daxis_y)
        o = (axis_xy + (dc_x, dc_y), tip_z) + t̂ · (1 + dscale) · (s + ds)
        t̂ = (cos ty · sin tx, sin ty, −cos ty · cos tx),  tx = dtrans_x, ty = dtrans_y

    so that at zero errors R = Rz(α) and o = (axis_xy, tip_z − s), the designed model.
    A product-of-exponentials model in minimal form: each joint's axis (direction and,
    for the revolute one, position) plus its zero offset and the prismatic scale.

    Attributes
    ----------
    daxis_x, daxis_y : float
        Tilt of the rotation axis w ≈ (daxis_x, daxis_y, 1) from z, rad.
    dc_x, dc_y : float
        Offset of the rotation axis from ``axis_xy_mm`` at the probe tip, mm.
    dtrans_x, dtrans_y : float
        Tilt of the translation direction t̂ ≈ (dtrans_x, dtrans_y, −1) from −z, rad.
    dscale : float
        Scale error of the translation (lead-screw pitch), dimensionless.
    dalpha : float
        Zero offset of the rotation (home switch), rad.
    ds : float
        Zero offset of the translation (home switch), mm.
    """

    daxis_x: float = 0.0
    daxis_y: float = 0.0
    dc_x: float = 0.0
    dc_y: float = 0.0
    dtrans_x: float = 0.0
    dtrans_y: float = 0.0
    dscale: float = 0.0
    dalpha: float = 0.0
    ds: float = 0.0

    NAMES: ClassVar[tuple[str, ...]] = ("daxis_x", "daxis_y", "dc_x", "dc_y", "dtrans_x", "dtrans_y",
                                        "dscale", "dalpha", "ds")
    UNITS: ClassVar[tuple[str, ...]] = ("rad", "rad", "mm", "mm", "rad", "rad", "1", "rad", "mm")


@dataclass(frozen=True)
class NeedleErrors(_ErrorVector):
    """The six error parameters of the needle driver (our model; the paper gives none).

    With u = (T2 − T1)/|T2 − T1| the guide line of eq. (4), its frame
    n_a = (u × ŷ)/|u × ŷ| (≈ +x for a vertical needle) and n_b = n_a × u (≈ +y):

        d   = (u + dtilt_a · n_a + dtilt_b · n_b) / |…|
        E   = ecc_a · n_a + ecc_b · n_b,    e(φ) = cos φ · E + sin φ · (u × E)
        tip = T2 + d · ((1 + dscale) · s + ds0) + e(φ)

    with s = ``needle_insertion_mm`` and φ = ``needle_rotation_rad``; at zero errors
    tip = T2 + u·s (DESIGN.md §3). The rotation's zero offset is not a parameter: it
    only turns E, which (ecc_a, ecc_b) already describes.

    Attributes
    ----------
    ds0 : float
        Tip beyond T2 at insertion 0 (home switch, needle length), mm.
    dscale : float
        Scale error of the insertion drive, dimensionless.
    dtilt_a, dtilt_b : float
        Tilt of the needle's path from the T1→T2 line towards n_a and n_b, rad.
    ecc_a, ecc_b : float
        Tip off the needle's axis along n_a and n_b at rotation 0 (bevel, bend), mm.
    """

    ds0: float = 0.0
    dscale: float = 0.0
    dtilt_a: float = 0.0
    dtilt_b: float = 0.0
    ecc_a: float = 0.0
    ecc_b: float = 0.0

    NAMES: ClassVar[tuple[str, ...]] = ("ds0", "dscale", "dtilt_a", "dtilt_b", "ecc_a", "ecc_b")
    UNITS: ClassVar[tuple[str, ...]] = ("mm", "1", "rad", "rad", "mm", "mm")


@dataclass(frozen=True)
class Calibration:
    """All identified errors: both stages, the assembly, the probe manipulator and the needle driver.

    ``meta`` keeps the extra keys of a calibration file (method, std, created, ...).
    """

    top: StageErrors = field(default_factory=StageErrors)
    bottom: StageErrors = field(default_factory=StageErrors)
    assembly: AssemblyErrors = field(default_factory=AssemblyErrors)
    probe: ProbeErrors = field(default_factory=ProbeErrors)
    needle: NeedleErrors = field(default_factory=NeedleErrors)
    meta: dict[str, Any] = field(default_factory=dict, compare=False, hash=False)

    def stage(self, name: str) -> StageErrors:
        """Errors of stage ``"top"`` or ``"bottom"``."""
        check_choice("stage", name, STAGE_NAMES)
        return getattr(self, name)

    def with_stage(self, name: str, errors: StageErrors) -> Calibration:
        """A copy with the errors of stage ``name`` replaced."""
        self.stage(name)
        if name == "top":
            return dataclasses.replace(self, top=errors)
        return dataclasses.replace(self, bottom=errors)

    @classmethod
    def paper_table5(cls) -> Calibration:
        """The errors the paper identified (Tables 2–5): the twin's default truth.

        Read from :mod:`trusbot.paper`, the one home of the published numbers; the inverse of
        :meth:`table5` at the design geometry. Stage errors are the InfoPSO rows of Tables 2
        and 3; assembly offsets are Table 4 (δx, δy) and z* − z of Table 5. Table 5 prints the
        stage δx, δy plus Table 4's offsets to four decimals; the stage δx, δy here are Table
        5's minus Table 4's, which agree with Tables 2 and 3 to their printed 0.001.
        """
        designed, identified = paper.TABLE4["designed"], paper.TABLE4["identified"]

        def stage(name: str, table: dict) -> StageErrors:
            row, final = table["infopso"]["parameters"], paper.TABLE5[name]
            suffix = "t" if name == "top" else "b"
            return StageErrors(row["dtheta1"], row["dtheta2"], row["dr"], row["dd1"], row["dd2"],
                               round(final["dx"] - identified[f"dx_{suffix}"], 4),
                               round(final["dy"] - identified[f"dy_{suffix}"], 4))

        return cls(
            top=stage("top", paper.TABLE2),
            bottom=stage("bottom", paper.TABLE3),
            assembly=AssemblyErrors(identified["dx_t"], identified["dy_t"],
                                    round(identified["z_t_mm"] - designed["z_t_mm"], 3),
                                    identified["dx_b"], identified["dy_b"],
                                    round(identified["z_b_mm"] - designed["z_b_mm"], 3)),
            meta={"source": "paper Tables 2-5"},
        )

    def table5(self, geometry: RobotGeometry) -> dict[str, dict[str, float]]:
        """The final parameters per stage as the paper's Table 5 prints them.

        Parameters
        ----------
        geometry : RobotGeometry
            The designed robot the errors are of.

        Returns
        -------
        dict
            Per stage (``top``, ``bottom``): ``dtheta1``, ``dtheta2`` (rad), ``r_mm``,
            ``d1_mm``, ``d2_mm`` (designed length plus its error), ``dx``, ``dy`` (mm, the
            stage's offset plus the assembly's, as Table 5 adds them) and ``z_mm`` (the stage's
            plane, designed z plus δz). :meth:`paper_table5` is its inverse.
        """
        out = {}
        for stage, off, z in (("top", self.assembly.top_offset(), geometry.z_t_mm),
                              ("bottom", self.assembly.bottom_offset(), geometry.z_b_mm)):
            e, g = self.stage(stage), geometry.stage(stage)
            out[stage] = {"dtheta1": e.dtheta1, "dtheta2": e.dtheta2, "r_mm": g.r_mm + e.dr,
                          "d1_mm": g.d1_mm + e.dd1, "d2_mm": g.d2_mm + e.dd2, "dx": e.dx + off[0],
                          "dy": e.dy + off[1], "z_mm": z + off[2]}
        return out


@dataclass(frozen=True)
class NeedleDriverGeometry:
    """The 2-DOF needle driver.

    Attributes
    ----------
    insertion_limits_mm : (float, float)
        Stroke of ``needle_insertion_mm`` beyond T2, mm (paper needs depth > 70 mm).
    rotation_limits_rad : (float, float)
        Range of ``needle_rotation_rad``, rad.
    tip_distance_mm : float
        Distance l of the measured tip point beyond T2 in the assembly protocol, mm.
    """

    insertion_limits_mm: tuple[float, float] = field(default=(0.0, 100.0), metadata=_NEEDLE_STROKE)
    rotation_limits_rad: tuple[float, float] = field(default=(-math.pi, math.pi), metadata=_HALF_TURN)
    tip_distance_mm: float = field(default=70.0, metadata=_NEEDLE_STROKE)

    def __post_init__(self) -> None:
        _check_finite(self)
        _check_plausible(self)
        _check_interval(self, "insertion_limits_mm")
        _check_interval(self, "rotation_limits_rad")
        if self.tip_distance_mm <= 0:
            raise ConfigError(f"tip_distance_mm = {self.tip_distance_mm} must be > 0")


@dataclass(frozen=True)
class ProbeGeometry:
    """Probe manipulator and TRUS image geometry (DESIGN.md §3; our model).

    Attributes
    ----------
    axis_xy_mm : (float, float)
        Where the probe axis (parallel to z) crosses the xy plane, mm.
    tip_z_mm : float
        z of the probe tip at ``probe_translation_mm = 0``, mm.
    sagittal_offset_mm : float
        z of the sagittal image's u = 0 reference above the probe tip, mm.
    transverse_offset_mm : float
        z of the transverse image plane above the probe tip, mm.
    rotation_limits_rad, translation_limits_mm : (float, float)
        Joint limits of the probe manipulator.
    """

    axis_xy_mm: tuple[float, float] = field(default=(0.0, -45.0), metadata=_PLACE)
    tip_z_mm: float = field(default=-150.0, metadata=_PLACE)
    sagittal_offset_mm: float = field(default=60.0, metadata=_PROBE_STROKE)
    transverse_offset_mm: float = field(default=5.0, metadata=_PROBE_STROKE)
    rotation_limits_rad: tuple[float, float] = field(default=(-math.pi / 2, math.pi / 2), metadata=_HALF_TURN)
    translation_limits_mm: tuple[float, float] = field(default=(-50.0, 100.0), metadata=_PROBE_STROKE)

    def __post_init__(self) -> None:
        _check_finite(self)
        _check_plausible(self)
        _check_interval(self, "rotation_limits_rad")
        _check_interval(self, "translation_limits_mm")


@dataclass(frozen=True)
class RobotGeometry:
    """The whole designed robot: two stages, their planes, needle driver, probe.

    Attributes
    ----------
    top, bottom : StageGeometry
        The two scissor stages.
    z_t_mm, z_b_mm : float
        Designed planes of the top and bottom stage ends, mm (−25, −130).
    needle : NeedleDriverGeometry
    probe : ProbeGeometry
    max_tilt_rad : float
        Largest needle tilt from −z that planning accepts, rad (25°).
    insertion_plane_z_mm : float
        The skin (insertion) plane of the workspace requirements, mm (−140).
    min_singularity_margin_rad : float
        Planning refuses a stage pose closer than this to the (calibrated) singular Δ, rad (1°).
    """

    top: StageGeometry = field(default_factory=StageGeometry)
    bottom: StageGeometry = field(default_factory=StageGeometry)
    z_t_mm: float = field(default=-25.0, metadata=_PLACE)
    z_b_mm: float = field(default=-130.0, metadata=_PLACE)
    needle: NeedleDriverGeometry = field(default_factory=NeedleDriverGeometry)
    probe: ProbeGeometry = field(default_factory=ProbeGeometry)
    max_tilt_rad: float = field(default=math.radians(25.0), metadata=_TILT)
    insertion_plane_z_mm: float = field(default=-140.0, metadata=_PLACE)
    min_singularity_margin_rad: float = field(default=math.radians(1.0), metadata=_MARGIN)

    def __post_init__(self) -> None:
        _check_finite(self)
        _check_plausible(self)
        if not self.z_b_mm < self.z_t_mm:
            raise ConfigError(f"z_b_mm = {self.z_b_mm} must lie below z_t_mm = {self.z_t_mm}")
        if self.z_t_mm - self.z_b_mm < MIN_STAGE_SPACING_MM:
            raise ConfigError(f"z_t_mm − z_b_mm = {self.z_t_mm - self.z_b_mm:g} mm: the stage planes "
                              f"must lie at least {MIN_STAGE_SPACING_MM:g} mm apart")

    def stage(self, name: str) -> StageGeometry:
        """Geometry of stage ``"top"`` or ``"bottom"``."""
        check_choice("stage", name, STAGE_NAMES)
        return getattr(self, name)

    def stage_z_mm(self, name: str) -> float:
        """Height of stage ``"top"`` or ``"bottom"``'s plane in the base frame, mm."""
        return self.z_t_mm if check_choice("stage", name, STAGE_NAMES) == "top" else self.z_b_mm
