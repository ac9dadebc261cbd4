"""Which joint values a stage may take: the status of each row, and forward kinematics that checks it.

This is a thin checking layer around the math of :mod:`trusbot.kinematics.stage_fk`:
:func:`~trusbot.kinematics.stage_fk.stage_fk` evaluates eq. (1)/(3) for any joints
and does not check them (it returns NaN where the modified geometry is
impossible). Code that must not give a wrong point silently calls
:func:`stage_fk_checked` (or :func:`stage_joint_status`) instead, which marks or
refuses every row whose Δ = θ2 − θ1 lies outside the Δ limits or at/beyond the
(calibrated) singular Δ.

"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import JointLimitError, SingularityError
from ..params import StageErrors, StageGeometry
from .stage_fk import DELTA_TOLERANCE_RAD, singularity_margin_rad, stage_fk

__all__ = ["STAGE_STATUS", "stage_joint_status", "StageFK", "stage_fk_checked"]


#: Status values of :func:`stage_joint_status`, one per row.
STAGE_STATUS = ("ok", "delta_below_limit", "delta_above_limit", "singular")


def stage_joint_status(joints: np.ndarray, geometry: StageGeometry = StageGeometry(),
                       errors: StageErrors | np.ndarray | None = None) -> np.ndarray:
    """Whether each (θ1, θ2) is a pose the stage can take, shape (...), str.

    Parameters
    ----------
    joints : array_like, shape (..., 2), rad
        (θ1, θ2), the commanded joint values (home + encoder).
    geometry : StageGeometry
        Designed r, d1, d2 (mm) and the Δ limits (rad), which apply to the commanded
        Δ = θ2 − θ1 (not to the modified Δ* of eq. 3).
    errors : StageErrors or array_like, shape (7,) or (..., 7), optional
        Calibrated errors (``StageErrors.NAMES`` order, rad and mm), one set or a batch
        broadcast against ``joints``: they move the singular Δ (Δ* = Δ + δθ2 − δθ1
        against 2 asin((d1 + δd1)/(r + δr))); zero when omitted.

    Returns
    -------
    status : ndarray of str, shape (...)
        The broadcast batch shape of ``joints`` and ``errors``. ``"ok"``;
        ``"delta_below_limit"`` / ``"delta_above_limit"`` when Δ = θ2 − θ1 is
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
    shape = np.broadcast_shapes(delta.shape, np.shape(margin), finite.shape)  # a batch of error sets
    delta = np.broadcast_to(delta, shape)
    status = np.full(shape, "ok", dtype="<U17")
    status[np.broadcast_to(~(margin > 0) | ~finite, shape)] = "singular"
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
        """Mask of the rows with status ``"ok"``, shape (...).

        Returns
        -------
        ok : ndarray of bool, shape (...)
            True where ``points`` holds a finite stage end.
        """
        return self.status == "ok"


def stage_fk_checked(joints: np.ndarray, geometry: StageGeometry = StageGeometry(),
                     errors: StageErrors | np.ndarray | None = None, *, strict: bool = True,
                     stage_name: str = "stage") -> StageFK:
    """:func:`~trusbot.kinematics.stage_fk.stage_fk` that refuses (or marks) impossible joints.

    Parameters
    ----------
    joints : array_like, shape (..., 2), rad
        (θ1, θ2), the commanded joint values (home + encoder).
    geometry : StageGeometry
        Designed r, d1, d2 (mm) and the Δ limits (rad) on the commanded Δ.
    errors : StageErrors or array_like, shape (7,) or (..., 7), optional
        Calibrated errors (``StageErrors.NAMES`` order, rad and mm), one set or a batch
        broadcast against ``joints``: the point is that of eq. (3), of eq. (1) when omitted.
    strict : bool
        Raise for the first row that is not ``"ok"``; otherwise return it marked in
        ``status`` with NaN points (never a point the stage cannot take).
    stage_name : str
        Used in messages.

    Returns
    -------
    StageFK
        ``points`` (..., 2) mm in the stage frame (NaN where not ``"ok"``) and ``status`` (...).

    Raises
    ------
    JointLimitError
        If ``strict`` and a Δ is outside the limits (the message names the row, Δ,
        the limits and the excess).
    SingularityError
        If ``strict`` and a Δ is at or beyond the singular Δ of the (calibrated) mechanism
        (the message names the flat row of the broadcast batch).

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
        row = np.broadcast_to(q, status.shape + (2,)).reshape(-1, 2)[flat]
        if errors is not None and not isinstance(errors, StageErrors) and np.ndim(errors) > 1:
            # a batch of error sets: the margin of the failing row's own set
            errors = np.broadcast_to(np.asarray(errors, float), status.shape + (7,)).reshape(-1, 7)[flat]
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
