"""The needle as the closed loop knows it: a Kalman filter of its tip, heading and curvature.

:class:`TipFilter` is a linear Kalman filter of any dimension whose first three states are
the tip's position (base frame, mm): :meth:`~TipFilter.propagate` by a transition matrix and
process noise, :meth:`~TipFilter.update` in Joseph form (P stays symmetric positive
semi-definite) and :meth:`~TipFilter.innovation_m2` for a gate before it.

**The needle's state** (:func:`needle_state`, :func:`bend_transition`): tip p (3), heading h (3)
and the tissue's curvature κ (1/mm) of Webster et al.'s bevel-tip model
(:mod:`trusbot.twin.tissue`). A step of length ℓ with the bevel towards the unit b (⊥ h) moves

    p' = p + ℓ·h + (ℓ²/2)·κ·b,   h' = h + ℓ·κ·b,   κ' = κ                     (arc, to O((κℓ)²))

which is linear in (p, h, κ) for a known ℓ and b: the filter learns κ from how the needle
bends in the images, and a re-insertion starts with what the first insertion taught it.
The curvature's prior is the tissue model's range (:func:`curvature_prior`: κ log-uniform
over :data:`~trusbot.twin.tissue.CURVATURE_RANGE_PER_MM`), never a twin's true value.

**The gland** (:func:`gland_increment`): the target moves along the needle's entry direction
by A·(1 − exp(−s/λ)) for s mm in tissue; over the tissue model's ranges of A and λ (uniform)
the increment over a step has a mean and a variance, the target filter's prediction and process
noise.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import ConfigError

__all__ = ["TipFilter", "sphere_radius", "needle_state", "bend_transition", "curvature_prior", "gland_increment",
           "CHI2_95_2", "CHI2_95_3"]

#: χ² quantiles at 95 %: two and three degrees of freedom.
CHI2_95_2 = 5.991464547107979
CHI2_95_3 = 7.814727903251178


class TipFilter:
    """Kalman filter whose first three states are the needle tip (base frame, mm).

    Parameters
    ----------
    x : array_like, shape (n,)
        The state; ``x[:3]`` the tip, mm.
    P : array_like, shape (n, n)
        Its covariance.
    """

    def __init__(self, x: np.ndarray, P: np.ndarray) -> None:
        self.x, self.P = np.asarray(x, float).copy(), np.asarray(P, float).copy()
        n = len(self.x)
        if self.x.ndim != 1 or n < 3 or self.P.shape != (n, n) or not np.all(np.isfinite(self.P)):
            raise ConfigError(f"TipFilter needs a state of n >= 3 and a finite (n, n) covariance, got "
                              f"shapes {self.x.shape} and {self.P.shape}")

    @property
    def tip_mm(self) -> np.ndarray:
        """The tip, mm (3,)."""
        return self.x[:3].copy()

    @property
    def tip_covariance_mm2(self) -> np.ndarray:
        """The tip's covariance, mm² (3, 3)."""
        return self.P[:3, :3].copy()

    @property
    def radius_95_mm(self) -> float:
        """The tip's 95 % radius: of the sphere about the estimate holding 95 % of it, mm (:func:`sphere_radius`)."""
        return sphere_radius(self.P[:3, :3], 0.95)

    @property
    def semi_axis_95_mm(self) -> float:
        """The largest semi-axis of the tip's 95 % ellipsoid, mm (≥ :attr:`radius_95_mm`)."""
        return float(math.sqrt(CHI2_95_3 * max(np.linalg.eigvalsh(self.P[:3, :3]).max(), 0.0)))

    def predict(self, dx: np.ndarray, q_mm2: float, along: np.ndarray) -> None:
        """Move the tip by ``dx`` (3,) mm with process noise ``q_mm2`` across ``along`` and a tenth along."""
        a = np.asarray(along, float)
        perp = np.eye(3) - np.outer(a, a)
        Q = np.zeros_like(self.P)
        Q[:3, :3] = q_mm2 * perp + 0.1 * q_mm2 * np.outer(a, a)
        u = np.zeros_like(self.x)
        u[:3] = dx
        self.propagate(np.eye(len(self.x)), Q, u)

    def propagate(self, F: np.ndarray, Q: np.ndarray, u: np.ndarray | None = None) -> None:
        """x ← F x + u, P ← F P Fᵀ + Q (F, Q (n, n); u (n,))."""
        self.x = F @ self.x + (0.0 if u is None else u)
        self.P = F @ self.P @ F.T + Q
        self.P = 0.5 * (self.P + self.P.T)

    def innovation_m2(self, H: np.ndarray, z: np.ndarray, R: np.ndarray) -> float:
        """The squared Mahalanobis distance of the innovation z − H x under H P Hᵀ + R (a gate's test)."""
        H = np.atleast_2d(H)
        nu = np.atleast_1d(z) - H @ self.x
        return float(nu @ np.linalg.solve(H @ self.P @ H.T + np.atleast_2d(R), nu))

    def update(self, H: np.ndarray, z: np.ndarray, R: np.ndarray) -> None:
        """Take a measurement ``z`` (m,) of ``H x`` (H (m, n)) with covariance ``R`` (m, m)."""
        H, R = np.atleast_2d(H), np.atleast_2d(R)
        S = H @ self.P @ H.T + R
        K = self.P @ H.T @ np.linalg.inv(S)
        self.x = self.x + K @ (np.atleast_1d(z) - H @ self.x)
        I_KH = np.eye(len(self.x)) - K @ H
        self.P = I_KH @ self.P @ I_KH.T + K @ R @ K.T  # Joseph form: stays symmetric positive


def sphere_radius(covariance: np.ndarray, confidence: float = 0.95) -> float:
    """The radius r of the sphere about a 3-D Gaussian's mean that holds ``confidence`` of it: P(|e| ≤ r).

    With e = A z (A Aᵀ = C) and z = ρ ω, ρ² ~ χ²₃ independent of the uniform direction ω,
    |e|² ≤ r² ⟺ ρ² ≤ r² / (ωᵀ C ω), so

        P(|e| ≤ r) = (1/4π) ∮ F_χ²₃(r² / ωᵀ C ω) dω,

    integrated by Gauss–Legendre in cos θ and the trapezoid rule in the azimuth (the
    integrand is smooth), and solved for r. For C = σ² I, r = σ √χ²₃(p); for one direction
    alone, σ √χ²₁(p): the largest semi-axis of the ellipsoid, σ_max √χ²₃(p), bounds it above.

    Parameters
    ----------
    covariance : array_like, shape (3, 3)
        Symmetric positive semi-definite, mm².
    confidence : float
        In (0, 1).

    Returns
    -------
    float
        r, mm (0 for a zero covariance).

    >>> round(sphere_radius(np.eye(3)), 3), round(sphere_radius(np.diag([1.0, 0.0, 0.0])), 3)
    (2.795, 1.96)
    """
    from scipy import optimize, stats

    C = np.asarray(covariance, float)
    if C.shape != (3, 3) or not np.all(np.isfinite(C)):
        raise ConfigError(f"sphere_radius needs a finite 3x3 covariance, got shape {C.shape}")
    if not 0 < confidence < 1:
        raise ConfigError(f"confidence {confidence} must lie in (0, 1)")
    lam = np.clip(np.linalg.eigvalsh(0.5 * (C + C.T)), 0.0, None)
    top = float(lam.max())
    if top <= 0:
        return 0.0
    lam = lam / top
    u, wu = np.polynomial.legendre.leggauss(32)  # cos θ on [-1, 1]
    phi = (np.arange(64) + 0.5) * (2 * np.pi / 64)
    sin_t = np.sqrt(1.0 - u * u)
    w = np.stack([sin_t[:, None] * np.cos(phi), sin_t[:, None] * np.sin(phi),
                  np.broadcast_to(u[:, None], (len(u), len(phi)))], -1)
    q = np.maximum((w ** 2 @ lam), 1e-300)  # ωᵀ Λ ω in the eigenbasis, scaled by the largest
    weight = (wu[:, None] / 2.0) / len(phi)  # sums to 1

    def held(r2: float) -> float:
        return float((stats.chi2.cdf(r2 / q, 3) * weight).sum())

    lo, hi = float(stats.chi2.ppf(confidence, 1)), float(stats.chi2.ppf(confidence, 3))
    if held(lo) >= confidence:
        return math.sqrt(top * lo)
    return math.sqrt(top * optimize.brentq(lambda r2: held(r2) - confidence, lo, hi * 1.0001, xtol=1e-12))


def needle_state(tip_mm: np.ndarray, tip_covariance_mm2: np.ndarray, heading: np.ndarray, heading_sd_rad: float,
                 curvature_per_mm: float, curvature_sd_per_mm: float) -> TipFilter:
    """A filter of (tip, heading, κ), the three independent a priori.

    Parameters
    ----------
    tip_mm : array_like, shape (3,), mm
    tip_covariance_mm2 : array_like, shape (3, 3), mm²
    heading : array_like, shape (3,)
        Unit direction of the needle.
    heading_sd_rad : float
        Sd of the heading across itself (each of the two directions), rad.
    curvature_per_mm, curvature_sd_per_mm : float
        κ's prior mean and sd, 1/mm.

    Returns
    -------
    TipFilter
        State (7,): tip (mm), heading, κ (1/mm).
    """
    h = np.asarray(heading, float) / np.linalg.norm(heading)
    P = np.zeros((7, 7))
    P[:3, :3] = np.asarray(tip_covariance_mm2, float)
    P[3:6, 3:6] = heading_sd_rad ** 2 * (np.eye(3) - np.outer(h, h)) + 1e-12 * np.outer(h, h)
    P[6, 6] = curvature_sd_per_mm ** 2
    return TipFilter(np.concatenate([np.asarray(tip_mm, float), h, [curvature_per_mm]]), P)


def bend_transition(length_mm: float, bevel: np.ndarray) -> np.ndarray:
    """The (7, 7) transition of (tip, heading, κ) over ``length_mm`` with the bevel towards ``bevel`` (3,).

    Parameters
    ----------
    length_mm : float
        ℓ, mm inserted.
    bevel : array_like, shape (3,)
        Unit bevel direction b (perpendicular to the heading).

    Returns
    -------
    ndarray, shape (7, 7)
        p' = p + ℓ h + (ℓ²/2) κ b, h' = h + ℓ κ b, κ' = κ (module notes).

    >>> F = bend_transition(10.0, [1.0, 0, 0])
    >>> (F @ np.r_[0, 0, 0, 0, 0, -1.0, 1e-3]).round(4).tolist()
    [0.05, 0.0, -10.0, 0.01, 0.0, -1.0, 0.001]
    """
    b = np.asarray(bevel, float)
    F = np.eye(7)
    F[:3, 3:6] = length_mm * np.eye(3)
    F[:3, 6] = 0.5 * length_mm ** 2 * b
    F[3:6, 6] = length_mm * b
    return F


def curvature_prior(curvature_range_per_mm: tuple[float, float]) -> tuple[float, float]:
    """Mean and sd of κ log-uniform over a range (lo, hi), 1/mm.

    Parameters
    ----------
    curvature_range_per_mm : (float, float)
        0 < lo < hi, 1/mm.

    Returns
    -------
    mean, sd : float
        (hi − lo)/ln(hi/lo) and √((hi² − lo²)/(2 ln(hi/lo)) − mean²), 1/mm.

    >>> [round(v * 1e4, 3) for v in curvature_prior((1 / 3000, 1 / 500))]
    [9.302, 4.69]
    """
    lo, hi = (float(v) for v in curvature_range_per_mm)
    if not 0 < lo < hi:
        raise ConfigError(f"a curvature range needs 0 < lo < hi, got ({lo}, {hi}) 1/mm")
    r = math.log(hi / lo)
    mean = (hi - lo) / r
    return mean, math.sqrt(max((hi * hi - lo * lo) / (2 * r) - mean * mean, 0.0))


def gland_increment(in_tissue_mm: float, length_mm: float, shift_range_mm: tuple[float, float],
                    length_range_mm: tuple[float, float], n: int = 9) -> tuple[float, float]:
    """Mean and variance of the gland's shift over a step, A and λ uniform over their ranges.

    Parameters
    ----------
    in_tissue_mm : float
        s, the needle's length in tissue before the step, mm (negative: not yet in).
    length_mm : float
        ℓ, the step (negative: a retraction), mm.
    shift_range_mm, length_range_mm : (float, float)
        A's and λ's ranges, mm.
    n : int
        Midpoint-rule nodes per range.

    Returns
    -------
    mean_mm, var_mm2 : float
        Of A·(e^(−s⁺/λ) − e^(−(s + ℓ)⁺/λ)) (s⁺ = max(s, 0)), mm and mm².
    """
    u = (np.arange(n) + 0.5) / n
    A = shift_range_mm[0] + (shift_range_mm[1] - shift_range_mm[0]) * u[:, None]
    lam = length_range_mm[0] + (length_range_mm[1] - length_range_mm[0]) * u[None, :]
    s0, s1 = max(in_tissue_mm, 0.0), max(in_tissue_mm + length_mm, 0.0)
    d = A * (np.exp(-s0 / lam) - np.exp(-s1 / lam))
    return float(d.mean()), float(d.var())
