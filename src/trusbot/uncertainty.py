"""The per-target error budget: first-order propagation of every known error to the tip.

A plan commands joints q so that the calibrated model puts the tip on the target.
The real tip misses it by (to first order, each term independent)

    δ = J_x (x − x̂) + J_q δq + A_1 δT1 + A_2 δT2 + δ_reg,

with

- ``x − x̂`` the calibration's parameter error: covariance Σ_x, the MAP posterior
  of each part (top stage 7, bottom stage 7, assembly 6; block-diagonal, as the
  two-step calibration identifies them one after another);
- ``δq`` encoder quantisation: the drives stop at the count nearest to the
  command, uniform within ±½ count, variance res²/12 per joint;
- ``δT1, δT2`` the pose scatter of each stage end in its plane, what the model
  does not explain (repeatability, backlash, sag): σ per axis, the residual scale
  σ̂ each stage's calibration found (a prediction interval, not only a confidence
  interval);
- ``δ_reg`` the registration's error at the target when it was picked in the image
  (Fitzpatrick's TRE covariance, :mod:`trusbot.calibration.registration`); when its
  FLE was estimated from ν = 3N − 6 residual degrees of freedom, the term is widened by
  3 F₀.₉₅(3, ν) / χ²₃(0.95) so that the 95 % region allows for that estimate.

The Jacobians are analytic. With d = T2 − T1, u = d/|d|, P = (I − u uᵀ)/|d| and
l the needle insertion, tip = T2 + l u (eq. 2, 4) gives ∂tip/∂T1 = A_1 = −l P,
∂tip/∂T2 = A_2 = I + l P, ∂tip/∂l = u; a stage's ∂T/∂(errors) and ∂T/∂θ are
:func:`~trusbot.kinematics.stage.stage_jacobian_errors` and
:func:`~trusbot.kinematics.stage.stage_jacobian_joints`; the assembly offsets
enter T1 and T2 with identity. The 95 % region is the ellipsoid
δᵀ Σ⁻¹ δ ≤ χ²₃(0.95) = 7.815; its largest semi-axis is the "tip error (95 %)".
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from scipy import stats

from .calibration.priors import ManufacturingTolerances
from .calibration.registration import Registration
from .errors import ConfigError, ShapeError
from .kinematics.assembly import stage_end_points
from .kinematics.stage import stage_jacobian_errors, stage_jacobian_joints
from .params import AssemblyErrors, Calibration, RobotGeometry, StageErrors

__all__ = ["TipJacobians", "tip_jacobians", "ErrorSources", "sources_from_calibration",
           "TipErrorBudget", "tip_error_budget", "robot_tip_covariance", "ellipsoid", "mahalanobis2",
           "PARTS"]

#: Calibration parts with a parameter covariance, and their parameter names.
PARTS: dict[str, tuple[str, ...]] = {"top": StageErrors.NAMES, "bottom": StageErrors.NAMES,
                                     "assembly": AssemblyErrors.NAMES}


@dataclass(frozen=True)
class TipJacobians:
    """Derivatives of the needle tip (base frame) at joints q, each (..., 3, k).

    Attributes
    ----------
    top, bottom : ndarray, shape (..., 3, 7)
        ∂tip/∂(stage errors), mm/rad and mm/mm.
    assembly : ndarray, shape (..., 3, 6)
        ∂tip/∂(δx_t … δz_b).
    joints : ndarray, shape (..., 3, 8)
        ∂tip/∂q (probe joints and needle rotation give zero columns).
    t1, t2 : ndarray, shape (..., 3, 3)
        ∂tip/∂T1 = −l P and ∂tip/∂T2 = I + l P.
    """

    top: np.ndarray
    bottom: np.ndarray
    assembly: np.ndarray
    joints: np.ndarray
    t1: np.ndarray
    t2: np.ndarray

    def part(self, name: str) -> np.ndarray:
        return getattr(self, name)


def tip_jacobians(joints: np.ndarray, geometry: RobotGeometry = RobotGeometry(),
                  calibration: Calibration | None = None) -> TipJacobians:
    """Analytic Jacobians of the needle tip at joints (..., 8), evaluated at a calibration.

    Examples
    --------
    >>> import numpy as np
    >>> q = np.zeros(8); q[2:6] = np.radians([-15, 15, -15, 15]); q[7] = 50.0
    >>> J = tip_jacobians(q)
    >>> np.round(J.assembly[:, 5], 6).tolist()  # δz_b moves the tip along z only (vertical needle)
    [0.0, 0.0, 1.0]
    """
    cal = calibration or Calibration()
    q = np.asarray(joints, float)
    if q.shape[-1:] != (8,):
        raise ShapeError(f"joints must have a last axis of 8, got shape {q.shape}")
    t1, t2 = stage_end_points(q[..., 2:6], geometry, cal)
    d = t2 - t1
    n = np.linalg.norm(d, axis=-1)[..., None, None]
    u = d / n[..., 0]
    P = (np.eye(3) - u[..., :, None] * u[..., None, :]) / n
    lP = q[..., 7, None, None] * P
    A1, A2 = -lP, np.eye(3) + lP
    Jtop = A1[..., :, :2] @ stage_jacobian_errors(q[..., 2:4], geometry.top, cal.top)
    Jbot = A2[..., :, :2] @ stage_jacobian_errors(q[..., 4:6], geometry.bottom, cal.bottom)
    Jq = np.zeros(q.shape[:-1] + (3, 8))
    Jq[..., 2:4] = A1[..., :, :2] @ stage_jacobian_joints(q[..., 2:4], geometry.top, cal.top)
    Jq[..., 4:6] = A2[..., :, :2] @ stage_jacobian_joints(q[..., 4:6], geometry.bottom, cal.bottom)
    Jq[..., 7] = u
    return TipJacobians(Jtop, Jbot, np.concatenate([A1, A2], axis=-1), Jq, A1, A2)


@dataclass(frozen=True)
class ErrorSources:
    """What the budget knows about each error source.

    Attributes
    ----------
    parameter_covariance : dict
        ``{"top": (7, 7), "bottom": (7, 7), "assembly": (6, 6)}``, rad and mm units of
        the parameters.
    pose_sigma_mm : dict
        ``{"top": σ, "bottom": σ}``: pose scatter of each stage end per axis, mm.
    joint_resolution : ndarray, shape (8,), optional
        One encoder count of each joint (rad or mm); None leaves quantisation out.
    registration : Registration, optional
    assumptions : tuple of str
        What was assumed where the inputs said nothing (printed with the budget).
    """

    parameter_covariance: dict[str, np.ndarray]
    pose_sigma_mm: dict[str, float]
    joint_resolution: np.ndarray | None = None
    registration: Registration | None = None
    assumptions: tuple[str, ...] = field(default_factory=tuple)


def _covariance(value: Any, names: tuple[str, ...], what: str) -> np.ndarray:
    C = np.asarray(value, float)
    p = len(names)
    if C.shape != (p, p) or not np.all(np.isfinite(C)):
        raise ConfigError(f"{what} must be a finite {p}x{p} matrix ({', '.join(names)}), "
                          f"got shape {C.shape}")
    if not np.allclose(C, C.T, rtol=1e-6, atol=1e-12 * max(1.0, float(np.abs(C).max()))):
        raise ConfigError(f"{what} is not symmetric")
    if np.linalg.eigvalsh(0.5 * (C + C.T)).min() < -1e-9 * max(1.0, float(np.abs(C).max())):
        raise ConfigError(f"{what} is not positive semi-definite")
    return 0.5 * (C + C.T)


def sources_from_calibration(calibration: Calibration, *,
                             tolerances: ManufacturingTolerances = ManufacturingTolerances(),
                             joint_resolution: np.ndarray | None = None,
                             registration: Registration | None = None,
                             pose_sigma_mm: Mapping[str, float] | None = None) -> ErrorSources:
    """The error sources a calibration file documents, and what is assumed where it is silent.

    Per part, in order of preference: ``meta["covariance"][part]`` (the MAP posterior,
    written by ``calibrate --method map``); ``meta["std"][part]`` (uncorrelated);
    otherwise the manufacturing tolerances (the prior: the part was not calibrated
    by a method that reports its uncertainty). Pose scatter: ``pose_sigma_mm``, else
    ``meta["residual_sigma_mm"][stage]``, else none (said in ``assumptions``).

    Raises
    ------
    ConfigError
        A stored covariance of the wrong shape, not symmetric or not positive semi-definite.
    """
    meta = calibration.meta or {}

    def section(key: str) -> dict:
        value = meta.get(key)
        return value if isinstance(value, dict) else {}
    cov_meta, std_meta, sig_meta = section("covariance"), section("std"), section("residual_sigma_mm")
    priors = {"top": tolerances.stage_sd(), "bottom": tolerances.stage_sd(),
              "assembly": tolerances.assembly_sd()}
    covs: dict[str, np.ndarray] = {}
    notes: list[str] = []
    for part, names in PARTS.items():
        if part in cov_meta:
            covs[part] = _covariance(cov_meta[part], names, f"calibration covariance.{part}")
        elif isinstance(std_meta.get(part), dict) and all(n in std_meta[part] for n in names):
            sd = np.array([float(std_meta[part][n]) for n in names])
            covs[part] = _covariance(np.diag(sd**2), names, f"calibration std.{part}")
            notes.append(f"{part}: no covariance stored, its std taken as uncorrelated")
        else:
            covs[part] = np.diag(priors[part] ** 2)
            notes.append(f"{part}: no covariance in the calibration, the manufacturing tolerances "
                         "(the prior) assumed as its parameter uncertainty")
    sigmas: dict[str, float] = {}
    for stage in ("top", "bottom"):
        if pose_sigma_mm is not None and stage in pose_sigma_mm:
            sigmas[stage] = float(pose_sigma_mm[stage])
        elif isinstance(sig_meta.get(stage), (int, float)):
            sigmas[stage] = float(sig_meta[stage])
        else:
            sigmas[stage] = 0.0
            notes.append(f"{stage}: no residual σ in the calibration, pose scatter not included")
        if not (math.isfinite(sigmas[stage]) and sigmas[stage] >= 0):
            raise ConfigError(f"pose scatter σ of the {stage} stage = {sigmas[stage]} must be >= 0 mm")
    if joint_resolution is None:
        notes.append("encoder resolution not given: quantisation not included")
    if registration is None:
        notes.append("target given in the base frame: no registration error included")
    res = None if joint_resolution is None else np.asarray(joint_resolution, float).reshape(8)
    return ErrorSources(covs, sigmas, res, registration, tuple(notes))


def ellipsoid(cov: np.ndarray, confidence: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Semi-axes (..., 3) mm, descending, and their unit directions (..., 3, 3) as columns."""
    k2 = float(stats.chi2.ppf(confidence, 3))
    w, V = np.linalg.eigh(np.asarray(cov, float))
    semi = np.sqrt(k2 * np.clip(w, 0.0, None))
    return semi[..., ::-1], V[..., :, ::-1]


def mahalanobis2(error: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """δᵀ Σ⁻¹ δ for errors (..., 3) and covariances (..., 3, 3)."""
    e = np.asarray(error, float)
    return np.einsum("...i,...i->...", e, np.linalg.solve(cov, e[..., None])[..., 0])


@dataclass(frozen=True)
class TipErrorBudget:
    """Predicted tip error at planned joints.

    Attributes
    ----------
    covariance_mm2 : ndarray, shape (..., 3, 3)
        Total covariance of tip − target, base frame.
    contributions : dict of str to ndarray (..., 3, 3)
        ``calibration``, ``encoders``, ``pose_scatter``, ``registration``.
    confidence : float
    semi_axes_mm : ndarray, shape (..., 3)
        Of the ``confidence`` ellipsoid, descending.
    axes : ndarray, shape (..., 3, 3)
        Their directions (columns).
    assumptions : tuple of str
    """

    covariance_mm2: np.ndarray
    contributions: dict[str, np.ndarray]
    confidence: float
    semi_axes_mm: np.ndarray
    axes: np.ndarray
    assumptions: tuple[str, ...] = ()

    @property
    def radius_mm(self) -> np.ndarray:
        """Largest semi-axis of the ellipsoid: the tip error at ``confidence``, mm."""
        return self.semi_axes_mm[..., 0]

    def contains(self, error_mm: np.ndarray) -> np.ndarray:
        """Whether tip − target errors (..., 3) lie inside the ellipsoid."""
        return mahalanobis2(error_mm, self.covariance_mm2) <= stats.chi2.ppf(self.confidence, 3)

    def to_dict(self) -> dict:
        """JSON form of a single budget (batch shape ())."""
        k2 = float(stats.chi2.ppf(self.confidence, 3))
        return {
            "tip_error_95_mm" if abs(self.confidence - 0.95) < 1e-12 else "tip_error_mm":
                float(self.radius_mm),
            "confidence": self.confidence,
            "tip_covariance_mm2": np.asarray(self.covariance_mm2).tolist(),
            "ellipsoid_semi_axes_mm": np.asarray(self.semi_axes_mm).tolist(),
            "ellipsoid_axes": np.asarray(self.axes).T.tolist(),
            "contributions_95_mm": {
                k: float(np.sqrt(k2 * max(np.linalg.eigvalsh(C).max(), 0.0)))
                for k, C in self.contributions.items()},
            "assumptions": list(self.assumptions),
        }


def tip_error_budget(joints: np.ndarray, sources: ErrorSources, *,
                     geometry: RobotGeometry = RobotGeometry(), calibration: Calibration | None = None,
                     target_mm: np.ndarray | None = None,
                     confidence: float = 0.95) -> TipErrorBudget:
    """Propagate every error source to the tip at planned joints (module notes).

    Parameters
    ----------
    joints : array_like, shape (..., 8)
        Planned joints (a :class:`~trusbot.planning.Plan`'s ``joints``).
    sources : ErrorSources
    geometry : RobotGeometry
    calibration : Calibration, optional
        The model the plan used (the Jacobians are evaluated at it).
    target_mm : array_like, shape (..., 3), optional
        Target in the base frame, for the registration term (default: the model's tip).
    confidence : float
        Of the ellipsoid (0.95).

    Returns
    -------
    TipErrorBudget
    """
    if not 0 < confidence < 1:
        raise ConfigError(f"confidence {confidence} must lie in (0, 1)")
    J = tip_jacobians(joints, geometry, calibration)
    shape = J.joints.shape[:-1]
    contrib: dict[str, np.ndarray] = {}
    cal = np.zeros(shape[:-1] + (3, 3))
    for part in PARTS:
        Jp = J.part(part)
        cal = cal + Jp @ sources.parameter_covariance[part] @ np.swapaxes(Jp, -1, -2)
    contrib["calibration"] = cal
    if sources.joint_resolution is not None:
        Q = np.diag(sources.joint_resolution**2 / 12.0)
        contrib["encoders"] = J.joints @ Q @ np.swapaxes(J.joints, -1, -2)
    s_t, s_b = sources.pose_sigma_mm.get("top", 0.0), sources.pose_sigma_mm.get("bottom", 0.0)
    A1, A2 = J.t1[..., :, :2], J.t2[..., :, :2]
    contrib["pose_scatter"] = (s_t**2 * A1 @ np.swapaxes(A1, -1, -2)
                               + s_b**2 * A2 @ np.swapaxes(A2, -1, -2))
    if sources.registration is not None:
        if target_mm is None:
            from .kinematics.robot import robot_fk
            target_mm = robot_fk(joints, geometry, calibration).needle_tip_mm
        reg = sources.registration
        # an estimated FLE makes the error Student-like: widen to the F quantile (ν = 3N − 6)
        widen = 1.0
        if math.isfinite(reg.dof):
            widen = (3.0 * float(stats.f.ppf(confidence, 3, reg.dof))
                     / float(stats.chi2.ppf(confidence, 3)))
        contrib["registration"] = widen * reg.tre_covariance(target_mm)
    total = np.sum(np.stack(list(contrib.values())), axis=0)
    semi, axes = ellipsoid(total, confidence)
    return TipErrorBudget(total, contrib, confidence, semi, axes, sources.assumptions)


def robot_tip_covariance(joints: np.ndarray, sources: ErrorSources, *,
                         geometry: RobotGeometry = RobotGeometry(),
                         calibration: Calibration | None = None) -> np.ndarray:
    """The robot's own tip-error covariance at joints (..., 8), without registration, (..., 3, 3).

    What the needle-tip fiducials of a registration carry on their base-frame side
    (``base_covariance_mm2`` of :func:`~trusbot.calibration.registration.register`).
    """
    robot_only = dataclasses.replace(sources, registration=None)
    return tip_error_budget(joints, robot_only, geometry=geometry, calibration=calibration).covariance_mm2
