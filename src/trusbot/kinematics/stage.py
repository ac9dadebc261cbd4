"""Kinematics of one scissor stage: paper eqs. (1) and (3), their Jacobians and IK.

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
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np

from ..errors import ConfigError, ShapeError, UnreachableError
from ..params import StageErrors, StageGeometry
from .chunks import map_chunks

__all__ = [
    "rho_from_delta",
    "stage_fk",
    "stage_jacobian_joints",
    "stage_jacobian_errors",
    "stage_ik",
    "StageIK",
    "stage_reach_mm",
    "singularity_margin_rad",
    "manipulability",
    "stage_linkage_points",
    "LINKAGE_POINTS",
    "LINKAGE_LINKS",
]

_ZERO = StageErrors()


@lru_cache(maxsize=64)
def _errors_of(errors: StageErrors | None) -> np.ndarray:
    """The 7-vector of a (frozen, hashable) StageErrors, read-only, built once per value."""
    x = np.zeros(7) if errors is None else errors.as_array()
    x.flags.writeable = False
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

    Returns
    -------
    rho : ndarray, shape (...), mm
        NaN beyond the singular Δ, where the scissor cannot close.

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
    r = geometry.r_mm + float(x[2])
    d1 = geometry.d1_mm + float(x[3])
    L = d1 + 2.0 * (geometry.d2_mm + float(x[4]))
    th1, th2 = theta1 + float(x[0]), theta2 + float(x[1])
    psi, h = 0.5 * (th1 + th2), 0.5 * (th2 - th1)
    ks = r * math.sin(h) / d1
    S2 = 1.0 - ks * ks
    rho = r * math.cos(h) - L * math.sqrt(S2) if S2 >= 0.0 else math.nan
    return np.array([rho * math.cos(psi) + float(x[5]), rho * math.sin(psi) + float(x[6])])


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
    """
    if isinstance(joints, np.ndarray) and joints.shape == (2,) and not isinstance(errors, np.ndarray):
        # one pose (the planner's case): scalar arithmetic, a tenth of the array path's time
        x = _errors_array(errors)
        r, d1 = geometry.r_mm + float(x[2]), geometry.d1_mm + float(x[3])
        delta_singular = 2.0 * math.asin(min(1.0, max(-1.0, d1 / r))) if r != 0 else math.nan
        th1, th2 = float(joints[0]) + float(x[0]), float(joints[1]) + float(x[1])
        return np.asarray(delta_singular - (th2 - th1))
    th1, th2, r, d1, _, _, _ = _unpack(joints, geometry, errors)
    with np.errstate(invalid="ignore"):
        delta_singular = 2.0 * np.arcsin(np.clip(d1 / r, -1.0, 1.0))
    return delta_singular - (th2 - th1)


def manipulability(joints: np.ndarray, geometry: StageGeometry = StageGeometry(),
                   errors: StageErrors | np.ndarray | None = None) -> np.ndarray:
    """|det ∂T/∂θ| = |ρ ρ'|, mm²/rad², shape (...): zero at the disc centre."""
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


def stage_reach_mm(geometry: StageGeometry = StageGeometry(),
                   errors: StageErrors | None = None) -> tuple[float, float]:
    """(outer reach, two-solution radius) of the stage, mm.

    By design the outer reach is |ρ(Δ_min)| = 34.896 mm and points within
    ρ(Δ_max) = 15.636 mm also have a ρ > 0 solution. For other limits the reachable
    set can be an annulus: use :func:`trusbot.kinematics.stage_limits.stage_reach`,
    which also gives the inner radius.
    """
    from .stage_limits import stage_reach
    reach = stage_reach(geometry, errors if errors is None else StageErrors.from_array(_errors_array(errors)))
    return reach.outer_mm, reach.two_solution_mm


@dataclass(frozen=True)
class StageIK:
    """Result of :func:`stage_ik`.

    Attributes
    ----------
    joints : ndarray, shape (..., 2), rad
        (θ1, θ2); NaN where unreachable.
    reachable : ndarray of bool, shape (...)
    branch : ndarray of int, shape (...)
        −1 for the ρ < 0 solution, +1 for ρ > 0, 0 where unreachable.
    delta_rad : ndarray, shape (...)
        The commanded Δ = θ2 − θ1 (NaN where unreachable).
    """

    joints: np.ndarray
    reachable: np.ndarray
    branch: np.ndarray
    delta_rad: np.ndarray


def _solve_delta(rho_target, r, d1, d2):
    """Modified Δ* with ρ(Δ*) = rho_target on (0, Δ_singular); NaN if none.

    (r c − ρ)² = L²(1 − k²(1 − c²)) with c = cos(Δ/2), k = r/d1 is a quadratic in c;
    its root with r c − ρ = L S ≥ 0 and c ≥ cos(Δ_singular/2) is the solution.
    Two Newton steps on ρ(Δ) then bring it to machine precision.
    """
    L = d1 + 2.0 * d2
    k2 = (r / d1) ** 2
    a = r**2 - L**2 * k2
    b = -2.0 * r * rho_target
    cc = rho_target**2 - L**2 + L**2 * k2
    with np.errstate(invalid="ignore", divide="ignore"):
        disc = np.sqrt(b**2 - 4.0 * a * cc)
        roots = np.stack([(-b + disc) / (2.0 * a), (-b - disc) / (2.0 * a)])
        c_min = np.sqrt(np.clip(1.0 - 1.0 / k2, 0.0, 1.0))
        valid = (r * roots - rho_target >= -1e-9) & (roots >= c_min - 1e-12) & (roots <= 1.0 + 1e-12)
        roots = np.where(valid, roots, np.nan)
        c = np.where(np.isfinite(roots[0]), roots[0], roots[1])
        delta = 2.0 * np.arccos(np.clip(c, -1.0, 1.0))
        for _ in range(2):
            rho, rho_delta, *_ = _rho_derivatives(delta, r, d1, d2)
            step = (rho - rho_target) / rho_delta
            delta = np.where(np.isfinite(step), delta - step, delta)
    return delta


def _ik_branch_kernel(x: np.ndarray, geometry: StageGeometry, sign: float):
    """Inverse of eq. (3) on one branch (ρ = sign·|p − (δx, δy)|), for chunks of points.

    The same quadratic in c = cos(Δ*/2) as :func:`_solve_delta`, polished by one Newton
    step on ρ(c) = r c − L·sqrt(1 − k²(1 − c²)) itself (no trigonometry: ρ is
    algebraic in c; the quadratic alone round-trips to 4e-13 mm, one step to 3e-13),
    then Δ*/2 = arccos c and ψ* = atan2 (+ π on the ρ < 0 branch).
    Returns ``kernel(p (n, 2), joints_out (n, 2), delta_out (n,))``; unreachable
    points (no root, or the commanded Δ outside the limits) get NaN in both outputs.
    """
    dth1, dth2 = float(x[0]), float(x[1])
    r = geometry.r_mm + float(x[2])
    d1 = geometry.d1_mm + float(x[3])
    L = d1 + 2.0 * (geometry.d2_mm + float(x[4]))
    dx, dy = float(x[5]), float(x[6])
    k2 = (r / d1) ** 2
    a = r * r - L * L * k2
    cc0 = L * L * k2 - L * L
    c_min = math.sqrt(min(max(1.0 - 1.0 / k2, 0.0), 1.0))
    lo, hi = geometry.delta_limits_rad
    lo, hi = lo - 1e-12, hi + 1e-12
    psi_offset = math.pi if sign < 0 else 0.0
    two_pi = 2.0 * math.pi

    def kernel(p: np.ndarray, q_out: np.ndarray, delta_out: np.ndarray) -> None:
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):  # 1e308 targets: inf, refused
            qx = p[:, 0] - dx
            qy = p[:, 1] - dy
            rho = qx * qx
            rho += qy * qy
            cc = rho + cc0                       # ρ² − L² + L²k²
            np.sqrt(rho, out=rho)
            if sign < 0:
                np.negative(rho, out=rho)        # target ρ
            b = rho * (-2.0 * r)
            disc = b * b
            disc -= (4.0 * a) * cc
            np.sqrt(disc, out=disc)
            c = np.subtract(disc, b, out=cc)     # first root (−b + √D)/(2a)
            c /= 2.0 * a
            valid = (r * c - rho >= -1e-9) & (c >= c_min - 1e-12) & (c <= 1.0 + 1e-12)
            other = np.add(b, disc, out=b)       # second root (−b − √D)/(2a)
            other /= -2.0 * a
            c = np.where(valid, c, other)
            for _ in range(1):                   # Newton on ρ(c) − ρ_target
                S = c * c
                S -= 1.0
                S *= k2
                S += 1.0
                np.sqrt(S, out=S)
                f = r * c - L * S - rho
                fp = (-L * k2) * c
                fp /= S
                fp += r
                f /= fp
                c = np.where(np.isfinite(f), c - f, c)
            np.clip(c, -1.0, 1.0, out=c)
            h = np.arccos(c, out=c)              # Δ*/2
            psi = np.arctan2(qy, qx, out=qx)
            psi += psi_offset
            th1 = psi - h
            th1 -= dth1
            th2 = np.add(psi, h, out=psi)
            th2 -= dth2
            delta = np.subtract(th2, th1, out=delta_out)
            ok = (delta >= lo) & (delta <= hi)
            # θ1 in [−π, π): the discs turn back rather than wind up their drives
            shift = np.add(th1, math.pi, out=qy)
            shift /= two_pi
            np.floor(shift, out=shift)
            shift *= -two_pi
            np.add(th1, shift, out=q_out[:, 0])
            np.add(th2, shift, out=q_out[:, 1])
            bad = ~ok
            if bad.any():
                q_out[bad] = np.nan
                delta_out[bad] = np.nan
    return kernel


def _ik_one_branch(p: np.ndarray, x: np.ndarray, geometry: StageGeometry, sign: float):
    """Joints and commanded Δ of one branch for points (..., 2), chunked (NaN: unreachable)."""
    flat = np.ascontiguousarray(p).reshape(-1, 2)
    q = np.empty_like(flat)
    delta = np.empty(flat.shape[0])
    map_chunks(_ik_branch_kernel(x, geometry, sign), flat.shape[0], (flat,), (q, delta))
    return q.reshape(p.shape), delta.reshape(p.shape[:-1])


def _wrap_scalar(angle: float) -> float:
    return angle - 2.0 * math.pi * math.floor((angle + math.pi) / (2.0 * math.pi))


def _ik_point_branch(qx: float, qy: float, sign: float, consts: tuple,
                     cur_psi_star: float | None) -> tuple[float, float, float, bool]:
    """One branch of the IK of one point with ``math`` (no numpy): θ1, θ2, commanded Δ, ok.

    The same steps as :func:`_ik_branch_kernel`; at the disc centre ψ comes from the
    present joints when they are given.
    """
    dth1, dth2, r, L, k2, a, cc0, c_min, lo, hi = consts
    dist = math.hypot(qx, qy)
    rho = sign * dist
    b = -2.0 * r * rho
    disc = b * b - 4.0 * a * (dist * dist + cc0)
    if not disc >= 0.0:
        return math.nan, math.nan, math.nan, False
    disc = math.sqrt(disc)
    c = math.nan
    for root in ((disc - b) / (2.0 * a), -(b + disc) / (2.0 * a)):
        if r * root - rho >= -1e-9 and c_min - 1e-12 <= root <= 1.0 + 1e-12:
            c = root
            break
    if math.isnan(c):
        return math.nan, math.nan, math.nan, False
    S2 = 1.0 + k2 * (c * c - 1.0)
    if S2 > 0.0:  # one Newton step on ρ(c) − ρ_target
        S = math.sqrt(S2)
        c -= (r * c - L * S - rho) / (r - L * k2 * c / S)
    h = math.acos(min(1.0, max(-1.0, c)))
    if cur_psi_star is not None and dist < 1e-12:
        direction = cur_psi_star - (math.pi if sign < 0 else 0.0)
    else:
        direction = math.atan2(qy, qx)
    psi = direction + (math.pi if sign < 0 else 0.0)
    th1 = psi - h - dth1
    th2 = psi + h - dth2
    delta = th2 - th1
    if not lo - 1e-12 <= delta <= hi + 1e-12:
        return math.nan, math.nan, math.nan, False
    shift = _wrap_scalar(th1) - th1
    return th1 + shift, th2 + shift, delta, True


def _stage_ik_point(p: np.ndarray, x: np.ndarray, geometry: StageGeometry, branch: str,
                    current, strict: bool, stage_name: str) -> StageIK:
    """:func:`stage_ik` of one point (shape (2,)) in scalar arithmetic: ~10 µs, not ~100."""
    dth1, dth2 = float(x[0]), float(x[1])
    r = geometry.r_mm + float(x[2])
    d1 = geometry.d1_mm + float(x[3])
    L = d1 + 2.0 * (geometry.d2_mm + float(x[4]))
    k2 = (r / d1) ** 2
    lo, hi = geometry.delta_limits_rad
    consts = (dth1, dth2, r, L, k2, r * r - L * L * k2, L * L * k2 - L * L,
              math.sqrt(min(max(1.0 - 1.0 / k2, 0.0), 1.0)), lo, hi)
    qx, qy = float(p[0]) - float(x[5]), float(p[1]) - float(x[6])
    cur = None
    cur_psi_star = None
    if current is not None:
        cur = np.asarray(current, float).reshape(-1)
        if cur.shape != (2,):
            raise ShapeError(f"current joints for one point must have shape (2,), got {np.shape(current)}")
        c1, c2 = float(cur[0]), float(cur[1])
        cur_psi_star = 0.5 * (c1 + c2 + dth1 + dth2)
    if branch == "positive":
        sol = _ik_point_branch(qx, qy, 1.0, consts, cur_psi_star)
        use_pos = True
    elif branch == "negative" or cur is None:
        sol = _ik_point_branch(qx, qy, -1.0, consts, cur_psi_star)
        use_pos = False
    else:
        neg = _ik_point_branch(qx, qy, -1.0, consts, cur_psi_star)
        pos = _ik_point_branch(qx, qy, 1.0, consts, cur_psi_star)
        use_pos = pos[3] and (not neg[3] or (
            max(abs(_wrap_scalar(pos[0] - c1)), abs(_wrap_scalar(pos[1] - c2)))
            < max(abs(_wrap_scalar(neg[0] - c1)), abs(_wrap_scalar(neg[1] - c2)))))
        sol = pos if use_pos else neg
    th1, th2, delta, ok = sol
    if strict and not ok:
        _raise_unreachable(p, np.asarray(False), np.asarray(use_pos), x, geometry, branch, stage_name)
    return StageIK(joints=np.array([th1, th2]), reachable=np.asarray(ok),
                   branch=np.asarray((1 if use_pos else -1) if ok else 0),
                   delta_rad=np.asarray(delta))


def _wrap(angle):
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def stage_ik(points: np.ndarray, geometry: StageGeometry = StageGeometry(),
             errors: StageErrors | None = None, *,
             branch: Literal["auto", "negative", "positive"] = "auto",
             current: np.ndarray | None = None, strict: bool = True,
             stage_name: str = "stage") -> StageIK:
    """Joint values that put the (modified) stage end at ``points``: inverse of eq. (3).

    Parameters
    ----------
    points : array_like, shape (..., 2), mm
        Targets in the stage frame.
    geometry : StageGeometry
    errors : StageErrors, optional
        The calibrated errors; the IK then inverts f* (zero: eq. 1).
    branch : {"auto", "negative", "positive"}
        Which of the two solutions inside ρ(Δ_max): ``"auto"`` takes the one nearer
        to ``current`` if given, else ρ < 0 (DESIGN.md §3).
    current : array_like, shape (..., 2) or (2,), rad, optional
        Present joints: they choose the branch (and ψ at the disc centre). The
        result always has θ1 in [−π, π), so joint values stay bounded.
    strict : bool
        A point is unreachable when the branch used for it has no solution with Δ
        within ``geometry.delta_limits_rad``. If true (the default), raise
        :class:`~trusbot.errors.UnreachableError` for the first unreachable point in
        C order (never its subclass :class:`~trusbot.errors.JointLimitError`: a Δ
        limit is reported as the reach it allows). The message names the point, its
        flat row index in a batch, its distance from the disc centre and the reach
        of the branch asked for (of the whole stage for ``"auto"``) and by how much it
        misses; the error's ``limit`` is ``"<stage_name> reach"``, ``value`` the
        distance, ``allowed`` the nearest reachable distance, mm. If false, nothing
        is raised: unreachable points get ``reachable`` False, ``branch`` 0 and NaN
        ``joints`` and ``delta_rad``.
    stage_name : str
        Used in error messages.

    Returns
    -------
    StageIK

    Raises
    ------
    UnreachableError
        If ``strict`` and a point is unreachable (see ``strict``).

    Examples
    --------
    >>> import numpy as np
    >>> sol = stage_ik(np.array([10.0, 5.0]))
    >>> np.allclose(stage_fk(sol.joints), [10.0, 5.0])
    True
    """
    p = np.asarray(points, dtype=float)
    if p.shape[-1:] != (2,):
        raise ShapeError(f"stage points must have a last axis of 2 (x, y), got shape {p.shape}")
    if branch not in ("auto", "negative", "positive"):
        raise ConfigError(f"branch must be 'auto', 'negative' or 'positive', not {branch!r}")
    x = _errors_array(errors)
    if p.shape == (2,):
        return _stage_ik_point(p, x, geometry, branch, current, strict, stage_name)
    if current is None:
        # one branch only, chunked and threaded (the common case: batches without current)
        sign = 1.0 if branch == "positive" else -1.0
        q, delta_cmd = _ik_one_branch(p, x, geometry, sign)
        ok = np.isfinite(delta_cmd)
        if strict and not np.all(ok):
            _raise_unreachable(p, ok, np.full(ok.shape, sign > 0), x, geometry, branch,
                               stage_name)
        return StageIK(joints=q, reachable=np.asarray(ok), branch=np.where(ok, int(sign), 0),
                       delta_rad=delta_cmd)
    dth1, dth2 = x[0], x[1]
    r, d1, d2 = geometry.r_mm + x[2], geometry.d1_mm + x[3], geometry.d2_mm + x[4]
    qx, qy = p[..., 0] - x[5], p[..., 1] - x[6]
    dist = np.hypot(qx, qy)
    lo, hi = geometry.delta_limits_rad
    cur = None if current is None else np.broadcast_to(np.asarray(current, float), p.shape)
    if cur is not None:
        cur_psi_star = 0.5 * (cur[..., 0] + cur[..., 1] + dth1 + dth2)

    def solve(sign: float):
        delta_star = _solve_delta(sign * dist, r, d1, d2)
        direction = np.arctan2(qy, qx)
        if cur is not None:
            # At the disc centre any ψ works: keep the present one.
            direction = np.where(dist < 1e-12, cur_psi_star - (np.pi if sign < 0 else 0.0), direction)
        psi_star = direction + (np.pi if sign < 0 else 0.0)
        th1 = psi_star - 0.5 * delta_star - dth1
        th2 = psi_star + 0.5 * delta_star - dth2
        delta_cmd = th2 - th1
        ok = np.isfinite(delta_cmd) & (delta_cmd >= lo - 1e-12) & (delta_cmd <= hi + 1e-12)
        # θ1 always in [−π, π): the discs turn back rather than wind up their drives.
        shift = _wrap(th1) - th1
        return np.stack([th1 + shift, th2 + shift], axis=-1), ok, delta_cmd

    q_neg, ok_neg, d_neg = solve(-1.0)
    q_pos, ok_pos, d_pos = solve(+1.0)
    if branch == "negative" or (branch == "auto" and cur is None):
        use_pos = np.zeros(dist.shape, dtype=bool)
    elif branch == "positive":
        use_pos = np.ones(dist.shape, dtype=bool)
    else:
        dist_neg = np.max(np.abs(_wrap(q_neg - cur)), axis=-1)
        dist_pos = np.max(np.abs(_wrap(q_pos - cur)), axis=-1)
        use_pos = ok_pos & (~ok_neg | (dist_pos < dist_neg))
    q = np.where(use_pos[..., None], q_pos, q_neg)
    ok = np.where(use_pos, ok_pos, ok_neg)
    delta_cmd = np.where(use_pos, d_pos, d_neg)
    if strict and not np.all(ok):
        _raise_unreachable(p, ok, use_pos, x, geometry, branch, stage_name)
    nan = np.full_like(q, np.nan)
    return StageIK(
        joints=np.where(ok[..., None], q, nan),
        reachable=np.asarray(ok),
        branch=np.where(ok, np.where(use_pos, 1, -1), 0),
        delta_rad=np.where(ok, delta_cmd, np.nan),
    )


def _mm(value: float) -> str:
    """A length for a message: 3 decimals, or 6 significant digits when it is huge."""
    return f"{value:.3f}" if abs(value) < 1e6 else f"{value:.6g}"


def _raise_unreachable(p, ok, use_pos, x, geometry: StageGeometry, branch: str,
                       stage_name: str) -> None:
    """The :class:`UnreachableError` for the first point with ``ok`` false."""
    idx = np.unravel_index(int(np.argmin(ok.reshape(-1))), ok.shape) if ok.ndim else ()
    from .stage_limits import stage_reach
    reach = stage_reach(geometry, StageErrors.from_array(x))
    lo, hi = geometry.delta_limits_rad
    px, py = float(p[idx][0]), float(p[idx][1])
    d = math.hypot(px - float(x[5]), py - float(x[6]))
    positive = branch == "positive" or bool(np.asarray(use_pos)[idx])
    interval = reach.branch_interval_mm(1.0 if positive else -1.0) if branch != "auto" else None
    where = f" (row {int(np.ravel_multi_index(idx, ok.shape))})" if ok.ndim else ""
    limits = f"Δ ∈ [{math.degrees(lo):.1f}°, {math.degrees(hi):.1f}°]"
    if branch != "auto" and interval is None:
        raise UnreachableError(
            f"{stage_name} target ({_mm(px)}, {_mm(py)}) mm{where}: the ρ {'>' if positive else '<'} 0 "
            f"branch does not exist within {limits} (the stage reaches {reach.describe()} on the other)",
            limit=f"{stage_name} reach", value=d)
    if interval is not None and not interval[0] <= d <= interval[1]:
        allowed = interval[1] if d > interval[1] else interval[0]
        span = f"{interval[1]:.3f}" if interval[0] == 0.0 else f"{interval[0]:.3f}–{interval[1]:.3f}"
        what = f"the ρ {'>' if positive else '<'} 0 branch reaches {span} mm"
    else:
        # the reachable set is an annulus for some Δ limits (DESIGN §3 / stage_limits)
        allowed = reach.outer_mm if d > reach.outer_mm else reach.inner_mm
        what = "the stage reaches " + (f"{reach.outer_mm:.3f} mm" if reach.inner_mm == 0.0
                                       else reach.describe())
    side = "beyond" if d > allowed else "inside"
    raise UnreachableError(
        f"{stage_name} target ({_mm(px)}, {_mm(py)}) mm{where} is {_mm(d)} mm from the disc centre; "
        f"{what} within {limits}: {side} by {_mm(abs(d - allowed))} mm",
        limit=f"{stage_name} reach", value=d, allowed=allowed)
