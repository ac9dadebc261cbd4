"""Optimal design of calibration poses: fewer, better-chosen measurements.

Each candidate pose z contributes the rows A_z = J(z)·diag(s) / σ of the
tolerance-scaled identification Jacobian (J the error Jacobian of eq. 3 at zero
errors, s the tolerances, σ the expected residual scale). With the tolerance
prior, the information of a design is M = I + Σ A_zᵀ A_z (scaled units), and:

- D-optimal maximises log det M (parameters jointly best determined);
- A-optimal minimises tr M⁻¹ (the parameters' scaled variances);
- I-optimal minimises the mean prediction variance over the workspace,
  tr(W M⁻¹) with W = mean over reference poses of A_rᵀ A_r — the criterion for
  predicting the stage end, which is what a calibration is for.

Designs are built greedily (each step adds the candidate with the largest gain,
by a rank-2 Woodbury update, vectorised over all candidates), then improved by
exchange passes (Fedorov): swap a chosen pose for a candidate while that
lowers the criterion. A pose may be chosen more than once (a repetition).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..errors import ConfigError
from ..kinematics.stage_fk import stage_fk, stage_jacobian_errors, stage_jacobian_joints
from ..kinematics.stage_ik import stage_ik
from ..params import StageErrors, StageGeometry
from ..protocols import single_stage_protocol
from .identifiability import Observability, observability
from ..tolerances import ManufacturingTolerances

__all__ = ["PoseEvaluation", "PoseDesign", "candidate_joints", "design_poses", "design_criterion", "evaluate_poses",
           "check_poses", "check_noise", "MAX_DESIGN_POSES", "SIGMA_MM_RANGE", "JOINT_SIGMA_RAD_RANGE"]

Criterion = Literal["I", "D", "A"]

#: Most poses :func:`design_poses` chooses: the greedy build and the exchange passes cost
#: about 25 ms a pose on two cores (1000 poses in about 25 s); a stage has 7 parameters.
MAX_DESIGN_POSES = 1000
#: Range of the expected residual σ per axis, mm (0.1 µm to 10 mm).
SIGMA_MM_RANGE = (1e-4, 10.0)
#: Range of the joint-angle noise σ, rad (up to 0.1 rad = 5.7°).
JOINT_SIGMA_RAD_RANGE = (0.0, 0.1)


def check_noise(sigma_mm: float, joint_sigma_rad: float, *,
                names: tuple[str, str] = ("sigma_mm", "joint_sigma_rad")) -> None:
    """Refuse noise levels outside :data:`SIGMA_MM_RANGE`, :data:`JOINT_SIGMA_RAD_RANGE`.

    Beyond them the information matrix is numerically singular or overflows. ``names``
    are how the two values are called in the message (the CLI passes its flags).

    Parameters
    ----------
    sigma_mm : float
        Expected residual σ per axis, mm, within [1e-4, 10].
    joint_sigma_rad : float
        Joint-angle noise σ, rad, within [0, 0.1].
    names : (str, str)
        What the message calls the two values.

    Raises
    ------
    ConfigError
        Naming the value, its unit and the range it is outside (NaN is outside).
    """
    for name, value, (low, high), unit in ((names[0], sigma_mm, SIGMA_MM_RANGE, "mm"),
                                           (names[1], joint_sigma_rad, JOINT_SIGMA_RAD_RANGE, "rad")):
        if not (math.isfinite(value) and low <= value <= high):
            raise ConfigError(f"{name} = {value:g} {unit} is outside [{low:g}, {high:g}] {unit}")


def check_poses(joints: np.ndarray, geometry: StageGeometry = StageGeometry()) -> np.ndarray:
    """Joint poses (M, 2) rad that the stage can take: finite, Δ = θ2 − θ1 within its limits.

    Parameters
    ----------
    joints : array_like, shape (M, 2), rad
        (θ1, θ2) per pose, M ≥ 1.
    geometry : StageGeometry
        Its Δ limits (exact: no tolerance; the singular Δ is not checked).

    Returns
    -------
    ndarray, shape (M, 2), rad
        The poses as a float array.

    Raises
    ------
    ConfigError
        No poses, a wrong shape, or the first pose (numbered from 1) outside the Δ
        limits, with the limit and by how much.
    """
    q = np.asarray(joints, float)
    if q.ndim != 2 or q.shape[1] != 2 or q.shape[0] < 1:
        raise ConfigError(f"poses must be an (M, 2) array of (θ1, θ2) with M >= 1, not shape {q.shape}")
    delta = q[:, 1] - q[:, 0]
    low, high = geometry.delta_limits_rad
    bad = np.flatnonzero(~(np.isfinite(delta) & (delta >= low) & (delta <= high)))
    if bad.size:
        k = int(bad[0])
        by = f" by {math.degrees(low - delta[k] if delta[k] < low else delta[k] - high):.3f}°" \
            if np.isfinite(delta[k]) else ""
        raise ConfigError(f"pose {k + 1} (of {len(q)}): Δ = θ2 − θ1 = {math.degrees(delta[k]):.3f}° is "
                          f"outside the stage's limits [{math.degrees(low):.3f}°, "
                          f"{math.degrees(high):.3f}°]{by} ({bad.size} such poses)")
    return q


def candidate_joints(geometry: StageGeometry = StageGeometry(), *, theta_step_deg: float = 5.0,
                     delta_step_deg: float = 0.5, margin_low_deg: float = 0.5,
                     margin_high_deg: float = 3.0) -> np.ndarray:
    """Joint poses on a grid over θ1 ∈ [−180°, 180°) and Δ within the limits, shape (n, 2), rad.

    Both IK branches are covered, so a design can use the ρ > 0 side, where δθ and
    the lengths act differently. The upper end keeps ``margin_high_deg`` from the Δ
    limit: a stage within its tolerances can have its singular Δ below 50° (δd1 =
    −1.5 mm with δr = +2 mm puts it at 49.6°) and its home offsets shift the true Δ
    by up to 2·0.02 rad, so a pose at the limit may not exist on the real stage.

    Parameters
    ----------
    geometry : StageGeometry
        Its Δ limits bound the grid.
    theta_step_deg, delta_step_deg : float
        Grid steps in θ1 and in Δ, degrees.
    margin_low_deg, margin_high_deg : float
        Distance kept from the lower and the upper Δ limit, degrees.

    Returns
    -------
    ndarray, shape (n, 2), rad
        (θ1, θ1 + Δ) for every θ1 of the grid (outer) and Δ (inner); by default 72 × 34 poses.
    """
    lo, hi = (math.degrees(v) for v in geometry.delta_limits_rad)
    theta1 = np.radians(np.arange(-180.0, 180.0, theta_step_deg))
    delta = np.radians(np.arange(lo + margin_low_deg, hi - margin_high_deg + 1e-9, delta_step_deg))
    t, d = np.meshgrid(theta1, delta, indexing="ij")
    return np.column_stack([t.ravel(), (t + d).ravel()])


def _scaled_rows(joints: np.ndarray, geometry: StageGeometry, scale: np.ndarray,
                 sigma: float, joint_sigma: float = 0.0) -> np.ndarray:
    """Whitened, tolerance-scaled rows L⁻¹ J diag(s) of each pose, shape (n, 2, 7).

    The noise of a pose is σ² I + σ_θ² J_θ J_θᵀ: the tracker's, plus joint-angle
    noise (encoder, backlash) carried through the mechanism, which grows near the
    singular Δ where a small angle error moves the end far.
    """
    q = np.asarray(joints, float)
    A = stage_jacobian_errors(q, geometry) * scale
    if joint_sigma <= 0:
        return A / sigma
    Jq = stage_jacobian_joints(q, geometry)
    cov = sigma**2 * np.eye(2) + joint_sigma**2 * Jq @ np.swapaxes(Jq, -1, -2)
    return np.linalg.solve(np.linalg.cholesky(cov), A)


_CRITERIA: tuple[str, ...] = ("I", "D", "A")


def _check_criterion(criterion: str) -> None:
    """Refuse a criterion other than I, D or A (the one check of this module)."""
    if criterion not in _CRITERIA:
        raise ConfigError(f"criterion must be 'I', 'D' or 'A', not {criterion!r}")


def _criterion(Minv: np.ndarray, W: np.ndarray, criterion: Criterion) -> float:
    if criterion == "D":
        return float(np.linalg.slogdet(Minv)[1])  # log det M⁻¹ = −log det M
    return float(np.trace(W @ Minv))


def design_criterion(joints: np.ndarray, geometry: StageGeometry = StageGeometry(), *,
                     criterion: Criterion = "I", sigma_mm: float = 0.015, joint_sigma_rad: float = 0.0,
                     tolerances: ManufacturingTolerances = ManufacturingTolerances(),
                     reference: np.ndarray | None = None) -> float:
    """The criterion (lower is better) of a set of joint poses (M, 2).

    ``reference`` (joint poses) is the workspace the predictions are for
    (I-optimality); default a grid over the whole joint range.

    Parameters
    ----------
    joints : array_like, shape (M, 2), rad
        The poses (not checked: see :func:`check_poses`).
    geometry : StageGeometry
        The designed r, d1, d2 (mm) and Δ limits (rad); the Jacobians are taken at zero errors.
    criterion : {"I", "D", "A"}
        tr(W M⁻¹), log det M⁻¹ or tr M⁻¹ (module notes).
    sigma_mm : float
        Expected residual σ per axis, mm (not checked here).
    joint_sigma_rad : float
        Joint-angle noise σ, rad.
    tolerances : ManufacturingTolerances
        The prior and the parameters' scale.
    reference : array_like, shape (r, 2), rad, optional
        The poses predictions are for (I only).

    Returns
    -------
    float
        Dimensionless (tolerance-scaled units); lower is better.

    Raises
    ------
    ConfigError
        An unknown criterion (the same refusal as :func:`design_poses`).
    """
    _check_criterion(criterion)
    scale = tolerances.stage_sd()
    A = _scaled_rows(joints, geometry, scale, sigma_mm, joint_sigma_rad)
    M = np.eye(7) + np.einsum("nij,nik->jk", A, A)
    W = _reference_weight(geometry, scale, reference, criterion)
    return _criterion(np.linalg.inv(M), W, criterion)


def _reference_weight(geometry, scale, reference, criterion) -> np.ndarray:
    """W of the I-criterion: mean of (J diag(s))ᵀ(J diag(s)) over the workspace (prediction in mm²)."""
    if criterion == "A":
        return np.eye(7)
    if criterion == "D":
        return np.zeros((7, 7))
    ref = candidate_joints(geometry, theta_step_deg=15.0, delta_step_deg=2.0) if reference is None \
        else reference
    R = _scaled_rows(ref, geometry, scale, 1.0)
    return np.einsum("nij,nik->jk", R, R) / R.shape[0]


@dataclass(frozen=True)
class PoseDesign:
    """A designed protocol.

    Attributes
    ----------
    joints : ndarray, shape (N, 2), rad
        Commanded joints, in run order.
    points : ndarray, shape (N, 2), mm
        Where the nominal model puts them (stage frame).
    criterion : str
        ``"I"``, ``"D"`` or ``"A"``.
    value : float
        The criterion of the design (lower is better).
    history : list of float
        Criterion after each greedy step, then after each exchange pass.
    """

    joints: np.ndarray
    points: np.ndarray
    criterion: str
    value: float
    history: list


def design_poses(n: int, geometry: StageGeometry = StageGeometry(), *, criterion: Criterion = "I",
                 sigma_mm: float = 0.015, joint_sigma_rad: float = 0.0,
                 tolerances: ManufacturingTolerances = ManufacturingTolerances(),
                 candidates: np.ndarray | None = None, reference: np.ndarray | None = None,
                 exchange_passes: int = 3) -> PoseDesign:
    """Choose ``n`` calibration poses from the reachable set.

    Parameters
    ----------
    n : int
        Number of poses (measurements), 1 to :data:`MAX_DESIGN_POSES`.
    geometry : StageGeometry
        The designed r, d1, d2 (mm) and Δ limits (rad); the Jacobians are taken at zero errors.
    criterion : {"I", "D", "A"}
        I-optimal (prediction, default), D- or A-optimal.
    sigma_mm : float
        Expected residual scale per axis: the tracker's σ for a good stage, larger
        for one with unmodeled errors (the prior then weighs more).
    joint_sigma_rad : float
        Joint-angle noise per disc (encoder, backlash); it keeps a design away from
        poses near the singular Δ, where it is amplified.
    tolerances : ManufacturingTolerances
        The prior, and the parameters' scale.
    candidates : ndarray (m, 2), optional
        Joint poses to choose from (default :func:`candidate_joints`).
    reference : ndarray (r, 2), optional
        Joint poses the predictions are for (I-optimality).
    exchange_passes : int
        Fedorov exchange passes after the greedy build.

    Returns
    -------
    PoseDesign
        Poses ordered by θ1 then Δ, so the run sweeps round the disc.

    Raises
    ------
    ConfigError
        ``n`` out of range, an unknown criterion, noise out of range (:func:`check_noise`).
    """
    if not 1 <= n <= MAX_DESIGN_POSES:
        raise ConfigError(f"n = {n} poses is outside [1, {MAX_DESIGN_POSES}] (MAX_DESIGN_POSES)")
    _check_criterion(criterion)
    check_noise(sigma_mm, joint_sigma_rad)
    scale = tolerances.stage_sd()
    joints = candidate_joints(geometry) if candidates is None else np.asarray(candidates, float)
    A = _scaled_rows(joints, geometry, scale, sigma_mm, joint_sigma_rad)   # (m, 2, 7)
    W = _reference_weight(geometry, scale, reference, criterion)
    AtA = np.einsum("mij,mik->mjk", A, A)

    def gains(Minv):
        B = A @ Minv                                               # (m, 2, 7)
        S = np.eye(2) + B @ np.swapaxes(A, 1, 2)                   # (m, 2, 2)
        if criterion == "D":
            return np.linalg.slogdet(S)[1]
        # reduction of tr(W M⁻¹) by the Woodbury update: tr(S⁻¹ B W Bᵀ)
        return np.einsum("mab,mbj,jk,mak->m", np.linalg.inv(S), B, W, B)

    M = np.eye(7)
    chosen: list[int] = []
    history = []
    for _ in range(n):
        Minv = np.linalg.inv(M)
        k = int(np.argmax(gains(Minv)))
        chosen.append(k)
        M = M + AtA[k]
        history.append(_criterion(np.linalg.inv(M), W, criterion))
    value = history[-1]
    for _ in range(exchange_passes):
        improved = False
        for slot in range(n):
            k_old = chosen[slot]
            M_minus = M - AtA[k_old]
            k_new = int(np.argmax(gains(np.linalg.inv(M_minus))))
            if k_new == k_old:
                continue
            trial = _criterion(np.linalg.inv(M_minus + AtA[k_new]), W, criterion)
            if trial < value - 1e-12:
                chosen[slot] = k_new
                M = M_minus + AtA[k_new]
                value = trial
                improved = True
        history.append(value)
        if not improved:
            break
    sel = np.array(chosen)
    q = joints[sel]
    sel = sel[np.lexsort((q[:, 1] - q[:, 0], q[:, 0]))]
    return PoseDesign(joints=joints[sel], points=stage_fk(joints[sel], geometry), criterion=criterion,
                      value=value, history=history)


@dataclass(frozen=True)
class PoseEvaluation:
    """How good a set of poses is, before any measurement (:func:`evaluate_poses`).

    Attributes
    ----------
    poses : int
        Number of poses.
    criterion : {"I", "D", "A"}
        Which criterion ``value`` is.
    value : float
        The criterion of these poses (lower is better).
    protocol_288_value : float
        The same criterion for the paper's 288-pose radial protocol, for comparison.
    observability : Observability
        Of the tolerance-scaled Jacobian at these poses.
    """

    poses: int
    criterion: str
    value: float
    protocol_288_value: float
    observability: Observability

    def to_dict(self) -> dict:
        """JSON form.

        Returns
        -------
        dict
            The fields, ``observability`` as its own :meth:`~Observability.to_dict`.
        """
        return {"poses": self.poses, "criterion": self.criterion, "value": self.value,
                "protocol_288_value": self.protocol_288_value,
                "observability": self.observability.to_dict()}


def evaluate_poses(joints: np.ndarray, geometry: StageGeometry = StageGeometry(), *,
                   criterion: Criterion = "I", sigma_mm: float = 0.015, joint_sigma_rad: float = 0.0,
                   tolerances: ManufacturingTolerances = ManufacturingTolerances()) -> PoseEvaluation:
    """How good a set of poses is, before any measurement: criterion and observability.

    Parameters
    ----------
    joints : array_like, shape (M, 2), rad
        The poses, checked by :func:`check_poses`.
    geometry : StageGeometry
        The designed r, d1, d2 (mm) and Δ limits (rad); the Jacobians are taken at zero errors.
    criterion : {"I", "D", "A"}
        As :func:`design_criterion`.
    sigma_mm, joint_sigma_rad : float
        Noise, mm and rad, checked by :func:`check_noise`.
    tolerances : ManufacturingTolerances
        The prior and the parameters' scale.

    Returns
    -------
    PoseEvaluation
        ``protocol_288_value`` is the same criterion for the paper's 288-pose protocol.

    Raises
    ------
    ConfigError
        Poses the stage cannot take (:func:`check_poses`), noise out of range (:func:`check_noise`).
    """
    joints = check_poses(joints, geometry)
    check_noise(sigma_mm, joint_sigma_rad)
    def value(poses: np.ndarray) -> float:
        return design_criterion(poses, geometry, criterion=criterion, sigma_mm=sigma_mm,
                                joint_sigma_rad=joint_sigma_rad, tolerances=tolerances)
    radial = stage_ik(single_stage_protocol(geometry=geometry).points, geometry, branch="negative").joints
    obs = observability(stage_jacobian_errors(joints, geometry), tolerances.stage_sd(), StageErrors.NAMES)
    return PoseEvaluation(poses=int(len(joints)), criterion=criterion, value=value(joints),
                          protocol_288_value=value(radial), observability=obs)
