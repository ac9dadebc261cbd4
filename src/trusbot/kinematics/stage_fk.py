"""Forward kinematics of one scissor stage: paper eqs. (1) and (3), Jacobians and reach.

Writing Δ = θ2 − θ1 and ψ = (θ1 + θ2)/2, eq. (1) is radial (DESIGN.md §3)::

    P_T = ρ(Δ) · (cos ψ, sin ψ),
    ρ(Δ) = r cos(Δ/2) − (d1 + 2 d2) · sqrt(1 − (r/d1)² sin²(Δ/2)).

The modified model, eq. (3), evaluates the same function at θ + δθ and with
r + δr, d1 + δd1, d2 + δd2, then adds the disc-centre offset (δx, δy).

All functions broadcast: joints ``(..., 2)`` give points ``(..., 2)``; errors may
be a :class:`~trusbot.params.StageErrors` or an array ``(..., 7)`` in
``StageErrors.NAMES`` order, so a whole particle swarm ``(P, 1, 7)`` against
``(M, 2)`` joints is one call giving ``(P, M, 2)``.

Singular sets: ρ = 0 (the disc centre, where ψ is free) and Δ → 2 asin(d1/r)
(AB = 2 d1, 54.07° by design, where ∂ρ/∂Δ is unbounded).

Reach: ρ(Δ) is monotone increasing over the Δ limits (the geometry refuses
mechanisms where it is not), so over [Δ_min, Δ_max] it takes the values
[ρ_min, ρ_max]. A point at distance d from the disc centre has a ρ < 0 solution
when −ρ_max ≤ d ≤ −ρ_min and a ρ > 0 one when ρ_min ≤ d ≤ ρ_max. The reachable
set is therefore a disc when ρ changes sign over the limits (by design: ρ from
−34.896 to +15.636 mm, a disc of radius 34.896 mm) and an annulus otherwise (e.g.
Δ_max = 40°: only ρ < 0, |ρ| from 17.0 to 34.9 mm).

The inverse is :mod:`trusbot.kinematics.stage_ik`; checked FK (limits, singularity)
is :mod:`trusbot.kinematics.stage_limits`. Both build on this module only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ShapeError
from ..params import StageErrors, StageGeometry
from .chunks import map_chunks

__all__ = [
    "rho_from_delta",
    "stage_fk",
    "stage_jacobian_joints",
    "stage_jacobian_errors",
    "StageReach",
    "stage_reach",
    "stage_reach_mm",
    "DELTA_TOLERANCE_RAD",
    "singularity_margin_rad",
    "manipulability",
    "stage_linkage_points",
    "LINKAGE_POINTS",
    "LINKAGE_LINKS",
]

#: Tolerance of every Δ-limit test (IK, checked FK, the robot's joint check), rad.
DELTA_TOLERANCE_RAD = 1e-12


_NO_ERRORS = np.zeros(7)
_NO_ERRORS.flags.writeable = False


def _errors_of(errors: StageErrors | None) -> np.ndarray:
    """The 7-vector of a (frozen) StageErrors, read-only, kept on the instance after the first call."""
    if errors is None:
        return _NO_ERRORS
    x = errors.__dict__.get("_as_array")
    if x is None:
        x = errors.as_array()
        x.flags.writeable = False
        object.__setattr__(errors, "_as_array", x)
    return x


def _errors_array(errors: StageErrors | np.ndarray | None) -> np.ndarray:
    if errors is None or isinstance(errors, StageErrors):
        return _errors_of(errors)
    x = np.asarray(errors, dtype=float)
    if x.shape[-1:] != (7,):
        raise ShapeError(f"stage errors must have a last axis of 7, got shape {x.shape}")
    return x


def _unpack(joints: np.ndarray, geometry: StageGeometry, errors) -> tuple:
    """Modified joint angles and geometry, broadcast together (eq. 3)."""
    q = np.asarray(joints, dtype=float)
    if q.shape[-1:] != (2,):
        raise ShapeError(f"stage joints must have a last axis of 2 (theta1, theta2), got {q.shape}")
    x = _errors_array(errors)
    th1 = q[..., 0] + x[..., 0]
    th2 = q[..., 1] + x[..., 1]
    r = geometry.r_mm + x[..., 2]
    d1 = geometry.d1_mm + x[..., 3]
    d2 = geometry.d2_mm + x[..., 4]
    return th1, th2, r, d1, d2, x[..., 5], x[..., 6]


def _rho_terms(delta, r, d1, d2):
    """c, s, S = sqrt(1 − (r s/d1)²) and ρ; S is NaN where the geometry is impossible."""
    c = np.cos(0.5 * delta)
    s = np.sin(0.5 * delta)
    with np.errstate(invalid="ignore", divide="ignore"):
        S = np.sqrt(1.0 - (r * s / d1) ** 2)
    L = d1 + 2.0 * d2
    return c, s, S, L, r * c - L * S


def rho_from_delta(delta: np.ndarray, geometry: StageGeometry = StageGeometry()) -> np.ndarray:
    """Signed radial distance ρ(Δ) of the stage end from the disc centre (eq. 1).

    Parameters
    ----------
    delta : array_like, shape (...), rad
        Δ = θ2 − θ1.
    geometry : StageGeometry
        The lengths r (hinge-circle radius), d1 (AC = BC), d2 (CD = DT), mm; the Δ limits
        are not applied.

    Returns
    -------
    rho : ndarray, shape (...), mm
        ρ(Δ) = r cos(Δ/2) − (d1 + 2 d2)·sqrt(1 − (r/d1)² sin²(Δ/2)); negative below the Δ
        where ρ changes sign (46.17° by design). NaN beyond the singular Δ, where the
        scissor cannot close (r sin(Δ/2) > d1).

    Examples
    --------
    >>> import numpy as np
    >>> float(np.round(rho_from_delta(np.radians(30.0)), 3))
    -34.896
    >>> float(np.round(rho_from_delta(np.radians(50.0)), 3))
    15.636
    """
    return _rho_terms(np.asarray(delta, dtype=float), geometry.r_mm, geometry.d1_mm,
                      geometry.d2_mm)[4]


def stage_fk(joints: np.ndarray, geometry: StageGeometry = StageGeometry(),
             errors: StageErrors | np.ndarray | None = None) -> np.ndarray:
    """Stage end position T in the stage frame, eq. (1), or eq. (3) with errors.

    Parameters
    ----------
    joints : array_like, shape (..., 2), rad
        (θ1, θ2), the joint values (home + encoder).
    geometry : StageGeometry
        Designed r, d1, d2.
    errors : StageErrors or array_like (..., 7), optional
        δθ1, δθ2, δr, δd1, δd2, δx, δy; zero when omitted (eq. 1).

    Returns
    -------
    points : ndarray, shape (..., 2), mm
        NaN where the modified geometry is impossible (r sin(Δ/2) > d1).

    Notes
    -----
    The joints are not checked: a Δ outside the limits gives the mechanism's point
    there (or NaN). To refuse or mark such rows use
    :func:`trusbot.kinematics.stage_limits.stage_fk_checked` (a ``status`` per row,
    or :class:`~trusbot.errors.JointLimitError` / :class:`~trusbot.errors.SingularityError`
    with ``strict=True``).

    Examples
    --------
    >>> import numpy as np
    >>> np.round(stage_fk(np.radians([-15.0, 15.0])), 3).tolist()
    [-34.896, 0.0]
    """
    x = _errors_array(errors)
    if x.ndim != 1:  # a swarm of error vectors broadcast against the joints
        return _fk_reference(joints, geometry, x)
    q = np.asarray(joints, dtype=float)
    if q.shape[-1:] != (2,):
        raise ShapeError(f"stage joints must have a last axis of 2 (theta1, theta2), got {q.shape}")
    if q.shape == (2,):
        return _fk_point(float(q[0]), float(q[1]), x, geometry)
    flat = np.ascontiguousarray(q).reshape(-1, 2)
    out = np.empty_like(flat)
    kernel = _fk_tan_half_kernel(x, geometry)
    map_chunks(kernel, flat.shape[0], (flat,), (out,))
    return out.reshape(q.shape)


def _fk_point(theta1: float, theta2: float, x: np.ndarray, geometry: StageGeometry) -> np.ndarray:
    """Eq. (3) for one pose in scalar arithmetic (the planner's and the twin's case), shape (2,)."""
    return np.array(_fk_floats(theta1, theta2, x, geometry))


def _fk_floats(theta1: float, theta2: float, x: np.ndarray, geometry: StageGeometry) -> tuple[float, float]:
    """Eq. (3) for one pose in Python floats: (x, y), mm."""
    r = geometry.r_mm + float(x[2])
    d1 = geometry.d1_mm + float(x[3])
    L = d1 + 2.0 * (geometry.d2_mm + float(x[4]))
    th1, th2 = theta1 + float(x[0]), theta2 + float(x[1])
    psi, h = 0.5 * (th1 + th2), 0.5 * (th2 - th1)
    ks = r * math.sin(h) / d1
    S2 = 1.0 - ks * ks
    rho = r * math.cos(h) - L * math.sqrt(S2) if S2 >= 0.0 else math.nan
    return rho * math.cos(psi) + float(x[5]), rho * math.sin(psi) + float(x[6])


def _fk_reference(joints, geometry: StageGeometry = StageGeometry(), errors=None) -> np.ndarray:
    """Eq. (3) written as DESIGN.md §3 states it: ρ(Δ)·(cos ψ, sin ψ) + (δx, δy).

    Four sin/cos and one square root a point. Used for broadcast swarms of error
    vectors and as the reference the fast kernel is tested against.
    """
    th1, th2, r, d1, d2, dx, dy = _unpack(joints, geometry, errors)
    psi = 0.5 * (th1 + th2)
    rho = _rho_terms(th2 - th1, r, d1, d2)[4]
    return np.stack([rho * np.cos(psi) + dx, rho * np.sin(psi) + dy], axis=-1)


def _fk_tan_half_kernel(x: np.ndarray, geometry: StageGeometry):
    """Eq. (3) for one error vector through the tangent half-angle identity.

    With a = tan(ψ/2) and b = tan(Δ/4): cos ψ = (1 − a²)/(1 + a²), sin ψ = 2a/(1 + a²),
    cos(Δ/2) = (1 − b²)/(1 + b²), sin(Δ/2) = 2b/(1 + b²). Two ``tan`` a point instead of
    four sin/cos: numpy's vectorised tan costs about a sixth of its sin or cos (measured
    in ``bench/kinematics.py``). All denominators are ≥ 1, so the identities are as
    well conditioned as the functions they replace. Returns a kernel for
    :func:`~trusbot.kinematics.chunks.map_chunks`: ``kernel(q (n, 2), out (n, 2))``.
    """
    r = geometry.r_mm + float(x[2])
    d1 = geometry.d1_mm + float(x[3])
    L = d1 + 2.0 * (geometry.d2_mm + float(x[4]))
    two_k = 2.0 * r / d1
    psi_offset = float(x[0] + x[1])
    delta_offset = float(x[1] - x[0])
    dx, dy = float(x[5]), float(x[6])

    def kernel(q: np.ndarray, out: np.ndarray) -> None:
        a = np.add(q[:, 0], q[:, 1])
        a += psi_offset
        a *= 0.25
        np.tan(a, out=a)                      # tan(ψ/2)
        b = np.subtract(q[:, 1], q[:, 0])
        b += delta_offset
        b *= 0.25
        np.tan(b, out=b)                      # tan(Δ/4)
        b2 = b * b
        w = b2 + 1.0
        np.divide(1.0, w, out=w)              # 1/(1 + b²)
        b *= w
        b *= two_k                            # (r/d1) sin(Δ/2)
        b *= b
        np.subtract(1.0, b, out=b)
        with np.errstate(invalid="ignore"):
            np.sqrt(b, out=b)                 # S, NaN where r sin(Δ/2) > d1
        b *= L
        np.subtract(1.0, b2, out=b2)
        b2 *= w
        b2 *= r                               # r cos(Δ/2)
        b2 -= b                               # ρ
        a2 = a * a
        w = a2 + 1.0
        np.divide(b2, w, out=w)               # ρ/(1 + a²)
        np.subtract(1.0, a2, out=a2)
        np.multiply(w, a2, out=out[:, 0])
        out[:, 0] += dx
        a *= 2.0
        np.multiply(w, a, out=out[:, 1])
        out[:, 1] += dy
    return kernel


def _rho_derivatives(delta, r, d1, d2):
    """ρ and its partial derivatives with respect to Δ, r, d1, d2."""
    c, s, S, L, rho = _rho_terms(delta, r, d1, d2)
    with np.errstate(invalid="ignore", divide="ignore"):
        k2 = (r / d1) ** 2
        rho_delta = -0.5 * r * s + L * k2 * s * c / (2.0 * S)
        rho_r = c + L * r * s**2 / (d1**2 * S)
        rho_d1 = -S - L * r**2 * s**2 / (d1**3 * S)
    rho_d2 = -2.0 * S
    return rho, rho_delta, rho_r, rho_d1, rho_d2


def stage_jacobian_joints(joints: np.ndarray, geometry: StageGeometry = StageGeometry(),
                          errors: StageErrors | np.ndarray | None = None) -> np.ndarray:
    """∂T/∂(θ1, θ2) of the (modified) stage, shape (..., 2, 2), mm/rad.

    Parameters
    ----------
    joints : array_like, shape (..., 2), rad
        (θ1, θ2), the joint values (home + encoder), not checked against the limits.
    geometry : StageGeometry
        Designed r, d1, d2, mm.
    errors : StageErrors or array_like (..., 7), optional
        δθ1, δθ2, δr, δd1, δd2, δx, δy (``StageErrors.NAMES`` order), rad and mm; the
        Jacobian of eq. (3) at these errors, of eq. (1) when omitted. Broadcast against
        ``joints[..., 0]``.

    Returns
    -------
    jacobian : ndarray, shape (..., 2, 2), mm/rad
        ``jacobian[..., i, j]`` = ∂T_i/∂θ_j, rows (x, y), columns (θ1, θ2). NaN where
        the geometry is impossible (r sin(Δ/2) > d1).

    Notes
    -----
    With e = (cos ψ, sin ψ) and e⊥ = (−sin ψ, cos ψ): ∂T/∂θ1 = −ρ' e + (ρ/2) e⊥,
    ∂T/∂θ2 = ρ' e + (ρ/2) e⊥, so det J = −ρ ρ': singular at the disc centre and
    where ρ' is unbounded.
    """
    th1, th2, r, d1, d2, _, _ = _unpack(joints, geometry, errors)
    psi = 0.5 * (th1 + th2)
    rho, rho_delta, *_ = _rho_derivatives(th2 - th1, r, d1, d2)
    e = np.stack([np.cos(psi), np.sin(psi)], axis=-1)
    e_perp = np.stack([-np.sin(psi), np.cos(psi)], axis=-1)
    col1 = -rho_delta[..., None] * e + 0.5 * rho[..., None] * e_perp
    col2 = rho_delta[..., None] * e + 0.5 * rho[..., None] * e_perp
    return np.stack([col1, col2], axis=-1)


def stage_jacobian_errors(joints: np.ndarray, geometry: StageGeometry = StageGeometry(),
                          errors: StageErrors | np.ndarray | None = None) -> np.ndarray:
    """∂T/∂(δθ1, δθ2, δr, δd1, δd2, δx, δy) of eq. (3), shape (..., 2, 7).

    Evaluated at ``errors`` (zero by default: then its columns are the paper's
    informative values, Appendix A). Units: mm/rad for the first two columns,
    mm/mm for the rest.

    Parameters
    ----------
    joints : array_like, shape (..., 2), rad
        (θ1, θ2), the joint values (home + encoder), not checked against the limits.
    geometry : StageGeometry
        Designed r, d1, d2, mm.
    errors : StageErrors or array_like (..., 7), optional
        The errors the derivative is taken at (``StageErrors.NAMES`` order), rad and mm;
        zero when omitted.

    Returns
    -------
    jacobian : ndarray, shape (..., 2, 7)
        Rows (x, y) of T; columns in ``StageErrors.NAMES`` order (δθ1, δθ2, δr, δd1, δd2,
        δx, δy): mm/rad for the first two, dimensionless (mm/mm) for the rest. The δx and
        δy columns are the constants (1, 0) and (0, 1). NaN where the geometry is impossible.
    """
    th1, th2, r, d1, d2, _, _ = _unpack(joints, geometry, errors)
    psi = 0.5 * (th1 + th2)
    rho, rho_delta, rho_r, rho_d1, rho_d2 = _rho_derivatives(th2 - th1, r, d1, d2)
    e = np.stack([np.cos(psi), np.sin(psi)], axis=-1)
    e_perp = np.stack([-np.sin(psi), np.cos(psi)], axis=-1)
    half_rho = 0.5 * rho[..., None] * e_perp
    ones = np.broadcast_to(np.array([1.0, 0.0]), e.shape)
    cols = [
        -rho_delta[..., None] * e + half_rho,
        rho_delta[..., None] * e + half_rho,
        rho_r[..., None] * e,
        rho_d1[..., None] * e,
        rho_d2[..., None] * e,
        ones,
        ones[..., ::-1],
    ]
    return np.stack(cols, axis=-1)


def singularity_margin_rad(joints: np.ndarray, geometry: StageGeometry = StageGeometry(),
                           errors: StageErrors | np.ndarray | None = None) -> np.ndarray:
    """Distance of the (modified) Δ from the singular Δ = 2 asin(d1/r), rad, shape (...).

    Positive inside the workspace; the designed limit 50° keeps 4.07° of margin.

    Parameters
    ----------
    joints : array_like, shape (..., 2), rad
        (θ1, θ2), the joint values (home + encoder).
    geometry : StageGeometry
        Designed r and d1, mm (d2 plays no part).
    errors : StageErrors or array_like (..., 7), optional
        Errors of eq. (3): Δ* = Δ + δθ2 − δθ1, r + δr, d1 + δd1; zero when omitted.

    Returns
    -------
    margin : ndarray, shape (...), rad
        2 asin(d1*/r*) − Δ*: negative beyond the singular Δ. Where d1* ≥ r* the
        singular Δ is taken as π. A 0-d array for one pose ``(2,)``.
    """
    if isinstance(joints, np.ndarray) and joints.shape == (2,) and not isinstance(errors, np.ndarray):
        # one pose (the planner's case): scalar arithmetic, a tenth of the array path's time
        th1, th2 = joints.tolist()
        return np.asarray(_margin_floats(th1, th2, errors, geometry))
    th1, th2, r, d1, _, _, _ = _unpack(joints, geometry, errors)
    with np.errstate(invalid="ignore"):
        delta_singular = 2.0 * np.arcsin(np.clip(d1 / r, -1.0, 1.0))
    return delta_singular - (th2 - th1)


def _margin_floats(theta1: float, theta2: float, errors: StageErrors | None, geometry: StageGeometry) -> float:
    """:func:`singularity_margin_rad` of one pose in Python floats, rad."""
    x = _errors_of(errors)
    return _singular_delta(errors, geometry) - ((theta2 + float(x[1])) - (theta1 + float(x[0])))


def _singular_delta(errors: StageErrors | None, geometry: StageGeometry) -> float:
    """The modified singular Δ* = 2 asin(d1/r) of one error set, rad, kept on the instance.

    numpy's arcsin (not libm's): bit-equal to :func:`singularity_margin_rad`'s array path.
    """
    cached = None if errors is None else errors.__dict__.get("_singular_delta")
    if cached is not None and cached[0] is geometry:
        return cached[1]
    x = _errors_of(errors)
    r, d1 = geometry.r_mm + float(x[2]), geometry.d1_mm + float(x[3])
    value = 2.0 * float(np.arcsin(min(1.0, max(-1.0, d1 / r)))) if r != 0 else math.nan
    if errors is not None:
        object.__setattr__(errors, "_singular_delta", (geometry, value))
    return value


def manipulability(joints: np.ndarray, geometry: StageGeometry = StageGeometry(),
                   errors: StageErrors | np.ndarray | None = None) -> np.ndarray:
    """|det ∂T/∂θ| = |ρ ρ'|, mm²/rad², shape (...): zero at the disc centre.

    Parameters
    ----------
    joints : array_like, shape (..., 2), rad
        (θ1, θ2), the joint values (home + encoder).
    geometry : StageGeometry
        Designed r, d1, d2, mm.
    errors : StageErrors or array_like (..., 7), optional
        Errors of eq. (3) (``StageErrors.NAMES`` order); zero when omitted. δx, δy play no part.

    Returns
    -------
    manipulability : ndarray, shape (...), mm²/rad²
        |ρ(Δ*) · ∂ρ/∂Δ(Δ*)|, the absolute determinant of :func:`stage_jacobian_joints`:
        zero where ρ = 0, unbounded towards the singular Δ, NaN beyond it.
    """
    th1, th2, r, d1, d2, _, _ = _unpack(joints, geometry, errors)
    rho, rho_delta, *_ = _rho_derivatives(th2 - th1, r, d1, d2)
    return np.abs(rho * rho_delta)


#: The named points of one stage's linkage (paper Fig. 5 / Fig. 10a); O is the hinge-circle centre.
LINKAGE_POINTS: tuple[str, ...] = ("O", "A", "B", "C", "D", "E", "T")
#: The four scissor arms as point pairs: AD and BE (hinged at C), DT and ET (hinged at T).
LINKAGE_LINKS: tuple[tuple[str, str], ...] = (("A", "D"), ("B", "E"), ("D", "T"), ("E", "T"))


def stage_linkage_points(joints: np.ndarray, geometry: StageGeometry = StageGeometry(),
                         errors: StageErrors | np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Every joint of the scissor linkage in the stage frame (paper Fig. 10a, eqs. 1 and 3).

    Parameters
    ----------
    joints : array_like, shape (..., 2), rad
        (θ1, θ2), the joint values (home + encoder).
    geometry : StageGeometry
        Designed r, d1, d2.
    errors : StageErrors or array_like (..., 7), optional
        δθ1, δθ2, δr, δd1, δd2, δx, δy; the linkage is then the modified one of eq. (3):
        angles θ + δθ, lengths r + δr, d1 + δd1, d2 + δd2, every point shifted by (δx, δy).

    Returns
    -------
    points : dict of str to ndarray, shape (..., 2), mm
        ``O`` the hinge-circle centre; ``A``, ``B`` the hinge points on the circle of
        radius r at the (modified) angles θ1, θ2; ``C`` where arms AD and BE cross
        (AC = BC = d1); ``D``, ``E`` the arm ends (CD = CE = d2); ``T`` the stage end
        (DT = ET = d2). NaN where the geometry is impossible (r sin(Δ/2) > d1).

    Notes
    -----
    With Δ = θ2 − θ1, ψ = (θ1 + θ2)/2, e = (cos ψ, sin ψ), e⊥ = (−sin ψ, cos ψ),
    h = r sin(Δ/2) (half of AB) and S = sqrt(1 − (h/d1)²), the midpoint of AB is
    M = r cos(Δ/2) e and::

        A = M − h e⊥,              B = M + h e⊥,
        C = M − d1 S e,
        D = C + (d2/d1)(C − A),    E = C + (d2/d1)(C − B),
        T = M − (d1 + 2 d2) S e = ρ(Δ) e       (eq. 1).

    A, C, D lie on one straight arm, as do B, C, E; CDTE is a rhombus of side d2.

    Examples
    --------
    >>> import numpy as np
    >>> pts = stage_linkage_points(np.radians([-15.0, 15.0]))
    >>> np.allclose(pts["T"], stage_fk(np.radians([-15.0, 15.0])))
    True
    >>> round(float(np.linalg.norm(pts["A"] - pts["C"])), 9)
    30.0
    """
    th1, th2, r, d1, d2, dx, dy = _unpack(joints, geometry, errors)
    psi = 0.5 * (th1 + th2)
    half = 0.5 * (th2 - th1)
    e = np.stack([np.cos(psi), np.sin(psi)], axis=-1)
    e_perp = np.stack([-np.sin(psi), np.cos(psi)], axis=-1)
    h = r * np.sin(half)
    with np.errstate(invalid="ignore"):
        S = np.sqrt(1.0 - (h / d1) ** 2)
    r, d1, d2, h, S = (np.asarray(v, float)[..., None] for v in (r, d1, d2, h, S))
    m = r * np.cos(half)[..., None] * e
    a = m - h * e_perp
    b = m + h * e_perp
    c = m - d1 * S * e
    offset = np.stack(np.broadcast_arrays(dx, dy), axis=-1)
    pts = {
        "O": np.zeros_like(m),
        "A": a,
        "B": b,
        "C": c,
        "D": c + (d2 / d1) * (c - a),
        "E": c + (d2 / d1) * (c - b),
        "T": m - (d1 + 2.0 * d2) * S * e,
    }
    return {k: v + offset for k, v in pts.items()}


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
    spans_zero : bool
        ρ changes sign over the limits (ρ_min ≤ 0 ≤ ρ_max), so the reachable set is a disc.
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
        """Distances the branch ``sign`` (−1: ρ < 0, +1: ρ > 0) reaches, or None.

        Parameters
        ----------
        sign : float
            The branch: negative for ρ < 0 (ψ = angle + π), otherwise ρ > 0 (ψ = angle).

        Returns
        -------
        interval : tuple of float (low, high), mm, or None
            Distances from the disc centre that branch reaches, low ≥ 0; None when the
            limits give no ρ of that sign.
        """
        if sign < 0:
            return None if self.rho_min_mm >= 0 else (max(0.0, -self.rho_max_mm), -self.rho_min_mm)
        return None if self.rho_max_mm <= 0 else (max(0.0, self.rho_min_mm), self.rho_max_mm)

    def describe(self) -> str:
        """"a disc of radius 34.896 mm" or "an annulus 17.019–34.896 mm from the disc centre".

        Returns
        -------
        str
            The reachable set in words, radii in mm to 3 decimals.
        """
        if self.inner_mm == 0.0:
            return f"a disc of radius {self.outer_mm:.3f} mm"
        return f"an annulus {self.inner_mm:.3f}–{self.outer_mm:.3f} mm from the disc centre"



def stage_reach(geometry: StageGeometry = StageGeometry(), errors: StageErrors | None = None) -> StageReach:
    """The reachable annulus of one stage within its Δ limits.

    Parameters
    ----------
    geometry : StageGeometry
        Designed r, d1, d2 (mm) and the Δ limits (rad) the reach is taken over.
    errors : StageErrors, optional
        Calibrated errors: the commanded limits then map to modified Δ* = Δ + δθ2 − δθ1
        with the modified lengths. Where the modified mechanism is singular inside the
        limits, the upper end is cut at the singular Δ.

    Returns
    -------
    StageReach
        ρ at the two (modified) limits, mm; both NaN when the modified lengths are not
        positive or the modified Δ interval is empty. δx, δy do not move the annulus'
        radii (they move its centre).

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


def stage_reach_mm(geometry: StageGeometry = StageGeometry(),
                   errors: StageErrors | None = None) -> tuple[float, float]:
    """(outer reach, two-solution radius) of the stage, mm.

    By design the outer reach is |ρ(Δ_min)| = 34.896 mm and points within
    ρ(Δ_max) = 15.636 mm also have a ρ > 0 solution. For other limits the reachable
    set can be an annulus: :func:`stage_reach` also gives the inner radius.

    Parameters
    ----------
    geometry : StageGeometry
        Designed r, d1, d2 (mm) and the Δ limits (rad).
    errors : StageErrors or array_like (7,), optional
        Calibrated errors (``StageErrors.NAMES`` order), as for :func:`stage_reach`.

    Returns
    -------
    outer_mm : float
        The largest distance from the disc centre the stage reaches, mm.
    two_solution_mm : float
        Distance within which both branches exist, mm; 0 when only one does.
    """
    reach = stage_reach(geometry, errors if errors is None else StageErrors.from_array(_errors_array(errors)))
    return reach.outer_mm, reach.two_solution_mm
