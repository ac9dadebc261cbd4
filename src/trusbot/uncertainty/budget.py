"""The per-target error budget: first-order propagation of every known error to the tip.

A plan commands joints q so that the calibrated model puts the tip on the target.
The real tip misses it by (to first order, each term independent)

    δ = J_x (x − x̂) + J_n (n − n̂) + J_q δq + A_1 δT1 + A_2 δT2 + δ_reg − J_p (p − p̂),

with

- ``x − x̂`` the positioner calibration's parameter error: covariance Σ_x, the MAP
  posterior of each part (top stage 7, bottom stage 7, assembly 6; block-diagonal, as
  the two-step calibration identifies them one after another);
- ``n − n̂`` the needle driver's (:class:`~trusbot.params.NeedleErrors`, 6), through
  :func:`~trusbot.kinematics.needle.needle_tip_jacobian`; a calibration without a
  needle part leaves its errors at the manufacturing tolerances (said in
  ``assumptions``: an uncalibrated needle is never silently taken as exact);
- ``p − p̂`` the probe manipulator's (:class:`~trusbot.params.ProbeErrors`, 9), for a
  target picked in a TRUS image plane (:class:`ImageTarget`): the target is where the
  calibrated probe puts that image point, the lesion is where the true probe does,
  through :func:`~trusbot.kinematics.probe.probe_point_jacobian` at the image point in
  {P}; the probe's own encoders enter ``δq`` through the same columns (∂/∂α = ∂/∂dalpha,
  ∂/∂s = ∂/∂ds);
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

Needle-tip fiducials (``ErrorSources.fiducial_joints``). When the registration's
fiducials are this robot's own needle tip at known joints, its base-frame side carries
the same parameter error as the target: to first order the fit's (τ, ω) =
M⁻¹ Σ_k J_kᵀ(−δ_k − n_k) (J_k = [I, −[r_k]ₓ], :mod:`~trusbot.calibration.registration`),
the planned target moves by J_t (τ, ω) = −Σ_k L_k (δ_k + n_k), L_k = J_t M⁻¹ J_kᵀ, and
the tip misses the lesion by

    e = (G_t − Σ_k L_k G_k)(x − x̂) + w_t − Σ_k L_k (w_k + n_k),

G the tip's parameter Jacobian (every part), w the non-parametric robot error (pose
scatter, encoders), n the image localisation. The rigid share of the parameter error
(a needle offset along the needle, a stage-plane shift) cancels: the registration
absorbs it. It leaves no residual either, so the image's σ² is re-estimated from the
fiducial residuals with only the share the fit does not absorb taken out
(E[SSR] = tr(R C), R the rigid fit's residual operator). Without ``fiducial_joints``
the two are taken as independent (conservative).
The Jacobians are analytic. With d = T2 − T1, u = d/|d|, P = (I − u uᵀ)/|d| and
l the needle insertion, tip = T2 + l u (eq. 2, 4) gives ∂tip/∂T1 = A_1 = −l P,
∂tip/∂T2 = A_2 = I + l P, ∂tip/∂l = u; with a calibrated needle driver l is its
path length L = (1 + dscale)·s + ds0 and ∂tip/∂s = (1 + dscale)·d (d its tilted
direction), ∂tip/∂φ turns its eccentricity; the tilt's and eccentricity's own
dependence on T1, T2 is left out of A_1, A_2 (a product of two small errors: 5 mrad of
tilt times a 1-mm δT is 5 µm). A stage's ∂T/∂(errors) and ∂T/∂θ are
:func:`~trusbot.kinematics.stage_fk.stage_jacobian_errors` and
:func:`~trusbot.kinematics.stage_fk.stage_jacobian_joints`; the assembly offsets
enter T1 and T2 with identity. The 95 % region is the ellipsoid
δᵀ Σ⁻¹ δ ≤ χ²₃(0.95) = 7.815; its largest semi-axis is the "tip error (95 %)".

Beyond the first order, where the twin's robots showed it matters (bench/RESULTS.md,
"Tip-error budget coverage"):

- the pose scatter's and model error's lift of the tip (:func:`_guide_second_order`): the
  tip swings on a sphere about T2, so in-plane scatter moves it back along the needle,
  l|δ⊥|²/(2|d|²), the whole error along a vertical needle;
- a stage with the load's compliance (``meta["compliance"]``) is budgeted with its ten
  parameters' joint covariance through the deflected model's Jacobian
  (:func:`~trusbot.kinematics.compliance.deflection_jacobian` added to the rigid one).

Not to second order: a stage's parameter error. Over its own MAP posterior (Gaussian, long
and straight along the r/d1 valley) the tip's sd at Δ = 40° is five times the first
order's, and a second-order term matches that Monte Carlo; but the true errors of twin
robots do not follow the straight posterior (the data hold the stage end over the
protocol's Δ, so the true error lies along the curved valley), and with the term the
``ideal`` scenario's coverage rose to 97.0 % with the radius 6.8 × the median error, against
95.2 % and the first order's radius matching the errors' sd without it (40 robots × 10
targets in the base frame, 2026-12-20).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy import stats

from ..calibration.registration import Registration
from ..errors import ConfigError, ShapeError, check_choice
from ..kinematics.assembly import stage_end_points
from ..kinematics.compliance import compliance_of, deflection_jacobian
from ..kinematics.needle import needle_direction, needle_frame, needle_tip_jacobian
from ..kinematics.probe import probe_point_jacobian
from ..kinematics.stage_fk import stage_jacobian_errors, stage_jacobian_joints
from ..params import Calibration, NeedleErrors, ProbeGeometry, RobotGeometry
from ..planning import Plan, plan, plan_from_image
from .sources import PARTS, Assumption, ErrorSources, Origin, Source, Topic, sources_from_calibration

__all__ = ["TipJacobians", "tip_jacobians", "TipErrorBudget", "tip_error_budget", "robot_tip_covariance",
           "ellipsoid", "mahalanobis2", "ImageTarget", "BudgetedPlan", "plan_with_budget",
           "largest_uncalibrated_term"]

@dataclass(frozen=True)
class TipJacobians:
    """Derivatives of the needle tip (base frame) at joints q, each (..., 3, k).

    Attributes
    ----------
    top, bottom : ndarray, shape (..., 3, 7) or (..., 3, 10)
        ∂tip/∂(stage errors), mm/rad and mm/mm; for a stage the calibration gives the load's
        compliance, ∂tip/∂(the seven errors, cf_x, cf_y, c_asym) of the deflected model
        (:func:`~trusbot.kinematics.compliance.deflection_jacobian` added), mm/(rad/mm) and mm.
    assembly : ndarray, shape (..., 3, 6)
        ∂tip/∂(δx_t … δz_b).
    needle : ndarray, shape (..., 3, 6)
        ∂tip/∂(needle driver errors), ``NeedleErrors.NAMES`` order.
    joints : ndarray, shape (..., 3, 8)
        ∂tip/∂q (the probe joints give zero columns; the needle rotation turns a
        calibrated eccentricity).
    t1, t2 : ndarray, shape (..., 3, 3)
        ∂tip/∂T1 = −l P and ∂tip/∂T2 = I + l P.
    guide_mm : ndarray, shape (..., 3), optional
        d = T2 − T1 of the model, mm.
    length_mm : ndarray, shape (...), optional
        The needle's length l beyond T2 along the guide, mm.
    """

    top: np.ndarray
    bottom: np.ndarray
    assembly: np.ndarray
    joints: np.ndarray
    t1: np.ndarray
    t2: np.ndarray
    needle: np.ndarray
    guide_mm: np.ndarray | None = None
    length_mm: np.ndarray | None = None

    def part(self, name: str) -> np.ndarray:
        """The Jacobian of one calibration part, by its name.

        Parameters
        ----------
        name : str
            ``"top"``, ``"bottom"``, ``"assembly"`` or ``"needle"``.

        Returns
        -------
        ndarray, shape (..., 3, k)
            That field: k = 7, 7, 6, 6 columns in the part's ``NAMES`` order.

        Raises
        ------
        ConfigError
            Any other name (the message names it and the choices).
        """
        return getattr(self, check_choice("part", name, ("top", "bottom", "assembly", "needle")))


def _needle_line_derivative(u: np.ndarray, s: np.ndarray, phi: np.ndarray, e: np.ndarray) -> np.ndarray:
    """∂(tip − T2)/∂u, (..., 3, 3), of the calibrated needle driver (kinematics.needle).

    tip − T2 = d(u)·L + e(u, φ), L = (1 + dscale)·s + ds0. With m = u × ŷ, n_a = m/|m|,
    n_b = n_a × u: ∂n_a/∂u = (I − n_a n_aᵀ) K / |m| (K = ∂m/∂u), ∂n_b/∂u = [n_a]ₓ − [u]ₓ ∂n_a/∂u;
    g = u + a n_a + b n_b, d = g/|g|: ∂d/∂u = (I − d dᵀ)(I + a ∂n_a/∂u + b ∂n_b/∂u)/|g|; the
    eccentricity e = c_a n_a + c_b n_b turns with them. At zero errors this is L (I − u uᵀ).
    """
    from ..calibration.registration import _skew
    K = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    m = np.stack([-u[..., 2], np.zeros_like(u[..., 0]), u[..., 0]], axis=-1)
    mn = np.linalg.norm(m, axis=-1)[..., None, None]
    n_a = m / mn[..., 0]
    n_b = np.cross(n_a, u)
    dNa = (np.eye(3) - n_a[..., :, None] * n_a[..., None, :]) @ K / mn
    dNb = _skew(n_a) - _skew(u) @ dNa
    a, b = e[2], e[3]
    g = u + a * n_a + b * n_b
    gn = np.linalg.norm(g, axis=-1)[..., None, None]
    d = g / gn[..., 0]
    D = (np.eye(3) - d[..., :, None] * d[..., None, :]) @ (np.eye(3) + a * dNa + b * dNb) / gn
    length = ((1.0 + e[1]) * s + e[0])[..., None, None]
    c, sn = np.cos(phi)[..., None, None], np.sin(phi)[..., None, None]
    ca, cb = e[4] * c + e[5] * sn, e[5] * c - e[4] * sn
    return length * D + ca * dNa + cb * dNb


def _stage_errors_jacobian(joints: np.ndarray, geometry, calibration: Calibration, stage: str) -> np.ndarray:
    """∂T/∂(stage parameters) (..., 2, 7), or (..., 2, 10) with the stage's compliance (the deflected model)."""
    errors = calibration.stage(stage)
    J = stage_jacobian_errors(joints, geometry, errors)
    compliance = compliance_of(calibration, stage)
    if compliance is None:
        return J
    rigid = np.concatenate([J, np.zeros(J.shape[:-1] + (3,))], axis=-1)
    return rigid + deflection_jacobian(joints, geometry, errors, compliance)


def tip_jacobians(joints: np.ndarray, geometry: RobotGeometry = RobotGeometry(),
                  calibration: Calibration | None = None) -> TipJacobians:
    """Analytic Jacobians of the needle tip at joints (..., 8), evaluated at a calibration.

    Parameters
    ----------
    joints : array_like, shape (..., 8)
        ``JOINT_NAMES`` order, rad and mm; not checked against the limits.
    geometry : RobotGeometry
        The designed geometry (stages, planes z_t, z_b in mm).
    calibration : Calibration, optional
        The errors the Jacobians are evaluated at (zero when omitted). The needle driver's
        errors enter the line derivative; the probe's play no part (the tip does not
        depend on the probe joints).

    Returns
    -------
    TipJacobians
        Every field with the joints' leading shape (...), base frame, units as the field says.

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
    e = cal.needle.as_array()
    s, phi = q[..., 7], q[..., 6]
    if np.any(e):
        MP = _needle_line_derivative(u, s, phi, e) @ P
    else:
        MP = s[..., None, None] * P
    A1, A2 = -MP, np.eye(3) + MP
    Jtop = A1[..., :, :2] @ _stage_errors_jacobian(q[..., 2:4], geometry.top, cal, "top")
    Jbot = A2[..., :, :2] @ _stage_errors_jacobian(q[..., 4:6], geometry.bottom, cal, "bottom")
    Jq = np.zeros(q.shape[:-1] + (3, 8))
    Jq[..., 2:4] = A1[..., :, :2] @ stage_jacobian_joints(q[..., 2:4], geometry.top, cal.top)
    Jq[..., 4:6] = A2[..., :, :2] @ stage_jacobian_joints(q[..., 4:6], geometry.bottom, cal.bottom)
    Jn = needle_tip_jacobian(t1, t2, s, phi, cal.needle)
    Jq[..., 7] = (1.0 + e[1]) * needle_direction(u, cal.needle)
    if e[4] or e[5]:  # ∂e(φ)/∂φ = ecc_a ∂e/∂ecc_a turned by 90°: −sin φ E + cos φ (u × E)
        n_a, n_b = needle_frame(u)
        c, sn = np.cos(phi)[..., None], np.sin(phi)[..., None]
        Jq[..., 6] = (e[4] * (-sn * n_a - c * n_b) + e[5] * (c * n_a - sn * n_b))
    return TipJacobians(Jtop, Jbot, np.concatenate([A1, A2], axis=-1), Jq, A1, A2, Jn, d,
                        (1.0 + e[1]) * s + e[0])


@dataclass(frozen=True)
class ImageTarget:
    """A target picked in a TRUS image plane, at the probe joints the image was taken at.

    Attributes
    ----------
    plane : {"sagittal", "transverse"}
        Which image the point was picked in.
    point_mm : ndarray, shape (2,)
        (u, v) in the sagittal image or (a, b) in the transverse one, mm.
    probe_rotation_rad, probe_translation_mm : float
        The probe joints when the image was taken, rad and mm.
    """

    plane: Literal["sagittal", "transverse"]
    point_mm: np.ndarray
    probe_rotation_rad: float
    probe_translation_mm: float

    def in_probe_frame(self, probe: ProbeGeometry = ProbeGeometry()) -> np.ndarray:
        """The image point in the probe's body frame {P}, (3,) mm (kinematics.probe's convention).

        Parameters
        ----------
        probe : ProbeGeometry
            Its ``sagittal_offset_mm`` and ``transverse_offset_mm`` place the image planes in {P}.

        Returns
        -------
        ndarray, shape (3,), mm
            (0, v, sagittal_offset − u) for a sagittal point, (a, b, transverse_offset) for a
            transverse one; coordinates along e_a, e_v, w from the probe tip.

        Raises
        ------
        ConfigError
            If ``plane`` is neither.

        Examples
        --------
        >>> ImageTarget("sagittal", np.array([45.0, 52.0]), 0.0, 40.0).in_probe_frame().tolist()
        [0.0, 52.0, 15.0]
        """
        u, v = np.asarray(self.point_mm, float).reshape(2)
        if self.plane == "sagittal":
            return np.array([0.0, v, probe.sagittal_offset_mm - u])
        if self.plane == "transverse":
            return np.array([u, v, probe.transverse_offset_mm])
        raise ConfigError(f"image plane must be 'sagittal' or 'transverse', not {self.plane!r}")


def ellipsoid(cov: np.ndarray, confidence: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Semi-axes (..., 3) mm, descending, and their unit directions (..., 3, 3) as columns.

    Parameters
    ----------
    cov : array_like, shape (..., 3, 3), mm²
        Symmetric covariances (only the lower triangle is read, by ``numpy.linalg.eigh``).
    confidence : float
        Probability inside the ellipsoid δᵀ Σ⁻¹ δ ≤ χ²₃(confidence); not checked here.

    Returns
    -------
    semi_axes : ndarray, shape (..., 3), mm
        sqrt(χ²₃(confidence) · λ_i), largest first; negative eigenvalues count as 0.
    axes : ndarray, shape (..., 3, 3)
        Unit eigenvectors, column i for semi-axis i.
    """
    k2 = float(stats.chi2.ppf(confidence, 3))
    w, V = np.linalg.eigh(np.asarray(cov, float))
    semi = np.sqrt(k2 * np.clip(w, 0.0, None))
    return semi[..., ::-1], V[..., :, ::-1]


def mahalanobis2(error: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """δᵀ Σ⁻¹ δ for errors (..., 3) and covariances (..., 3, 3).

    Parameters
    ----------
    error : array_like, shape (..., 3), mm
        Tip − target errors δ.
    cov : array_like, shape (..., 3, 3), mm²
        Their covariances Σ, invertible (a singular one raises numpy's ``LinAlgError``).

    Returns
    -------
    ndarray, shape (...)
        The squared Mahalanobis distance, dimensionless (χ²₃-distributed if δ ~ N(0, Σ)).
    """
    e = np.asarray(error, float)
    return np.einsum("...i,...i->...", e, np.linalg.solve(cov, e[..., None])[..., 0])


@dataclass(frozen=True)
class TipErrorBudget:
    """Predicted tip error at planned joints.

    Attributes
    ----------
    covariance_mm2 : ndarray, shape (..., 3, 3)
        Total covariance of tip − target, base frame.
    contributions : dict of Source to ndarray (..., 3, 3)
        ``calibration`` (the positioner's parameters), ``needle_driver``,
        ``probe_manipulator`` (an image-plane target), ``encoders``, ``pose_scatter``,
        ``model_error``, ``registration`` (:class:`~trusbot.uncertainty.sources.Source`):
        those the sources include.
    confidence : float
        Probability inside the ellipsoid, in (0, 1).
    semi_axes_mm : ndarray, shape (..., 3)
        Of the ``confidence`` ellipsoid, descending.
    axes : ndarray, shape (..., 3, 3)
        Their directions (columns).
    assumptions : tuple of Assumption
        What was assumed where the inputs said nothing.
    sources : dict of str to str
        What the budget includes, per source: the origin of each part's parameter
        covariance (``covariance``, ``std``, ``tolerances``, ``given``), ``included``
        for the others; a source it leaves out is not a key.
    """

    covariance_mm2: np.ndarray
    contributions: dict[Source, np.ndarray]
    confidence: float
    semi_axes_mm: np.ndarray
    axes: np.ndarray
    assumptions: tuple[Assumption, ...] = ()
    sources: dict[str, str] = field(default_factory=dict)

    @property
    def radius_mm(self) -> np.ndarray:
        """Largest semi-axis of the ellipsoid: the tip error at ``confidence``, mm.

        Returns
        -------
        ndarray, shape (...), mm
            ``semi_axes_mm[..., 0]``.
        """
        return self.semi_axes_mm[..., 0]

    def contains(self, error_mm: np.ndarray) -> np.ndarray:
        """Whether tip − target errors (..., 3) lie inside the ellipsoid.

        Parameters
        ----------
        error_mm : array_like, shape (..., 3), mm
            Tip − target, base frame; broadcast against the budget's batch shape.

        Returns
        -------
        ndarray of bool, shape (...)
            δᵀ Σ⁻¹ δ ≤ χ²₃(confidence) (the boundary counts as inside).
        """
        return mahalanobis2(error_mm, self.covariance_mm2) <= stats.chi2.ppf(self.confidence, 3)

    def contribution_radii_mm(self) -> dict[str, float | np.ndarray]:
        """Each source's own radius at ``confidence`` (as if it were the only one), mm, per plan.

        Returns
        -------
        dict of str to float or ndarray, shape (...)
            ``str(Source)``: sqrt(χ²₃(confidence) · λ_max) of that contribution, mm: a float
            for a single budget, one value per plan (the budget's batch shape) for a batch.
        """
        k2 = float(stats.chi2.ppf(self.confidence, 3))
        shape = np.shape(self.radius_mm)
        out: dict[str, float | np.ndarray] = {}
        for k, C in self.contributions.items():
            r = np.broadcast_to(np.sqrt(k2 * np.maximum(np.linalg.eigvalsh(C)[..., -1], 0.0)), shape)
            out[str(k)] = float(r) if r.ndim == 0 else r.copy()
        return out

    def to_dict(self) -> dict:
        """JSON form of the budget; a batch gives nested lists (one entry per plan).

        ``tip_error_mm`` is the radius at ``confidence`` whatever that is, and
        ``contributions_mm`` each source's; at 0.95 (every budget trusbot prints) they are also
        given under their names of earlier releases, ``tip_error_95_mm`` and
        ``contributions_95_mm`` (aliases, the ``plan --json`` contract).

        Returns
        -------
        dict
            ``tip_error_mm`` (mm; a list of shape (...) for a batch), ``confidence``,
            ``tip_covariance_mm2`` ((..., 3, 3) nested lists, mm²), ``ellipsoid_semi_axes_mm``
            ((..., 3), mm), ``ellipsoid_axes`` ((..., 3, 3): row i is the direction of
            semi-axis i), ``contributions_mm`` (source: mm, a list per plan for a batch),
            ``sources``, ``assumptions`` (their texts); plus the two aliases at 0.95.
        """
        radii = {k: np.asarray(v).tolist() for k, v in self.contribution_radii_mm().items()}
        out = {
            "tip_error_mm": np.asarray(self.radius_mm, float).tolist(),
            "confidence": self.confidence,
            "tip_covariance_mm2": np.asarray(self.covariance_mm2).tolist(),
            "ellipsoid_semi_axes_mm": np.asarray(self.semi_axes_mm).tolist(),
            "ellipsoid_axes": np.swapaxes(np.asarray(self.axes), -1, -2).tolist(),
            "contributions_mm": radii,
            "sources": {str(k): v for k, v in self.sources.items()},
            "assumptions": [str(a) for a in self.assumptions],
        }
        if abs(self.confidence - 0.95) < 1e-12:
            out["tip_error_95_mm"] = out["tip_error_mm"]
            out["contributions_95_mm"] = dict(radii)
        return out


def _sandwich(J: np.ndarray, C: np.ndarray) -> np.ndarray:
    return J @ C @ np.swapaxes(J, -1, -2)


def _parameter_jacobians(J: TipJacobians, parts) -> dict[str, np.ndarray]:
    return {part: (J.needle if part == "needle" else J.part(part)) for part in parts}


def _robot_noise(J: TipJacobians, sources: ErrorSources) -> dict[Source, np.ndarray]:
    """The non-parametric robot error at joints: encoder quantisation, pose scatter, model error."""
    out: dict[Source, np.ndarray] = {}
    if sources.joint_resolution is not None:
        Q = np.diag(sources.joint_resolution**2 / 12.0)
        out[Source.ENCODERS] = _sandwich(J.joints, Q)
    A1, A2 = J.t1[..., :, :2], J.t2[..., :, :2]
    P1, P2 = A1 @ np.swapaxes(A1, -1, -2), A2 @ np.swapaxes(A2, -1, -2)
    s_t, s_b = sources.pose_sigma_mm.get("top", 0.0), sources.pose_sigma_mm.get("bottom", 0.0)
    m = sources.model_sigma_mm
    # the tip swings on a sphere about T2: in-plane scatter lifts it to second order (_guide_second_order)
    pose2 = _guide_second_order(J, s_t**2 + s_b**2)
    out[Source.POSE_SCATTER] = s_t**2 * P1 + s_b**2 * P2 + pose2
    if m:
        axes = sources.model_tip_axes_mm
        tip = np.diag(np.square(axes)) if axes is not None else m.get("tip", 0.0) ** 2 * np.eye(3)
        both2 = _guide_second_order(J, s_t**2 + s_b**2 + m.get("top", 0.0) ** 2 + m.get("bottom", 0.0) ** 2)
        out[Source.MODEL_ERROR] = (m.get("top", 0.0) ** 2 * P1 + m.get("bottom", 0.0) ** 2 * P2
                                   + tip + both2 - pose2)
    return out


def _guide_second_order(J: TipJacobians, variance_mm2: float) -> np.ndarray:
    """The tip's second-order error (..., 3, 3), mm², from isotropic in-plane scatter of T1 and T2.

    tip = T2 + l u(d), d = T2 − T1, u = d/|d|: a stage end's in-plane error δ tilts the guide and
    the tip, l beyond T2 on it, swings on a sphere about T2, so it also moves back along u by
    l |δ⊥|²/(2|d|²), always the same way: a bias no first-order term has. With δd = δT2 − δT1 ~
    N(0, C), C = ``variance_mm2`` (σ_top² + σ_bottom²) in the stage planes (x, y), and
    ∂²u_a/∂d_j∂d_k = (3 u_a u_j u_k − δ_aj u_k − δ_ak u_j − δ_jk u_a)/|d|², H_a = l ∂²u_a/∂d²,
    the term is ½ tr(H_a C H_b C) + β_a β_b with the mean β_a = ½ tr(H_a C) (as
    :func:`_second_order`). For 1-mm scatter (the ``paper`` scenario) and l = 90 mm it is 0.02 mm
    along a vertical needle, twice the first order's 0.01 mm there.
    """
    if J.guide_mm is None or J.length_mm is None or variance_mm2 <= 0:
        return np.zeros(J.t1.shape)
    d = J.guide_mm
    n = np.linalg.norm(d, axis=-1)[..., None, None, None]
    u = d / n[..., 0, 0]
    eye = np.eye(3)
    H = (3.0 * np.einsum("...a,...j,...k->...ajk", u, u, u) - np.einsum("aj,...k->...ajk", eye, u)
         - np.einsum("ak,...j->...ajk", eye, u) - np.einsum("jk,...a->...ajk", eye, u)) / n**2
    H = H * np.asarray(J.length_mm, float)[..., None, None, None]
    C = variance_mm2 * np.diag([1.0, 1.0, 0.0])
    HC = H @ C
    bias = 0.5 * np.einsum("...ajj->...a", HC)
    return 0.5 * np.einsum("...ajk,...bkj->...ab", HC, HC) + bias[..., :, None] * bias[..., None, :]


def _registration_gain(reg: Registration, target_mm: np.ndarray) -> np.ndarray:
    """L_k = J_t M⁻¹ J_kᵀ (..., N, 3, 3): how fiducial k's base-side error moves a planned target."""
    from ..calibration.registration import _skew
    F = reg.fiducials_base_mm
    c = F.mean(axis=0)
    Jk = np.concatenate([np.broadcast_to(np.eye(3), (F.shape[0], 3, 3)), -_skew(F - c)], axis=-1)
    Minv = np.linalg.inv(np.einsum("kij,kil->jl", Jk, Jk))
    St = _skew(np.asarray(target_mm, float) - c)
    Jt = np.concatenate([np.broadcast_to(np.eye(3), St.shape), -St], axis=-1)
    return np.einsum("...ij,jl,kml->...kim", Jt, Minv, Jk)


def _image_covariance(reg: Registration, W: np.ndarray, parts: dict) -> np.ndarray:
    """The image's localisation covariance (3, 3), base frame, mm², of needle-tip fiducials.

    A given FLE is the registration's (per image axis, turned into the base frame, when it was
    given so). An estimated one is what the residuals leave over
    once the robot's share is taken out: E[SSR] = tr(R C) with R = I − J M⁻¹ Jᵀ the rigid
    fit's residual operator (3N × 3N) and C the fiducials' joint covariance (the parameter
    errors G Σ Gᵀ, correlated between fiducials, plus each one's scatter W_k and σ² I); the
    rigid share of a shared error leaves no residual, so it must not be subtracted (the
    independent estimate of :func:`~trusbot.calibration.registration.register` does).
    """
    if reg.sigma_source.startswith("given"):
        if reg.image_sigma_axes_mm is not None:
            R = reg.base_from_image[:3, :3]
            return R @ np.diag(reg.image_sigma_axes_mm**2) @ R.T
        return float(reg.image_sigma_mm) ** 2 * np.eye(3)
    from ..calibration.registration import _skew
    F = reg.fiducials_base_mm
    n = F.shape[0]
    J = np.concatenate([np.broadcast_to(np.eye(3), (n, 3, 3)), -_skew(F - F.mean(axis=0))], axis=-1)
    J = J.reshape(3 * n, 6)
    R = np.eye(3 * n) - J @ np.linalg.solve(J.T @ J, J.T)
    C = np.zeros((3 * n, 3 * n))
    for G, Sigma in parts.values():
        Gs = G.reshape(3 * n, -1)
        C += Gs @ Sigma @ Gs.T
    for k in range(n):
        C[3 * k:3 * k + 3, 3 * k:3 * k + 3] += W[k]
    r = np.asarray(reg.residuals_mm, float).reshape(-1)
    return max(float(r @ r - np.trace(R @ C)) / (3 * n - 6), 0.0) * np.eye(3)


def _second_order(jacobian, x0: np.ndarray, C: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """The second-order part of a point's error covariance (3, 3), mm², for parameters x ~ N(x0, C).

    With f(x0 + δ) ≈ f + J δ + ½ δᵀ H_a δ per component a: Cov[f_a, f_b] = (J C Jᵀ)_ab +
    ½ tr(H_a C H_b C), and the mean is off by β_a = ½ tr(H_a C); the budget is zero-mean, so β βᵀ
    is added too (the mean-square error). H by central differences of the analytic ``jacobian``
    (x ↦ (3, p)), 2p evaluations. It matters where parameters are known only to their tolerances
    and the lever is long: the probe's zero offsets ``dalpha`` (±0.02 rad) and ``ds`` (±1 mm), which
    a marker cannot see, put 0.01-0.02 mm on a sagittal target's thinnest axis, five times the
    first-order 0.004 mm there.
    """
    p = x0.size
    steps = h * np.eye(p)
    H = np.stack([(jacobian(x0 + steps[i]) - jacobian(x0 - steps[i])) / (2.0 * h) for i in range(p)], axis=-1)
    HC = H @ C  # (3, p, p): H_a C
    bias = 0.5 * np.einsum("ajj->a", HC)
    return 0.5 * np.einsum("ajk,bkj->ab", HC, HC) + np.outer(bias, bias)


def tip_error_budget(joints: np.ndarray, sources: ErrorSources, *,
                     geometry: RobotGeometry = RobotGeometry(), calibration: Calibration | None = None,
                     target_mm: np.ndarray | None = None, image_target: ImageTarget | None = None,
                     confidence: float = 0.95) -> TipErrorBudget:
    """Propagate every error source to the tip at planned joints (module notes).

    Parameters
    ----------
    joints : array_like, shape (..., 8)
        Planned joints (a :class:`~trusbot.planning.Plan`'s ``joints``), rad and mm.
    sources : ErrorSources
        The covariances (parameters, pose scatter, model error), the encoders' resolution
        and the registration to propagate (:func:`~trusbot.uncertainty.sources.sources_from_calibration`).
    geometry : RobotGeometry
        The designed geometry the Jacobians are taken with.
    calibration : Calibration, optional
        The model the plan used (the Jacobians are evaluated at it).
    target_mm : array_like, shape (..., 3), optional
        Target in the base frame, for the registration term (default: the model's tip).
    image_target : ImageTarget, optional
        The target was picked in a TRUS image plane (a single plan): the probe
        manipulator's covariance (``sources.parameter_covariance["probe"]``) and its
        encoders enter the budget.
    confidence : float
        Of the ellipsoid (0.95).

    Returns
    -------
    TipErrorBudget
        Covariances (..., 3, 3) mm² of tip − target, base frame, their sum and its
        ``confidence`` ellipsoid. A part of ``sources.parameter_covariance`` left out is not in
        it; the probe's covariance enters only with ``image_target``.

    Raises
    ------
    ConfigError
        If ``confidence`` is not in (0, 1), or ``image_target`` is given with a batch of joints.
    """
    if not 0 < confidence < 1:
        raise ConfigError(f"confidence {confidence} must lie in (0, 1)")
    cal = calibration or Calibration()
    J = tip_jacobians(joints, geometry, cal)
    shape = J.joints.shape[:-1]
    covs = sources.parameter_covariance
    robot_parts = [p for p in (*PARTS, "needle") if p in covs]
    G = _parameter_jacobians(J, robot_parts)
    for part in robot_parts:
        if covs[part].shape[-1] != G[part].shape[-1]:
            raise ConfigError(f"the {part} part's covariance is {covs[part].shape[-1]} x {covs[part].shape[-1]} but "
                              f"the calibration planned with has {G[part].shape[-1]} {part} parameters (a stage "
                              "with the load's compliance has 10): sources and calibration do not belong together")
    contrib: dict[Source, np.ndarray] = {}
    included: dict[str, str] = {}
    reg = sources.registration
    noise = _robot_noise(J, sources)
    widen = 1.0
    target = np.zeros(3)
    if reg is not None:
        if target_mm is None:
            from ..kinematics.robot import robot_fk
            target_mm = robot_fk(joints, geometry, cal).needle_tip_mm
        target = np.asarray(target_mm, float)
        # an estimated FLE makes the error Student-like: widen to the F quantile (ν = 3N − 6)
        if math.isfinite(reg.dof):
            widen = (3.0 * float(stats.f.ppf(confidence, 3, reg.dof))
                     / float(stats.chi2.ppf(confidence, 3)))
    joint_fiducials = reg is not None and sources.fiducial_joints is not None
    if joint_fiducials:
        # needle-tip fiducials: the registration shares the robot's parameter error (module notes)
        assert reg is not None and sources.fiducial_joints is not None
        L = _registration_gain(reg, target)
        JF = tip_jacobians(sources.fiducial_joints, geometry, cal)
        GF = _parameter_jacobians(JF, robot_parts)
        G = {part: G[part] - np.einsum("...kij,kjl->...il", L, GF[part]) for part in robot_parts}
        W = np.sum(np.stack(list(_robot_noise(JF, sources).values())), axis=0)
        image_cov = _image_covariance(reg, W, {p: (GF[p], covs[p]) for p in robot_parts})
        # only the image's σ² was estimated from these residuals (3N − 6 dof): it alone is widened
        # to the F quantile; the robot's share W comes from its calibrations
        fiducial_noise = W + widen * image_cov
        contrib_reg = np.einsum("...kij,kjl,...kml->...im", L, fiducial_noise, L)
    elif reg is not None:
        contrib_reg = widen * reg.tre_covariance(target)
    calib = np.zeros(shape[:-1] + (3, 3))
    for part in robot_parts:
        if part == "needle":
            contrib[Source.NEEDLE_DRIVER] = _sandwich(G[part], covs[part])
        else:
            calib = calib + _sandwich(G[part], covs[part])
        included[part] = sources.origin.get(part, "given")
    contrib[Source.CALIBRATION] = calib
    if image_target is not None and "probe" in covs:
        if shape[:-1] != ():
            raise ConfigError("an image-plane target budgets a single plan (joints of shape (8,))")
        m = image_target.in_probe_frame(geometry.probe)
        Jp = probe_point_jacobian(m, image_target.probe_rotation_rad, image_target.probe_translation_mm,
                                  geometry.probe, cal.probe)
        contrib[Source.PROBE_MANIPULATOR] = _sandwich(Jp, covs["probe"]) + _second_order(
            lambda x: probe_point_jacobian(m, image_target.probe_rotation_rad, image_target.probe_translation_mm,
                                           geometry.probe, x), cal.probe.as_array(), covs["probe"])
        included["probe"] = sources.origin.get("probe", "given")
        if sources.joint_resolution is not None:
            # the probe's encoders: ∂point/∂α = ∂/∂dalpha, ∂point/∂s = ∂/∂ds
            res = sources.joint_resolution[:2]
            Jq = Jp[:, 7:9]
            noise = {**noise, Source.ENCODERS: noise[Source.ENCODERS] + _sandwich(Jq, np.diag(res**2 / 12.0))}
    contrib.update(noise)
    if sources.joint_resolution is not None:
        included["encoders"] = "included"
    included["pose_scatter"] = "included" if any(sources.pose_sigma_mm.values()) else "zero"
    if Source.MODEL_ERROR in contrib:
        included["model_error"] = ", ".join(f"{k} {v:.3g} mm" for k, v in sources.model_sigma_mm.items())
    if reg is not None:
        contrib[Source.REGISTRATION] = contrib_reg
        included["registration"] = "needle-tip fiducials, jointly" if joint_fiducials else "independent"
    total = np.sum(np.stack(list(contrib.values())), axis=0)
    semi, axes = ellipsoid(total, confidence)
    if image_target is None:  # the probe's covariance concerns image-plane targets only
        notes = sources.assumptions_about(excluding=(Topic.PROBE,))
    else:  # the probe's calibration maps the image point: no registration is involved
        notes = sources.assumptions_about(excluding=(Topic.REGISTRATION,))
        notes += (Assumption(f"target picked in the {image_target.plane} image: its error is the probe "
                             "manipulator's (calibration and encoders); the point is taken as picked exactly",
                             Topic.IMAGE_TARGET),)
    return TipErrorBudget(total, contrib, confidence, semi, axes, notes, included)


def robot_tip_covariance(joints: np.ndarray, sources: ErrorSources, *,
                         geometry: RobotGeometry = RobotGeometry(),
                         calibration: Calibration | None = None) -> np.ndarray:
    """The robot's own tip-error covariance at joints (..., 8), without registration, (..., 3, 3).

    What the needle-tip fiducials of a registration carry on their base-frame side
    (``base_covariance_mm2`` of :func:`~trusbot.calibration.registration.register`).

    Parameters
    ----------
    joints : array_like, shape (..., 8)
        Joints (rad and mm), e.g. those that put the tip at each fiducial.
    sources : ErrorSources
        Its registration and fiducial joints are ignored.
    geometry : RobotGeometry
        The designed geometry.
    calibration : Calibration, optional
        The model the Jacobians are evaluated at.

    Returns
    -------
    ndarray, shape (..., 3, 3), mm²
        The total of :func:`tip_error_budget` without the registration term (parameters,
        needle driver, encoders, pose scatter, model error; no probe term).
    """
    robot_only = dataclasses.replace(sources, registration=None, fiducial_joints=None)
    return tip_error_budget(joints, robot_only, geometry=geometry, calibration=calibration).covariance_mm2


@dataclass(frozen=True)
class BudgetedPlan:
    """A plan and its predicted tip error.

    Attributes
    ----------
    plan : Plan
        The eight joints (:func:`~trusbot.planning.plan`).
    budget : TipErrorBudget
        Of those joints, for the target as it was given (module notes).
    reason : str or None
        Where a part is uncalibrated, why the budget is as large as it is
        (:func:`largest_uncalibrated_term`).
    """

    plan: Plan
    budget: TipErrorBudget
    reason: str | None = None


def plan_with_budget(target_mm: np.ndarray | None = None, *, image_mm: np.ndarray | None = None,
                     image_target: ImageTarget | None = None, registration: Registration | None = None,
                     geometry: RobotGeometry = RobotGeometry(), calibration: Calibration | None = None,
                     joint_resolution: np.ndarray | None, fiducial_joints: np.ndarray | None = None,
                     entry: np.ndarray | None = None, direction: np.ndarray | None = None,
                     current: np.ndarray | None = None, confidence: float = 0.95,
                     sources: ErrorSources | None = None) -> BudgetedPlan:
    """Plan a target and predict its tip error: the one way every caller (CLI, BRP, demo) asks.

    Parameters
    ----------
    target_mm : array_like, shape (3,), mm, optional
        A target in the base frame (no registration error: it was not picked in an image).
    image_mm : array_like, shape (3,), mm, optional
        Instead: a target picked in the registered 3-D image; ``registration`` maps it and its
        TRE enters the budget.
    image_target : ImageTarget, optional
        Instead: a target picked in a TRUS image plane; the probe's calibration maps it.
    registration : Registration, optional
        Needed by ``image_mm`` (and only used with it).
    geometry : RobotGeometry
        The designed geometry planned with.
    calibration : Calibration, optional
        The model planned with; its uncertainty (``CalibrationUncertainty``) gives the budget.
    joint_resolution : ndarray, shape (8,), or None
        One encoder count of each joint of the drives that execute the plan (rad or mm);
        keyword-only and without a default, so that no caller leaves the encoders out by
        omission (None leaves them out, said in ``assumptions``).
    fiducial_joints : ndarray, shape (N, 8), optional
        For needle-tip fiducials whose registration does not carry them.
    entry, direction, current
        As :func:`~trusbot.planning.plan`.
    confidence : float
        Of the ellipsoid (0.95).
    sources : ErrorSources, optional
        Instead of the calibration's own (:func:`~trusbot.uncertainty.sources.sources_from_calibration`
        of the arguments above): for a study that switches a term off (bench/uncertainty.py's
        ablation). Every product path (CLI, BRP, demo) leaves it None.

    Returns
    -------
    BudgetedPlan
        The plan, its :class:`TipErrorBudget` (batch shape ()) and, where a part is at its
        tolerances, :func:`largest_uncalibrated_term`'s sentence.

    Raises
    ------
    UnreachableError
        As :func:`~trusbot.planning.plan`.
    ConfigError
        Not exactly one of ``target_mm``, ``image_mm``, ``image_target``; ``image_mm``
        without ``registration``.
    """
    if sum(x is not None for x in (target_mm, image_mm, image_target)) != 1:
        raise ConfigError("plan_with_budget needs exactly one of target_mm, image_mm, image_target")
    cal = calibration or Calibration()
    kwargs: dict = dict(entry=entry, geometry=geometry, calibration=cal, current=current)
    if direction is not None:
        kwargs["direction"] = direction
    reg = None
    if image_mm is not None:
        if registration is None:
            raise ConfigError("a target picked in the 3-D image (image_mm) needs its registration")
        reg = registration
        p = plan(registration.to_base(np.asarray(image_mm, float)), **kwargs)
    elif image_target is not None:
        p = plan_from_image(image_target.point_mm, image_target.plane, image_target.probe_rotation_rad,
                            image_target.probe_translation_mm, **kwargs)
    else:
        p = plan(target_mm, **kwargs)
    if sources is None:
        sources = sources_from_calibration(cal, joint_resolution=joint_resolution, registration=reg,
                                           fiducial_joints=fiducial_joints if reg is not None else None)
    budget = tip_error_budget(p.joints, sources, geometry=geometry, calibration=cal, target_mm=p.target_mm,
                              image_target=image_target, confidence=confidence)
    return BudgetedPlan(p, budget, largest_uncalibrated_term(p.joints, sources, geometry=geometry,
                                                             calibration=cal, confidence=confidence))


def largest_uncalibrated_term(joints: np.ndarray, sources: ErrorSources, *,
                              geometry: RobotGeometry = RobotGeometry(),
                              calibration: Calibration | None = None, confidence: float = 0.95) -> str | None:
    """Why an uncalibrated budget is as large as it is: its largest part in words, or None.

    Of the positioner and needle parts whose uncertainty is the manufacturing tolerances
    (``origin`` ``tolerances``), the one with the largest radius alone at ``confidence``; within
    it, the parameters by how far one standard deviation of each moves the tip along that
    part's largest axis v, |(Gᵀ v)_i| σ_i (mm). For a stage it is its link lengths: ρ(Δ) =
    r cos(Δ/2) − (d1 + 2 d2) √(1 − (r/d1)² sin²(Δ/2)) depends on r/d1 through a root that
    vanishes at the singular Δ = 2 asin(d1/r) (54°, the workspace reaches 50°), so there
    ∂ρ/∂d1 ≈ −5 and ∂ρ/∂r ≈ +3: each millimetre of link error moves the stage end by several.

    Parameters
    ----------
    joints : array_like, shape (8,)
        One plan's joints.
    sources, geometry, calibration, confidence
        As :func:`tip_error_budget`.

    Returns
    -------
    str or None
        One sentence: the part, its radius alone at ``confidence`` (mm) and its three
        parameters that move the tip most (mm per sd); None when no positioner or needle
        part is at its tolerances. The probe is never named.

    Raises
    ------
    ShapeError
        If ``joints`` is not a single plan's (8,).
    """
    cal = calibration or Calibration()
    J = tip_jacobians(joints, geometry, cal)
    if J.joints.shape != (3, 8):
        raise ShapeError("largest_uncalibrated_term explains a single plan (joints of shape (8,))")
    k2 = float(stats.chi2.ppf(confidence, 3))
    names = {**PARTS, "needle": NeedleErrors.NAMES}
    best = None
    for part in names:
        if part not in sources.parameter_covariance or sources.origin.get(part) != Origin.TOLERANCES:
            continue
        G = J.needle if part == "needle" else J.part(part)
        C = sources.parameter_covariance[part]
        w, V = np.linalg.eigh(_sandwich(G, C))
        radius = math.sqrt(k2 * max(w[-1], 0.0))
        if best is None or radius > best[1]:
            best = (part, radius, np.abs(G.T @ V[:, -1]) * np.sqrt(np.diag(C)))
    if best is None:
        return None
    part, radius, moves = best
    order = np.argsort(moves)[::-1][:3]
    listed = ", ".join(f"δ{names[part][i].removeprefix('d').replace('theta', 'θ')} {moves[i]:.2g} mm" for i in order)
    what = {"top": "the top stage's", "bottom": "the bottom stage's", "assembly": "the assembly's",
            "needle": "the needle driver's"}[part]
    why = ("; near its singular Δ = 2 asin(d1/r) a scissor stage's end moves several mm per mm of "
           "link-length error, so a robot built to these tolerances can miss by this much"
           if part in ("top", "bottom") else "")
    return (f"uncalibrated: the largest term is {what} manufacturing tolerances, {radius:.3g} mm alone "
            f"(1 sd of each moves the tip by {listed}){why}. Calibrate it to know where this robot's tip goes")
