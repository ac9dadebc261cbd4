"""Image-to-robot registration from fiducials: closed-form rigid fit, FRE, TRE, outliers.

Points seen in the TRUS image, ``p_k`` (image frame {I}), and known in the robot's
base frame, ``q_k`` (e.g. the needle tip at several robot poses, by forward
kinematics), give the rigid transform ``base_from_image`` = (R, t) with
``q ≈ R p + t`` by the closed-form least-squares fit of Arun, Huang & Blostein
(1987) / Umeyama (1991): with centred points P, Q and H = Pᵀ Q = U S Vᵀ,
R = V diag(1, 1, det(V Uᵀ)) Uᵀ (the last factor fixes a reflection that noisy or
nearly planar fiducials would otherwise give), t = q̄ − R p̄.

Errors (Fitzpatrick, West & Maurer 1998; isotropic fiducial localisation error of
σ per axis, FLE² = 3σ² the expected squared 3-D error):

- FRE, the RMS distance of the fitted fiducials, has E[FRE²] = (1 − 2/N) FLE², so
  σ̂² = Σ|residual|² / (3N − 6) estimates σ² from the data;
- to first order the fit's translation at the fiducial centroid, τ, and its small
  rotation, ω, are independent: Cov τ = σ²/N · I, Cov ω = σ² (Σ_k |r_k|² I − r_k r_kᵀ)⁻¹
  (r_k the fiducials about their centroid, base frame); the error at a target r
  (about the centroid) is δ = τ + ω × r, so Cov δ = σ²/N I + [r]ₓ Cov ω [r]ₓᵀ, whose
  trace is Fitzpatrick's TRE²(r) ≈ FLE²/N (1 + 1/3 Σ_k d_k²/f_k²) (d_k the target's
  distance from principal axis k of the fiducials, f_k the fiducials' RMS distance
  from it);
- each fiducial is checked by its leave-one-out residual e_k (fit without it, map
  its image point): without an error of its own, e_k ~ N(0, σ² I + Cov δ_(−k)(r_k)),
  so |e_k|² / (3 σ̂²_(−k) (1 + g_k)) follows F(3, 3(N − 1) − 6) (externally
  studentised; g_k = tr Cov δ_(−k)(r_k) / (3σ²)); a fiducial beyond the
  Bonferroni-corrected 1 − α quantile is named, the worst first, and set aside
  before the others are judged again (a bad fiducial spoils their fits). With an
  a-priori FLE the chi-square(3) quantile and that σ are used instead.

With the needle tip as fiducial, the base-frame side carries the robot's own error at
each pose, which lies mostly in the stage planes; given that model
(``base_covariance_mm2``, from :func:`trusbot.uncertainty.robot_tip_covariance`), each
fiducial's FLE covariance is it plus an isotropic image part σ_img² I, σ_img estimated
as what the residuals leave over (E[SSR] ≈ (3N − 6)/(3N) Σ_k tr FLE_k), and the TRE
follows the first-order anisotropic formula (:func:`tre_covariance`).

An ultrasound image localises worse along its elevation (slice) axis than in its plane (TRUS:
σ ≈ 0.15, 0.15, 0.6 mm), so without a robot-side model the FLE is per axis of the image frame,
D = diag(σ_x², σ_y², σ_z²): given (``fle_mm`` of three values), or estimated from the residuals
expressed in the image frame. With the rigid fit's residual operator R = I − J (JᵀJ)⁻¹ Jᵀ
(3N × 3N, J_k = [I, −[p_k − p̄]ₓ]) the residual sums per axis have E[S_a] = Σ_b M_ab σ_b²,
M_ab = Σ_{k,l} R_{(k,a),(l,b)}², solved for σ² (an isotropic σ is the special case, and
tr M = 3N − 6). Each fiducial's leave-one-out residual e (image frame) is then judged by
eᵀ (D + Cov δ_(−k))⁻¹ e: χ²₃ with a given D; with D estimated from the m = N − 1 others, 3 F(3, m − 3)
(each σ² has about m − 2 degrees of freedom; one fewer allows for three variances being noisier than
their mean): the false-alarm rate holds whatever the image's shape (TRUS-like σ = 0.15, 0.15, 0.6 mm,
α = 1 %: 0.3–1.8 % of outlier-free sets for N = 8–24, against 14–16 % with one σ for all axes).

The 3-D image frame is that of the ultrasound volume (3D Slicer's RAS); the BRP
``CLB_`` message carries ``image_from_base``, the inverse of ``base_from_image``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy import stats

from ..errors import ConfigError, RegistrationError
from ..io.fiducials import MAX_FIDUCIAL_MM

__all__ = ["RegistrationError", "FiducialCheck", "Registration", "rigid_fit", "register",
           "tre_covariance", "predicted_tre_mm", "transform_points", "invert_transform"]

#: A fiducial configuration whose smallest principal spread is below this (mm) is collinear.
_COLLINEAR_MM = 1e-6


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4×4 rigid transform to points (..., 3), mm.

    Parameters
    ----------
    T : array_like, shape (4, 4)
        ``b_from_a``: rotation ``T[:3, :3]``, translation ``T[:3, 3]`` (mm); the last row is not read.
    points : array_like, shape (..., 3), mm
        Points in frame a.

    Returns
    -------
    ndarray, shape (..., 3), mm
        R p + t, the points in frame b.
    """
    T = np.asarray(T, float)
    return np.asarray(points, float) @ T[:3, :3].T + T[:3, 3]


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of a 4×4 rigid transform (Rᵀ, −Rᵀ t).

    Parameters
    ----------
    T : array_like, shape (4, 4)
        A rigid transform (R orthonormal; not checked), translation in mm.

    Returns
    -------
    ndarray, shape (4, 4)
        ``a_from_b`` for ``T`` = ``b_from_a``; exact for a rotation R (uses Rᵀ, not an inverse).
    """
    T = np.asarray(T, float)
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def rigid_fit(image_mm: np.ndarray, base_mm: np.ndarray) -> np.ndarray:
    """Least-squares rigid transform ``base_from_image`` (4×4) of paired points.

    Parameters
    ----------
    image_mm, base_mm : array_like, shape (N, 3), mm
        The same N ≥ 3 non-collinear points in the image and in the base frame.

    Returns
    -------
    ndarray, shape (4, 4)
        ``base ≈ R image + t``; R a proper rotation (det +1).

    Raises
    ------
    RegistrationError
        Fewer than 3 points, shapes that differ, non-finite values, collinear points.

    Examples
    --------
    >>> import numpy as np
    >>> p = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10.0]])
    >>> T = rigid_fit(p, p + [1.0, 2.0, 3.0])
    >>> np.round(T[:3, 3], 6).tolist(), bool(np.allclose(T[:3, :3], np.eye(3)))
    ([1.0, 2.0, 3.0], True)
    """
    P, Q = _check_pairs(image_mm, base_mm)
    p_bar, q_bar = P.mean(axis=0), Q.mean(axis=0)
    H = (P - p_bar).T @ (Q - q_bar)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = q_bar - R @ p_bar
    return T


def _check_pairs(image_mm, base_mm, lines: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    P = np.asarray(image_mm, float)
    Q = np.asarray(base_mm, float)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape != Q.shape:
        raise RegistrationError(f"fiducials must be two (N, 3) arrays of the same shape, got "
                                f"{P.shape} and {Q.shape}")
    if P.shape[0] < 3:
        raise RegistrationError(f"{P.shape[0]} fiducials; a rigid registration needs at least 3 "
                                "non-collinear ones (4 or more to check each)")
    for name, X in (("image", P), ("base", Q)):
        bad = ~(np.abs(X) <= MAX_FIDUCIAL_MM)  # True for NaN; a huge one would overflow the fit
        if bad.any():
            i, k = (int(v) for v in np.argwhere(bad)[0])
            where = f"fiducial {i + 1}" + ("" if lines is None else f" (line {int(np.asarray(lines)[i])})")
            raise RegistrationError(
                f"{where}: its {name} {'xyz'[k]} = {X[i, k]} mm is not a finite coordinate within "
                f"{MAX_FIDUCIAL_MM:g} mm of the origin; {int(bad.any(axis=1).sum())} such fiducials "
                "(fiducial coordinates must be finite numbers)")
    for name, X in (("image", P), ("base", Q)):
        s = np.linalg.svd(X - X.mean(axis=0), compute_uv=False)
        if s[1] < _COLLINEAR_MM:
            raise RegistrationError(
                f"the fiducials are collinear in the {name} frame (second principal spread "
                f"{s[1]:.3g} mm): a rotation about their line is undetermined")
    return P, Q


def _rotation_information(r: np.ndarray) -> np.ndarray:
    """Σ_k |r_k|² I − r_k r_kᵀ for centred points r (N, 3): the inverse of Cov ω / σ²."""
    return np.sum(r * r) * np.eye(3) - r.T @ r


def _skew(v: np.ndarray) -> np.ndarray:
    """[v]ₓ for v (..., 3), shape (..., 3, 3)."""
    v = np.asarray(v, float)
    z = np.zeros(v.shape[:-1])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def tre_covariance(targets_base_mm: np.ndarray, fiducials_base_mm: np.ndarray,
                   sigma_mm: float | None = None, *,
                   fle_covariance_mm2: np.ndarray | None = None) -> np.ndarray:
    """First-order covariance of the registration error at targets, shape (..., 3, 3), mm².

    Parameters
    ----------
    targets_base_mm : array_like, shape (..., 3), mm
        Targets in the base frame.
    fiducials_base_mm : array_like, shape (N, 3), mm
        The fiducials in the base frame (rotation-invariant: either frame's geometry).
    sigma_mm : float, optional
        Isotropic fiducial localisation error per axis (FLE = √3 σ), mm.
    fle_covariance_mm2 : array_like, shape (3, 3) or (N, 3, 3), optional
        Instead of ``sigma_mm``: an anisotropic FLE covariance (base frame), one for all
        fiducials or one each.

    Returns
    -------
    ndarray, shape (..., 3, 3), mm²
        Cov δ at each target, base frame.

    Raises
    ------
    ConfigError
        Neither ``sigma_mm`` nor ``fle_covariance_mm2`` given.

    Notes
    -----
    Isotropic: Cov δ = σ²/N I + [r]ₓ σ² (Σ_k |r_k|² I − r_k r_kᵀ)⁻¹ [r]ₓᵀ, r = target −
    centroid; its trace is Fitzpatrick's TRE² (module notes). Anisotropic (Danilchenko &
    Fitzpatrick 2011, first order): with J_k = [I, −[r_k]ₓ] the fit's (τ, ω) have the
    sandwich covariance M⁻¹ (Σ_k J_kᵀ Σ J_k) M⁻¹, M = Σ_k J_kᵀ J_k, and Cov δ = J_r Cov J_rᵀ.
    """
    F = np.asarray(fiducials_base_mm, float)
    c = F.mean(axis=0)
    S = _skew(np.asarray(targets_base_mm, float) - c)
    if fle_covariance_mm2 is None:
        if sigma_mm is None:
            raise ConfigError("give sigma_mm or fle_covariance_mm2")
        cov_w = np.linalg.inv(_rotation_information(F - c))
        return sigma_mm**2 * (np.eye(3) / F.shape[0] + S @ cov_w @ np.swapaxes(S, -1, -2))
    Sig = np.broadcast_to(np.asarray(fle_covariance_mm2, float), (F.shape[0], 3, 3))
    Jk = np.concatenate([np.broadcast_to(np.eye(3), (F.shape[0], 3, 3)), -_skew(F - c)], axis=-1)
    M = np.einsum("kij,kil->jl", Jk, Jk)
    B = np.einsum("kij,kim,kml->jl", Jk, Sig, Jk)
    Minv = np.linalg.inv(M)
    C = Minv @ B @ Minv
    Jt = np.concatenate([np.broadcast_to(np.eye(3), S.shape), -S], axis=-1)
    return Jt @ C @ np.swapaxes(Jt, -1, -2)


def predicted_tre_mm(targets_base_mm: np.ndarray, fiducials_base_mm: np.ndarray,
                     fle_mm: float) -> np.ndarray:
    """Fitzpatrick's predicted RMS target registration error at targets, shape (...), mm.

    TRE²(r) ≈ FLE²/N (1 + 1/3 Σ_k d_k²/f_k²), with FLE the RMS 3-D localisation error.

    Parameters
    ----------
    targets_base_mm : array_like, shape (..., 3), mm
        Targets in the base frame.
    fiducials_base_mm : array_like, shape (N, 3), mm
        The fiducials in the base frame.
    fle_mm : float
        RMS 3-D fiducial localisation error, mm (σ = FLE/√3 per axis, isotropic).

    Returns
    -------
    ndarray, shape (...), mm
        sqrt(tr Cov δ) of :func:`tre_covariance` at each target.

    Examples
    --------
    >>> import numpy as np
    >>> f = np.array([[50, 0, 0], [-50, 0, 0], [0, 50, 0], [0, -50, 0.0]])
    >>> round(float(predicted_tre_mm(np.zeros(3), f, 1.0)), 4)  # at the centroid: FLE/√N
    0.5
    """
    cov = tre_covariance(targets_base_mm, fiducials_base_mm, fle_mm / math.sqrt(3.0))
    return np.sqrt(np.trace(cov, axis1=-2, axis2=-1))


@dataclass(frozen=True)
class FiducialCheck:
    """Leave-one-out check of one fiducial.

    Attributes
    ----------
    index : int
        Row in the fiducial arrays (0-based).
    line : int or None
        File line (header = line 1), when read from a file.
    fit_residual_mm : float
        Distance of the fiducial from its fitted position (all fiducials fitted).
    loo_residual_mm : float
        Distance from its position predicted by the fit of the others.
    threshold_mm : float
        ``loo_residual_mm`` above this fails the check.
    p_value : float
        Of the studentised leave-one-out residual (uncorrected for the N tests).
    ok : bool
        Whether the fiducial passes (its p-value above the Bonferroni-corrected α).
    """

    index: int
    line: int | None
    fit_residual_mm: float
    loo_residual_mm: float
    threshold_mm: float
    p_value: float
    ok: bool

    def to_dict(self) -> dict:
        """JSON form.

        Returns
        -------
        dict
            The seven fields, lengths in mm.
        """
        return {"index": self.index, "line": self.line, "fit_residual_mm": self.fit_residual_mm,
                "loo_residual_mm": self.loo_residual_mm, "threshold_mm": self.threshold_mm,
                "p_value": self.p_value, "ok": self.ok}


@dataclass(frozen=True)
class Registration:
    """A rigid image-to-base registration and its error model.

    Attributes
    ----------
    base_from_image : ndarray, shape (4, 4)
        Maps image points (mm) to the base frame (mm).
    fre_mm : float
        Fiducial registration error: RMS distance of the fitted fiducials, mm.
    sigma_mm : float
        Fiducial localisation error per axis used for TRE: the a-priori value if one
        was given, else σ̂ = sqrt(Σ|res|² / (3N − 6)), mm.
    sigma_source : str
        ``"given"`` or ``"given (per image axis)"`` (an a-priori FLE), ``"estimated"``,
        ``"estimated (per image axis)"`` or ``"estimated (image part; robot part from its
        model)"`` (from the residuals).
    fiducials_base_mm, fiducials_image_mm : ndarray, shape (N, 3)
        The fiducials as given, base and image frame, mm.
    residuals_mm : ndarray, shape (N, 3)
        Fitted minus given base-frame positions.
    checks : tuple of FiducialCheck
        Empty with fewer than 4 fiducials (too few to check one against the others).
    fle_covariance_mm2 : ndarray, shape (N, 3, 3)
        FLE covariance of each fiducial in the base frame, the TRE is predicted with:
        σ² I (given, or estimated from the residuals), or, when the robot's own error at
        each fiducial pose is known (``base_covariance_mm2``), that plus an image part
        σ_img² I, σ_img estimated as what the residuals leave (module notes).
    image_sigma_mm : float
        The image part of the FLE per axis (σ itself without a robot-side model).
    dof : float
        Degrees of freedom of an estimated σ (3N − 6; N − 2 for each σ of an estimate per image
        axis), inf when given.
    base_covariance_mm2 : ndarray, shape (N, 3, 3) or None
        The robot-side covariance given to :func:`register`.
    fiducial_joints : ndarray, shape (N, 8) or None
        For needle-tip fiducials, the robot joints that put the tip at each: the error
        budget then propagates the robot's parameter error through the registration
        (:mod:`trusbot.uncertainty`).
    image_sigma_axes_mm : ndarray, shape (3,) or None
        The image's localisation σ per axis of the image frame (given or estimated, module
        notes); None with a robot-side model (an isotropic image part, ``image_sigma_mm``).
    n : int
        Number of fiducials N.
    """

    base_from_image: np.ndarray
    fre_mm: float
    sigma_mm: float
    sigma_source: str
    fiducials_base_mm: np.ndarray
    fiducials_image_mm: np.ndarray
    residuals_mm: np.ndarray
    checks: tuple[FiducialCheck, ...] = field(default_factory=tuple)
    fle_covariance_mm2: np.ndarray | None = None
    image_sigma_mm: float = float("nan")
    dof: float = float("inf")
    base_covariance_mm2: np.ndarray | None = None
    fiducial_joints: np.ndarray | None = None
    image_sigma_axes_mm: np.ndarray | None = None

    @property
    def image_from_base(self) -> np.ndarray:
        """The inverse transform: what the BRP ``CLB_`` message carries.

        Returns
        -------
        ndarray, shape (4, 4)
            ``image_from_base`` (translation in mm), computed on each access.
        """
        return invert_transform(self.base_from_image)

    @property
    def fle_mm(self) -> float:
        """RMS 3-D fiducial localisation error √3 σ, mm.

        Returns
        -------
        float
            √3 · ``sigma_mm``, mm.
        """
        return math.sqrt(3.0) * self.sigma_mm

    @property
    def n(self) -> int:
        return self.fiducials_base_mm.shape[0]

    @property
    def outliers(self) -> tuple[FiducialCheck, ...]:
        """The fiducials that fail their check, worst first.

        Returns
        -------
        tuple of FiducialCheck
            Those with ``ok`` False, by ascending p-value; empty when all pass (or fewer
            than 4 fiducials were checked).
        """
        bad = [c for c in self.checks if not c.ok]
        return tuple(sorted(bad, key=lambda c: c.p_value))

    def to_base(self, image_mm: np.ndarray) -> np.ndarray:
        """Image points (..., 3) in the base frame, mm.

        Parameters
        ----------
        image_mm : array_like, shape (..., 3), mm
            Points in the image frame {I}.

        Returns
        -------
        ndarray, shape (..., 3), mm
            ``base_from_image`` applied to them.
        """
        return transform_points(self.base_from_image, image_mm)

    def tre_covariance(self, targets_base_mm: np.ndarray) -> np.ndarray:
        """Covariance (..., 3, 3) mm² of the registration error at base-frame targets.

        Parameters
        ----------
        targets_base_mm : array_like, shape (..., 3), mm
            Targets in the base frame.

        Returns
        -------
        ndarray, shape (..., 3, 3), mm²
            :func:`tre_covariance` with this registration's FLE (its per-fiducial
            covariance when it has one, else σ² I), not widened for an estimated σ.
        """
        if self.fle_covariance_mm2 is None:
            return tre_covariance(targets_base_mm, self.fiducials_base_mm, self.sigma_mm)
        return tre_covariance(targets_base_mm, self.fiducials_base_mm,
                              fle_covariance_mm2=self.fle_covariance_mm2)

    def predicted_tre_mm(self, targets_base_mm: np.ndarray) -> np.ndarray:
        """Predicted RMS TRE (Fitzpatrick) at base-frame targets, shape (...), mm.

        Parameters
        ----------
        targets_base_mm : array_like, shape (..., 3), mm
            Targets in the base frame.

        Returns
        -------
        ndarray, shape (...), mm
            sqrt(tr :meth:`tre_covariance`).
        """
        return np.sqrt(np.trace(self.tre_covariance(targets_base_mm), axis1=-2, axis2=-1))

    def warning(self) -> str | None:
        """A sentence naming the worst fiducial that does not fit, or None.

        Returns
        -------
        str or None
            Its line (or row), its leave-one-out distance and the threshold (mm), and how
            many more fail; None when none fails.
        """
        if not self.outliers:
            return None
        c = self.outliers[0]
        where = f"line {c.line}" if c.line is not None else f"row {c.index}"
        more = f" ({len(self.outliers) - 1} more fail too)" if len(self.outliers) > 1 else ""
        return (f"fiducial on {where} does not fit: it lies {c.loo_residual_mm:.3f} mm from where "
                f"the other {self.n - 1} put it, beyond the {c.threshold_mm:.3f} mm that a "
                f"localisation error of {self._sigma_words()} allows{more}; "
                "check it, or remove it and register again")

    def _sigma_words(self) -> str:
        if self.image_sigma_axes_mm is None:
            return f"{self.sigma_mm:.3f} mm per axis"
        return "(" + ", ".join(f"{v:.3f}" for v in self.image_sigma_axes_mm) + ") mm along the image's x, y, z"

    def to_dict(self) -> dict:
        """JSON form: both transforms (4×4, mm), FRE, FLE, the checks.

        Returns
        -------
        dict
            Every field as lists (``dof`` None when infinite), ``n_fiducials``, ``fle_mm``,
            ``image_from_base``, ``predicted_tre_at_centroid_mm`` and ``outlier_lines``
            (file lines, or row indices without them).
        """
        return {
            "base_from_image": self.base_from_image.tolist(),
            "image_from_base": self.image_from_base.tolist(),
            "fre_mm": self.fre_mm,
            "fle_mm": self.fle_mm,
            "sigma_mm": self.sigma_mm,
            "sigma_source": self.sigma_source,
            "image_sigma_mm": self.image_sigma_mm,
            "dof": self.dof if math.isfinite(self.dof) else None,
            "base_covariance_mm2": (None if self.base_covariance_mm2 is None
                                    else self.base_covariance_mm2.tolist()),
            "fiducial_joints": None if self.fiducial_joints is None else self.fiducial_joints.tolist(),
            "image_sigma_axes_mm": (None if self.image_sigma_axes_mm is None
                                    else self.image_sigma_axes_mm.tolist()),
            "n_fiducials": self.n,
            "fiducials_base_mm": self.fiducials_base_mm.tolist(),
            "fiducials_image_mm": self.fiducials_image_mm.tolist(),
            "predicted_tre_at_centroid_mm": float(self.predicted_tre_mm(
                self.fiducials_base_mm.mean(axis=0))),
            "checks": [c.to_dict() for c in self.checks],
            "outlier_lines": [c.line if c.line is not None else c.index for c in self.outliers],
        }


#: Fewest fiducials whose residuals estimate the image's σ per axis (N − 2 ≥ 6 dof each);
#: fewer share one σ for all axes.
MIN_FIDUCIALS_PER_AXIS = 8


def register(image_mm: np.ndarray, base_mm: np.ndarray, *,
             fle_mm: float | np.ndarray | tuple[float, float, float] | None = None,
             lines: np.ndarray | None = None, alpha: float = 0.01,
             base_covariance_mm2: np.ndarray | None = None,
             fiducial_joints: np.ndarray | None = None) -> Registration:
    """Register image to base from paired fiducials, with FRE, the TRE model and checks.

    Parameters
    ----------
    image_mm, base_mm : array_like, shape (N, 3), mm
        The same N ≥ 3 non-collinear fiducials in the image frame and in the base frame,
        each coordinate finite and within ``MAX_FIDUCIAL_MM`` of the origin.
    fle_mm : float or array_like of 3 floats, optional
        A-priori localisation error of the image: one value, the RMS 3-D FLE (√3 σ, isotropic);
        three, the standard deviations σ_x, σ_y, σ_z along the image frame's axes (an
        ultrasound volume's elevation axis is the worst). Default: estimated from the fit, per
        image axis with :data:`MIN_FIDUCIALS_PER_AXIS` fiducials or more and no
        ``base_covariance_mm2`` (module notes), else one σ for all axes.
    lines : array_like of int, shape (N,), optional
        File line of each fiducial, for messages.
    alpha : float
        Family-wise false-alarm rate of the fiducial checks (Bonferroni over N).
    base_covariance_mm2 : array_like, shape (N, 3, 3), optional
        Covariance of each fiducial's base-frame position (e.g. the robot's predicted tip
        error at the pose that put the needle there,
        :func:`trusbot.uncertainty.robot_tip_covariance`): the FLE then keeps its shape
        (a stage's scatter lies in its plane) instead of being spread evenly.
    fiducial_joints : array_like, shape (N, 8), optional
        The joints that put the needle tip at each fiducial (kept for the error budget).

    Returns
    -------
    Registration
        ``base_from_image``, FRE, the FLE model, the residuals and, with 4 fiducials or more,
        the leave-one-out check of each.

    Raises
    ------
    RegistrationError
        As :func:`rigid_fit`; an ``fle_mm`` that is not one or three positive numbers; α
        outside (0, 1).
    """
    P, Q = _check_pairs(image_mm, base_mm, lines)
    axes_given = None
    scalar_fle = None
    if fle_mm is not None:
        f = np.asarray(fle_mm, float)
        if f.shape not in ((), (1,), (3,)) or not (np.all(np.isfinite(f)) and np.all(f > 0)):
            raise RegistrationError(f"FLE {np.asarray(fle_mm).tolist()} must be one positive number of mm "
                                    "(the RMS 3-D error) or three (σ per image axis)")
        if f.shape == (3,):
            axes_given = f
        else:
            scalar_fle = float(f.reshape(-1)[0])
    if not 0 < alpha < 1:
        raise RegistrationError(f"alpha {alpha} must lie in (0, 1)")
    n = P.shape[0]
    T = rigid_fit(P, Q)
    R = T[:3, :3]
    res = transform_points(T, P) - Q
    ssr = float(np.sum(res * res))
    fre = math.sqrt(ssr / n)
    base_cov = None
    if base_covariance_mm2 is not None:
        base_cov = np.asarray(base_covariance_mm2, float)
        if base_cov.shape != (n, 3, 3) or not np.all(np.isfinite(base_cov)):
            raise RegistrationError(f"base_covariance_mm2 must be finite, shape ({n}, 3, 3), "
                                    f"got {base_cov.shape}")
        scale = max(1.0, float(np.abs(base_cov).max()))
        asym = np.abs(base_cov - base_cov.swapaxes(1, 2)).max(axis=(1, 2)) > 1e-9 * scale
        low = np.linalg.eigvalsh(0.5 * (base_cov + base_cov.swapaxes(1, 2)))[:, 0] < -1e-9 * scale
        if np.any(asym | low):
            k = int(np.flatnonzero(asym | low)[0])
            raise RegistrationError(f"base_covariance_mm2[{k}] is not symmetric positive semi-definite "
                                    f"(eigenvalues {np.linalg.eigvals(base_cov[k]).real.round(6).tolist()} mm², "
                                    f"asymmetry {np.abs(base_cov[k] - base_cov[k].T).max():.3g} mm²)")
    robot_var = 0.0 if base_cov is None else float(np.mean(np.trace(base_cov, axis1=1, axis2=2))) / 3.0
    dof = float(3 * n - 6)
    per_axis = axes_given is not None or (scalar_fle is None and base_cov is None and n >= MIN_FIDUCIALS_PER_AXIS)
    axes = None
    if axes_given is not None:
        axes, source, dof = axes_given, "given (per image axis)", math.inf
    elif scalar_fle is not None:
        source, dof = "given", math.inf
    elif per_axis:
        # three variances from 3N − 6 residual dof: N − 2 each (the budget widens by that)
        axes, source, dof = np.sqrt(_axis_variances(P, res @ R)), "estimated (per image axis)", float(n - 2)
    else:
        source = "estimated" if base_cov is None else "estimated (image part; robot part from its model)"
    if axes is not None:
        image_sigma = math.sqrt(float(np.mean(axes**2)))
        fle_cov = np.broadcast_to(R @ np.diag(axes**2) @ R.T, (n, 3, 3)).copy()
    else:
        if scalar_fle is not None:
            image_sigma = scalar_fle / math.sqrt(3.0)
        else:
            # E[SSR] ≈ (3N − 6)/(3N) Σ_k tr FLE_k: the image part is what the robot's does not explain
            image_sigma = math.sqrt(max(ssr / max(dof, 1.0) - robot_var, 0.0))
        fle_cov = np.broadcast_to(image_sigma**2 * np.eye(3), (n, 3, 3)).copy()
    if base_cov is not None:
        fle_cov = fle_cov + base_cov
    sigma = math.sqrt(image_sigma**2 + robot_var)
    line_of = (lambda i: None) if lines is None else (lambda i: int(np.asarray(lines)[i]))
    checks: tuple[FiducialCheck, ...] = ()
    if n >= 4:
        # worst-first deletion: a bad fiducial spoils the others' leave-one-out fits,
        # so each failing one is set aside before the rest are judged again
        flagged: list[int] = []
        model = _FiducialModel(scalar_fle is not None or axes_given is not None, sigma,
                               axes_given if axes_given is not None else (None if not per_axis else "estimate"))
        while True:
            checks = _check_fiducials(P, Q, res, flagged, model, alpha, line_of)
            failing = [c for c in checks if not c.ok and c.index not in flagged]
            if not failing or n - len(flagged) - 1 < 4:
                break
            flagged.append(min(failing, key=lambda c: c.p_value).index)
    joints = None
    if fiducial_joints is not None:
        joints = np.asarray(fiducial_joints, float)
        if joints.shape != (n, 8) or not np.all(np.isfinite(joints)):
            raise RegistrationError(f"fiducial_joints must be finite, shape ({n}, 8), got {joints.shape}")
    return Registration(T, fre, sigma, source, Q, P, res, checks, fle_cov, image_sigma, dof, base_cov,
                        joints, axes)


def _axis_variances(P: np.ndarray, residuals_image: np.ndarray) -> np.ndarray:
    """σ² per image axis (3,) from rigid-fit residuals in the image frame (module notes).

    Solves M σ² = S, S_a the residuals' sum of squares along axis a and M_ab = Σ_{k,l}
    R_{(k,a),(l,b)}² of the fit's residual operator R (image-frame geometry); a negative
    solution (an axis the noise barely shows) is floored at 1 % of the mean.
    """
    n = P.shape[0]
    J = np.concatenate([np.broadcast_to(np.eye(3), (n, 3, 3)), -_skew(P - P.mean(axis=0))], axis=-1).reshape(3 * n, 6)
    Rop = (np.eye(3 * n) - J @ np.linalg.solve(J.T @ J, J.T)).reshape(n, 3, n, 3)
    M = np.einsum("kalb->ab", Rop**2)
    S = np.sum(np.asarray(residuals_image, float) ** 2, axis=0)
    v = np.linalg.solve(M, S)
    return np.maximum(v, 0.01 * max(float(np.mean(S)) / max(float(np.trace(M)) / 3.0, 1e-300), 1e-300))


@dataclass(frozen=True)
class _FiducialModel:
    """How the fiducial checks scale a leave-one-out residual: a given or estimated FLE,
    isotropic (``axes`` None) or per image axis (``axes`` given, or ``"estimate"``)."""

    given: bool
    sigma_mm: float
    axes: np.ndarray | str | None


@lru_cache(maxsize=256)
def _critical(level: float, dof: float | None) -> float:
    """The statistic's 1 − level quantile: χ²₃/3 (a given FLE) or F(3, dof)."""
    return float(stats.chi2.isf(level, 3)) / 3.0 if dof is None else float(stats.f.isf(level, 3, dof))


def _check_fiducials(P, Q, res, flagged, model: _FiducialModel, alpha, line_of) -> tuple[FiducialCheck, ...]:
    """Each fiducial against the fit of the others not ``flagged`` (module notes)."""
    n = P.shape[0]
    out = []
    for k in range(n):
        keep = np.ones(n, bool)
        keep[flagged] = False
        keep[k] = False
        m = int(keep.sum())
        dof = 3 * m - 6
        Tk = rigid_fit(P[keep], Q[keep])
        e = transform_points(Tk, P[k]) - Q[k]
        if model.axes is None:
            if model.given:
                s2 = model.sigma_mm**2
            else:
                rk = transform_points(Tk, P[keep]) - Q[keep]
                s2 = float(np.sum(rk * rk)) / dof
            D = np.full(3, s2)
            geometry = (Q[k], Q[keep])
        else:
            Rk = Tk[:3, :3]
            e_frame, geometry = e @ Rk, (P[k], P[keep])  # the image frame, where D is diagonal
            if isinstance(model.axes, np.ndarray):
                D = model.axes**2
            else:
                D = _axis_variances(P[keep], (transform_points(Tk, P[keep]) - Q[keep]) @ Rk)
                dof = m - 3  # per axis
        if model.axes is None:  # Cov δ_(−k) by its mean per axis g σ² (Fitzpatrick's trace)
            scale2 = D[0] * (1.0 + float(np.trace(tre_covariance(geometry[0], geometry[1], 1.0))) / 3.0)
            stat = float(e @ e) / (3.0 * scale2) if scale2 > 0 else math.inf
        else:
            cov = np.diag(D) + tre_covariance(geometry[0], geometry[1], fle_covariance_mm2=np.diag(D))
            stat = float(e_frame @ np.linalg.solve(cov, e_frame)) / 3.0
        crit = _critical(alpha / n, None if model.given else dof)
        p = float(stats.chi2.sf(3.0 * stat, 3) if model.given else stats.f.sf(stat, 3, dof))
        dist = float(np.linalg.norm(e))
        # the distance along e's direction at which the statistic reaches its critical value
        threshold = dist * math.sqrt(crit / stat) if 0 < stat < math.inf else math.sqrt(3.0 * crit * float(D[0]))
        out.append(FiducialCheck(k, line_of(k), float(np.linalg.norm(res[k])), dist, threshold, p,
                                 p >= alpha / n))
    return tuple(out)
