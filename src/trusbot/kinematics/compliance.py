"""The stage under its load: virtual-joint elastostatics at the two disc drives.

The needle driver's weight (the paper's §5: "gravity error, which is not considered in this
paper, has more influence on the top stage, especially near the hinged circle center") is a
force F at the stage end T, in the stage plane. Through the linkage it loads each disc's
drive train (timing belt and gearhead) with the torque τ = J(θ)ᵀ F, J = ∂T/∂(θ1, θ2) the
stage's joint Jacobian (:func:`~trusbot.kinematics.stage_fk.stage_jacobian_joints`). Each drive
twists by c_i τ_i (c_i its torsional compliance, rad/(N·mm)), and the end moves by

    δT = J(θ) C J(θ)ᵀ F,     C = diag(c1, c2)

(the virtual-joint method of elastostatic modelling, linear in the small twist). Only the
products c_i·F are seen in positions — a load twice as heavy on drives twice as stiff moves
the end exactly as much — so the model is written in them:

    g = c̄ F  (rad/mm, the mean compliance c̄ = (c1 + c2)/2 times the load vector),
    a = (c1 − c2)/(c1 + c2)  (the drives' asymmetry),
    δT = J diag(1 + a, 1 − a) Jᵀ g.

g's direction is the load's in-plane direction (−y for an upright robot; a robot standing
tilted on a cart turns it), its length c̄|F|. Near the hinged circle's centre the scissor
closes towards its singular Δ, ∂ρ/∂Δ grows and so does the radial compliance ((1 ± a) ρ'²
terms): the top stage is worst there, as the paper's Fig. 19 shows.

What the positions cannot see: c̄ and |F| apart (one product); and a compliance of the links
that does not depend on the pose (a constant c_link F) is exactly the disc-centre offset
(δx, δy) of eq. (3), so it is absorbed there and not modelled again. With g = 0 the
asymmetry a has no effect (a bilinear model): the calibration's prior holds it then.

The deflected model is evaluated at the modified kinematics (eq. 3 with the stage errors):
``deflected_stage_fk`` = ``stage_fk`` + ``stage_deflection``. Planning inverts it by
:func:`deflected_stage_ik`. A calibration carries a stage's compliance in
``meta["compliance"][stage]`` (written and checked by :mod:`trusbot.io.calibration_file`);
:func:`compliance_of` reads it (None for a kinematic calibration: the rigid model).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..errors import ConfigError
from ..params import Calibration, StageErrors, StageGeometry, _ErrorVector
from .stage_fk import stage_fk, stage_jacobian_joints
from .stage_ik import StageIK, stage_ik

__all__ = ["StageCompliance", "compliance_of", "without_compliance", "drive_twist", "stage_deflection",
           "deflected_stage_fk", "deflection_jacobian", "deflected_stage_ik", "COMPLIANCE_META_KEY"]

#: Where a calibration keeps its stages' compliance: ``meta["compliance"][stage]``.
COMPLIANCE_META_KEY = "compliance"

#: Newton iterations of :func:`deflected_stage_ik` (quadratic: 3–4 reach 10⁻¹² mm).
_IK_ITERATIONS = 20


@dataclass(frozen=True)
class StageCompliance(_ErrorVector):
    """The load's compliance of one stage (the module docstring's g and a).

    Attributes
    ----------
    cf_x, cf_y : float
        g = c̄ F: mean drive compliance times the load, x and y components, rad/mm
        (rad of disc twist per N·mm of torque, times N).
    c_asym : float
        (c1 − c2)/(c1 + c2), dimensionless, in (−1, 1).
    """

    cf_x: float = 0.0
    cf_y: float = 0.0
    c_asym: float = 0.0

    NAMES: ClassVar[tuple[str, ...]] = ("cf_x", "cf_y", "c_asym")
    UNITS: ClassVar[tuple[str, ...]] = ("rad/mm", "rad/mm", "1")

    def __post_init__(self) -> None:
        super().__post_init__()
        if not -1.0 < self.c_asym < 1.0:
            raise ConfigError(f"StageCompliance.c_asym = {self.c_asym} must lie in (-1, 1): "
                              "a drive's compliance cannot be negative")

    @property
    def load_direction_deg(self) -> float:
        """The load's in-plane direction, degrees from +x (−90 for gravity along −y).

        Returns
        -------
        float
            atan2(cf_y, cf_x) in degrees, in (−180, 180]; 0 when g = 0.
        """
        return math.degrees(math.atan2(self.cf_y, self.cf_x))

    @property
    def magnitude(self) -> float:
        """|g| = c̄ |F|, rad/mm.

        Returns
        -------
        float
            hypot(cf_x, cf_y), rad/mm.
        """
        return math.hypot(self.cf_x, self.cf_y)


def compliance_of(calibration: Calibration | None, stage: str) -> StageCompliance | None:
    """The compliance of stage ``stage`` a calibration holds, or None (a kinematic calibration).

    Reads ``calibration.meta["compliance"][stage]`` (``{"cf_x", "cf_y", "c_asym"}``).

    Parameters
    ----------
    calibration : Calibration or None
        The calibration to read; None gives None.
    stage : str
        ``"top"`` or ``"bottom"`` (any other name finds nothing: None, not an error).

    Returns
    -------
    StageCompliance or None
        The stage's (cf_x, cf_y in rad/mm, c_asym); the values may sit directly in the
        stage's entry or under its ``"parameters"`` key, and a missing name is 0. None when
        the calibration has no (or an empty) entry for the stage.
    """
    if calibration is None:
        return None
    part: Any = (calibration.meta.get(COMPLIANCE_META_KEY) or {}).get(stage)
    if not part:
        return None
    values = part.get("parameters", part) if isinstance(part, dict) else part
    return StageCompliance(**{n: float(values.get(n, 0.0)) for n in StageCompliance.NAMES})


def without_compliance(calibration: Calibration) -> Calibration:
    """The same calibration as a rigid (kinematic) one: its compliance part removed.

    Parameters
    ----------
    calibration : Calibration
        Not modified.

    Returns
    -------
    Calibration
        A copy without ``meta["compliance"]`` (the same object when it has none); the stage,
        assembly, probe and needle errors are unchanged.
    """
    if COMPLIANCE_META_KEY not in calibration.meta:
        return calibration
    meta = {k: v for k, v in calibration.meta.items() if k != COMPLIANCE_META_KEY}
    return dataclasses.replace(calibration, meta=meta)


def _weights(compliance: StageCompliance | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c = StageCompliance.array_from(compliance)
    g = c[..., 0:2]
    w = np.stack([1.0 + c[..., 2], 1.0 - c[..., 2]], axis=-1)
    return g, w


def stage_deflection(joints: np.ndarray, geometry: StageGeometry = StageGeometry(),
                     errors: StageErrors | np.ndarray | None = None,
                     compliance: StageCompliance | np.ndarray | None = None) -> np.ndarray:
    """Elastic displacement δT = J diag(1 + a, 1 − a) Jᵀ g of the stage end, mm.

    Parameters
    ----------
    joints : array_like, shape (..., 2), rad
        Commanded (θ1, θ2).
    geometry : StageGeometry
        Designed r, d1, d2, mm.
    errors : StageErrors or array_like (..., 7), optional
        The kinematic errors at which J is evaluated (eq. 3).
    compliance : StageCompliance or array_like (..., 3), optional
        (cf_x, cf_y, c_asym): rad/mm, rad/mm, dimensionless; None is rigid (zero displacement).

    Returns
    -------
    ndarray, shape (..., 2), mm
        δT in the stage plane, the leading shapes broadcast; NaN where the geometry is
        impossible.
    """
    q = np.asarray(joints, float)
    if compliance is None:
        return np.zeros(np.broadcast_shapes(q.shape, (2,)))
    return _deflection(stage_jacobian_joints(q, geometry, errors), compliance)


def _deflection(J: np.ndarray, compliance: StageCompliance | np.ndarray) -> np.ndarray:
    """J W Jᵀ g for joint Jacobians J (..., 2, 2)."""
    return np.einsum("...ki,...i->...k", J, _twist(J, compliance))


def _twist(J: np.ndarray, compliance: StageCompliance | np.ndarray) -> np.ndarray:
    g, w = _weights(compliance)
    return w * np.einsum("...ki,...k->...i", J, g)  # W Jᵀ g: c_i τ_i / c̄ per joint


def drive_twist(joints: np.ndarray, geometry: StageGeometry = StageGeometry(),
                errors: StageErrors | np.ndarray | None = None,
                compliance: StageCompliance | np.ndarray | None = None) -> np.ndarray:
    """The discs' elastic twist δθ = W J(θ)ᵀ g under the load, shape (..., 2), rad.

    :func:`stage_deflection` is J δθ; the views draw the linkage at θ + δθ.

    Parameters
    ----------
    joints : array_like, shape (..., 2), rad
        Commanded (θ1, θ2).
    geometry : StageGeometry
        Designed r, d1, d2, mm.
    errors : StageErrors or array_like (..., 7), optional
        The kinematic errors at which J is evaluated (eq. 3).
    compliance : StageCompliance or array_like (..., 3), optional
        (cf_x, cf_y, c_asym); None is rigid (zero twist).

    Returns
    -------
    ndarray, shape (..., 2), rad
        (δθ1, δθ2) = diag(1 + a, 1 − a) Jᵀ g: each disc's twist (c_i τ_i).
    """
    q = np.asarray(joints, float)
    if compliance is None:
        return np.zeros(np.broadcast_shapes(q.shape, (2,)))
    return _twist(stage_jacobian_joints(q, geometry, errors), compliance)


def deflected_stage_fk(joints: np.ndarray, geometry: StageGeometry = StageGeometry(),
                       errors: StageErrors | np.ndarray | None = None,
                       compliance: StageCompliance | np.ndarray | None = None) -> np.ndarray:
    """Where the loaded stage end is: eq. (3) plus :func:`stage_deflection`, shape (..., 2), mm.

    With ``compliance`` None this is :func:`~trusbot.kinematics.stage_fk.stage_fk` itself.

    Parameters
    ----------
    joints : array_like, shape (..., 2), rad
        Commanded (θ1, θ2), not checked against the limits.
    geometry : StageGeometry
        Designed r, d1, d2, mm.
    errors : StageErrors or array_like (..., 7), optional
        Kinematic errors of eq. (3) (``StageErrors.NAMES`` order); zero when omitted.
    compliance : StageCompliance or array_like (..., 3), optional
        (cf_x, cf_y, c_asym); None is rigid.

    Returns
    -------
    ndarray, shape (..., 2), mm
        f*(θ) + δT(θ) in the stage frame.

    Examples
    --------
    >>> import numpy as np
    >>> q = np.radians([-15.0, 15.0])
    >>> sag = StageCompliance(cf_y=-2e-4)
    >>> np.round(deflected_stage_fk(q, compliance=sag) - stage_fk(q), 4).tolist()
    [0.0, -0.1218]
    """
    p = stage_fk(joints, geometry, errors)
    if compliance is None:
        return p
    return p + stage_deflection(joints, geometry, errors, compliance)


def deflection_jacobian(joints: np.ndarray, geometry: StageGeometry = StageGeometry(),
                        errors: StageErrors | np.ndarray | None = None,
                        compliance: StageCompliance | np.ndarray | None = None,
                        *, with_errors: bool = True) -> np.ndarray:
    """∂δT/∂(δθ1 … δy, cf_x, cf_y, c_asym), shape (..., 2, 10) (or (..., 2, 3) without errors).

    The compliance columns are analytic: ∂δT/∂g = J W Jᵀ, ∂δT/∂a = J diag(1, −1) Jᵀ g.
    The columns of the kinematic errors (how the deflection changes with the geometry it is
    evaluated at, a second-order effect of about δ/ρ of the deflection) are forward
    differences of J (step 10⁻⁶ rad or mm: relative error ~10⁻⁵ of a term ~10⁻² of the
    deflection; tested against the full model's central differences); δx and δy do not
    change J, so theirs are exactly zero.

    Parameters
    ----------
    joints, geometry, errors, compliance
        As :func:`stage_deflection` (``compliance`` None: zero).
    with_errors : bool
        Include the seven kinematic columns first.

    Returns
    -------
    ndarray, shape (..., 2, 10) or (..., 2, 3)
        Rows (x, y) of δT. Columns: the seven kinematic errors in ``StageErrors.NAMES``
        order (mm/rad for δθ1, δθ2; mm/mm for δr, δd1, δd2; zero for δx, δy), then cf_x,
        cf_y (mm per rad/mm) and c_asym (mm). Without ``with_errors`` only the last three.
    """
    q = np.asarray(joints, float)
    comp = StageCompliance.array_from(compliance)
    g, w = _weights(comp)
    J = stage_jacobian_joints(q, geometry, errors)
    JW = J * w[..., None, :]
    d_g = np.einsum("...ki,...li->...kl", JW, J)  # J W Jᵀ
    torque = np.einsum("...ki,...k->...i", J, g)
    d_a = np.einsum("...ki,...i->...k", J, torque * np.array([1.0, -1.0]))
    cols = [d_g, d_a[..., None]]
    if with_errors:
        x = StageErrors.array_from(errors)
        h = 1e-6
        base = _deflection(J, comp)
        fd = np.zeros(base.shape + (7,))
        for j in range(5):  # δθ1, δθ2, δr, δd1, δd2; δx, δy leave J as it is
            step = np.zeros(7)
            step[j] = h
            fd[..., j] = (_deflection(stage_jacobian_joints(q, geometry, x + step), comp) - base) / h
        cols.insert(0, fd)
    return np.concatenate(cols, axis=-1)


def deflected_stage_ik(points: np.ndarray, geometry: StageGeometry = StageGeometry(),
                       errors: StageErrors | None = None,
                       compliance: StageCompliance | None = None, **kwargs) -> StageIK:
    """Joints whose *deflected* stage end (:func:`deflected_stage_fk`) is at ``points``.

    Newton's method on fk(θ) + δT(θ) = p from the rigid IK's solution (its branch), with
    the Jacobian ∂T/∂θ + ∂δT/∂θ (the deflection's part by central differences); near the
    hinged circle's centre δT changes fast with θ and a plain fixed point θ ← IK(p − δT(θ))
    does not converge. The result is the rigid IK of p − δT(θ*), so its ``reachable``,
    ``branch`` and limits are :func:`~trusbot.kinematics.stage_ik.stage_ik`'s.

    Parameters
    ----------
    points, geometry, errors
        As :func:`~trusbot.kinematics.stage_ik.stage_ik`.
    compliance : StageCompliance, optional
        None: exactly :func:`~trusbot.kinematics.stage_ik.stage_ik`.
    **kwargs
        ``branch``, ``current``, ``strict``, ``stage_name`` of :func:`stage_ik`.

    Returns
    -------
    StageIK
        As :func:`stage_ik`, for the compensated points; a point the rigid model reaches
        but the compensation pushes out of reach is unreachable (raised when strict).
    """
    p = np.asarray(points, float)
    sol = stage_ik(p, geometry, errors, **kwargs)
    if compliance is None or compliance.is_zero():
        return sol
    theta = np.array(sol.joints, float)
    h = 1e-7
    # each point steps until its own miss is below 1e-12 mm: a point's joints do not depend on
    # the batch it is solved in (the planner's one target equals its row of a batch, bit for bit)
    active = np.ones(theta.shape[:-1], dtype=bool)
    with np.errstate(invalid="ignore"):
        for _ in range(_IK_ITERATIONS):
            miss = deflected_stage_fk(theta, geometry, errors, compliance) - p
            active = active & (np.max(np.abs(miss), axis=-1) > 1e-12)  # NaN rows stop too
            if not active.any():
                break
            J = stage_jacobian_joints(theta, geometry, errors)
            for j in range(2):
                step = np.zeros(2)
                step[j] = h
                J[..., j] += (stage_deflection(theta + step, geometry, errors, compliance)
                              - stage_deflection(theta - step, geometry, errors, compliance)) / (2 * h)
            ok = active & np.isfinite(miss).all(axis=-1) & (np.abs(np.linalg.det(J)) > 1e-12)
            delta = np.zeros_like(theta)
            delta[ok] = np.linalg.solve(J[ok], miss[ok][..., None])[..., 0]
            theta = theta - delta
        aim = p - stage_deflection(theta, geometry, errors, compliance)
    aim = np.where(np.isfinite(aim), aim, p)
    loose = {**kwargs, "current": theta if kwargs.get("current") is None else kwargs["current"]}
    return stage_ik(aim, geometry, errors, **loose)
