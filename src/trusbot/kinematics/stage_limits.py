"""Where a stage may go: its reachable annulus and the status of joint values.

This is a thin checking layer around the math of :mod:`trusbot.kinematics.stage`:
:func:`~trusbot.kinematics.stage.stage_fk` evaluates eq. (1)/(3) for any joints
and does not check them (it returns NaN where the modified geometry is
impossible). Code that must not give a wrong point silently calls
:func:`stage_fk_checked` (or :func:`stage_joint_status`) instead, which marks or
refuses every row whose Δ = θ2 − θ1 lies outside the Δ limits or at/beyond the
(calibrated) singular Δ.

Reach (DESIGN.md §3): ρ(Δ) is monotone increasing over the Δ limits (the
geometry refuses mechanisms where it is not), so over [Δ_min, Δ_max] it takes the
values [ρ_min, ρ_max]. A point at distance d from the disc centre has a ρ < 0
solution when −ρ_max ≤ d ≤ −ρ_min and a ρ > 0 one when ρ_min ≤ d ≤ ρ_max. The
reachable set is therefore a disc when ρ changes sign over the limits (by design:
ρ from −34.896 to +15.636 mm, a disc of radius 34.896 mm) and an annulus
otherwise (e.g. Δ_max = 40°: only ρ < 0, |ρ| from 17.0 to 34.9 mm).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import JointLimitError, SingularityError
from ..params import StageErrors, StageGeometry
from .stage import rho_from_delta, singularity_margin_rad, stage_fk

__all__ = ["StageReach", "stage_reach", "STAGE_STATUS", "stage_joint_status", "StageFK",
           "stage_fk_checked", "DELTA_TOLERANCE_RAD"]


#: Tolerance of the Δ-limit test, rad (the same as the joint-limit check of the robot).
DELTA_TOLERANCE_RAD = 1e-12

#: Status values of :func:`stage_joint_status`, one per row.
STAGE_STATUS = ("ok", "delta_below_limit", "delta_above_limit", "singular")


@dataclass(frozen=True)
class StageReach:
    """The set of stage-end positions the Δ limits allow, as distances from the disc centre.

    Attributes
    ----------
    rho_min_mm, rho_max_mm : float
        ρ at the lower and upper Δ limit (of the modified model, when errors are given).
    inner_mm, outer_mm : float
        The reachable set is the annulus inner ≤ d ≤ outer (a disc when inner = 0).
    two_solution_mm : float
        Within this distance both branches (ρ < 0 and ρ > 0) exist; 0 when only one does.
    """

    rho_min_mm: float
    rho_max_mm: float

    @property
    def spans_zero(self) -> bool:
        return self.rho_min_mm <= 0.0 <= self.rho_max_mm

    @property
    def inner_mm(self) -> float:
        return 0.0 if self.spans_zero else min(abs(self.rho_min_mm), abs(self.rho_max_mm))

    @property
    def outer_mm(self) -> float:
        return max(abs(self.rho_min_mm), abs(self.rho_max_mm))

    @property
    def two_solution_mm(self) -> float:
        return min(-self.rho_min_mm, self.rho_max_mm) if self.spans_zero else 0.0

    def branch_interval_mm(self, sign: float) -> tuple[float, float] | None:
        """Distances the branch ``sign`` (−1: ρ < 0, +1: ρ > 0) reaches, or None."""
        if sign < 0:
            return None if self.rho_min_mm >= 0 else (max(0.0, -self.rho_max_mm), -self.rho_min_mm)
        return None if self.rho_max_mm <= 0 else (max(0.0, self.rho_min_mm), self.rho_max_mm)

    def describe(self) -> str:
        """"a disc of radius 34.896 mm" or "an annulus 17.019–34.896 mm from the disc centre"."""
        if self.inner_mm == 0.0:
            return f"a disc of radius {self.outer_mm:.3f} mm"
        return f"an annulus {self.inner_mm:.3f}–{self.outer_mm:.3f} mm from the disc centre"

    def shortfall_mm(self, distance_mm: float) -> float:
        """How far ``distance_mm`` lies outside [inner, outer] (0 inside), mm."""
        return max(distance_mm - self.outer_mm, self.inner_mm - distance_mm, 0.0)


def stage_reach(geometry: StageGeometry = StageGeometry(), errors: StageErrors | None = None) -> StageReach:
    """The reachable annulus of one stage within its Δ limits.

    Parameters
    ----------
    geometry : StageGeometry
    errors : StageErrors, optional
        Calibrated errors: the commanded limits then map to modified Δ* = Δ + δθ2 − δθ1
        with the modified lengths. Where the modified mechanism is singular inside the
        limits, the upper end is cut at the singular Δ.

    Returns
    -------
    StageReach

    Examples
    --------
    >>> r = stage_reach()
    >>> round(r.inner_mm, 3), round(r.outer_mm, 3), round(r.two_solution_mm, 3)
    (0.0, 34.896, 15.636)
    >>> import math
    >>> g = StageGeometry(delta_limits_rad=(math.radians(30), math.radians(40)))
    >>> stage_reach(g).describe()
    'an annulus 17.019–34.896 mm from the disc centre'
    """
    e = errors or StageErrors()
    lo, hi = geometry.delta_limits_rad
    shift = e.dtheta2 - e.dtheta1
    r, d1, d2 = geometry.r_mm + e.dr, geometry.d1_mm + e.dd1, geometry.d2_mm + e.dd2
    ratio = d1 / r
    singular = 2.0 * math.asin(ratio) if 0 < ratio < 1 else math.pi
    lo_star, hi_star = lo + shift, min(hi + shift, singular)
    if min(r, d1, d2) <= 0 or not lo_star < hi_star:
        return StageReach(rho_min_mm=math.nan, rho_max_mm=math.nan)
    # ρ needs only the lengths; the limits given here just satisfy StageGeometry's own check.
    modified = StageGeometry(r_mm=r, d1_mm=d1, d2_mm=d2,
                             delta_limits_rad=(0.25 * singular, 0.5 * singular))
    rho_lo = float(rho_from_delta(np.asarray(lo_star), modified))
    rho_hi = float(rho_from_delta(np.asarray(hi_star), modified))
    return StageReach(rho_min_mm=rho_lo, rho_max_mm=rho_hi)


def stage_joint_status(joints: np.ndarray, geometry: StageGeometry = StageGeometry(),
                       errors: StageErrors | np.ndarray | None = None) -> np.ndarray:
    """Whether each (θ1, θ2) is a pose the stage can take, shape (...), str.

    Parameters
    ----------
    joints : array_like, shape (..., 2), rad
    geometry : StageGeometry
    errors : StageErrors or array_like (7,), optional

    Returns
    -------
    status : ndarray of str, shape (...)
        ``"ok"``; ``"delta_below_limit"`` / ``"delta_above_limit"`` when Δ = θ2 − θ1 is
        outside ``geometry.delta_limits_rad``; ``"singular"`` when Δ is inside the limits
        but at or beyond the singular Δ of the (calibrated) mechanism, or a joint is not
        finite.
    """
    q = np.asarray(joints, dtype=float)
    delta = q[..., 1] - q[..., 0]
    lo, hi = geometry.delta_limits_rad
    with np.errstate(invalid="ignore"):
        margin = singularity_margin_rad(q, geometry, errors)
        finite = np.all(np.isfinite(stage_fk(q, geometry, errors)), axis=-1)
    status = np.full(delta.shape, "ok", dtype="<U17")
    status[~(margin > 0) | ~finite] = "singular"
    status[delta < lo - DELTA_TOLERANCE_RAD] = "delta_below_limit"
    status[delta > hi + DELTA_TOLERANCE_RAD] = "delta_above_limit"
    status[~np.isfinite(delta)] = "singular"
    return status


@dataclass(frozen=True)
class StageFK:
    """Result of :func:`stage_fk_checked`.

    Attributes
    ----------
    points : ndarray, shape (..., 2), mm
        Stage end positions; NaN in every row whose status is not ``"ok"``.
    status : ndarray of str, shape (...)
        See :func:`stage_joint_status`.
    """

    points: np.ndarray
    status: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        """Mask of the rows with status ``"ok"``, shape (...)."""
        return self.status == "ok"


def stage_fk_checked(joints: np.ndarray, geometry: StageGeometry = StageGeometry(),
                     errors: StageErrors | np.ndarray | None = None, *, strict: bool = True,
                     stage_name: str = "stage") -> StageFK:
    """:func:`~trusbot.kinematics.stage.stage_fk` that refuses (or marks) impossible joints.

    Parameters
    ----------
    joints : array_like, shape (..., 2), rad
    geometry : StageGeometry
    errors : StageErrors or array_like (7,), optional
    strict : bool
        Raise for the first row that is not ``"ok"``; otherwise return it marked in
        ``status`` with NaN points (never a point the stage cannot take).
    stage_name : str
        Used in messages.

    Returns
    -------
    StageFK

    Raises
    ------
    JointLimitError
        If ``strict`` and a Δ is outside the limits (the message names the row, Δ,
        the limits and the excess).
    SingularityError
        If ``strict`` and a Δ is at or beyond the singular Δ of the (calibrated) mechanism.

    Examples
    --------
    >>> import numpy as np
    >>> stage_fk_checked(np.array([[0.0, 0.7], [0.0, 0.0]]), strict=False).status.tolist()
    ['ok', 'delta_below_limit']
    """
    q = np.asarray(joints, dtype=float)
    status = stage_joint_status(q, geometry, errors)
    ok = status == "ok"
    if strict and not np.all(ok):
        flat = int(np.argmin(ok.reshape(-1)))
        row = q.reshape(-1, 2)[flat]
        what, delta = str(status.reshape(-1)[flat]), float(row[1] - row[0])
        lo, hi = geometry.delta_limits_rad
        if what != "singular":
            raise JointLimitError(f"{stage_name} Δ = θ2 − θ1", delta, lo, hi, "rad", row=flat)
        margin = float(singularity_margin_rad(row, geometry, errors))
        raise SingularityError(
            f"{stage_name} Δ = θ2 − θ1 = {math.degrees(delta):.3f}° (row {flat}) is at or beyond "
            f"the singular Δ of this mechanism by {math.degrees(-margin):.3f}°: the scissor cannot close there",
            limit=f"{stage_name} singularity", value=math.degrees(margin), allowed=0.0)
    with np.errstate(invalid="ignore"):
        points = stage_fk(q, geometry, errors)
    points = np.where(ok[..., None], points, np.nan)
    return StageFK(points=points, status=status)
