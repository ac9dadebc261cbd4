"""The needle driver's calibrated model: where the tip is for a guide line T1→T2 (our model).

With u the guide line of eq. (4), its frame (:func:`needle_frame`) and the six
errors of :class:`~trusbot.params.NeedleErrors`:

    d   = (u + dtilt_a · n_a + dtilt_b · n_b) / |…|
    E   = ecc_a · n_a + ecc_b · n_b,    e(φ) = cos φ · E + sin φ · (u × E)
    tip = T2 + d · ((1 + dscale) · s + ds0) + e(φ)

At zero errors tip = T2 + u · s (DESIGN.md §3). Every function broadcasts, so a
swarm of error vectors ``(P, 1, 6)`` against ``N`` poses is one call.
"""

from __future__ import annotations

import numpy as np

from ..params import NeedleErrors
from .assembly import needle_axis

__all__ = ["needle_frame", "needle_direction", "needle_tip", "needle_tip_jacobian",
           "needle_tip_axis_jacobian", "insertion_for_target"]


def needle_frame(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (n_a, n_b) perpendicular to the needle axis ``u`` (..., 3).

    n_a = (u × ŷ)/|u × ŷ| and n_b = n_a × u: for a vertical needle (u = −z) these are
    +x and +y. Defined for every needle the positioner can hold (tilt ≤ 25° from −z;
    only a needle along ±y would leave n_a undefined).

    Parameters
    ----------
    u : array_like, shape (..., 3)
        Needle axis direction (unit: the frame is orthonormal only for a unit ``u``).

    Returns
    -------
    n_a, n_b : ndarray, shape (..., 3)
        Unit vectors with n_a ⊥ u, n_b = n_a × u; NaN where u ∥ ±y.

    Examples
    --------
    >>> n_a, n_b = needle_frame(np.array([0.0, 0.0, -1.0]))
    >>> n_a.tolist(), (n_b + 0.0).tolist()
    ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    """
    u = np.asarray(u, float)
    # u × ŷ = (−u_z, 0, u_x)
    n_a = np.stack([-u[..., 2], np.zeros_like(u[..., 0]), u[..., 0]], axis=-1)
    n_a = n_a / np.linalg.norm(n_a, axis=-1, keepdims=True)
    return n_a, np.cross(n_a, u)


def _errors(errors: NeedleErrors | np.ndarray | None) -> np.ndarray:
    return NeedleErrors.array_from(errors)


def _path(u: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(n_a, n_b, g, d) of a guide direction ``u`` and error array ``e``: g = u + tilts, d = g/|g|."""
    u = np.asarray(u, float)
    n_a, n_b = needle_frame(u)
    g = u + e[..., 2:3] * n_a + e[..., 3:4] * n_b
    return n_a, n_b, g, g / np.linalg.norm(g, axis=-1, keepdims=True)


def needle_direction(u: np.ndarray, errors: NeedleErrors | np.ndarray | None = None) -> np.ndarray:
    """Unit direction d (..., 3) of the needle's path: the guide line ``u`` tilted by dtilt_a, dtilt_b.

    Parameters
    ----------
    u : array_like, shape (..., 3)
        Unit guide direction T1→T2 (eq. 4).
    errors : NeedleErrors or array_like (..., 6), optional
        The needle driver's errors (``NeedleErrors.NAMES`` order); only dtilt_a, dtilt_b
        (rad, small-angle: added along n_a, n_b) act here. Zero when omitted (d = u).

    Returns
    -------
    d : ndarray, shape (..., 3)
        (u + dtilt_a n_a + dtilt_b n_b)/|…|, unit.
    """
    return _path(u, _errors(errors))[3]


def _eccentricity(n_a, n_b, rotation_rad, e) -> np.ndarray:
    # u × n_a = −n_b and u × n_b = n_a, so e(φ) has these two components
    c, s = np.cos(rotation_rad)[..., None], np.sin(rotation_rad)[..., None]
    return (e[..., 4:5] * c + e[..., 5:6] * s) * n_a + (e[..., 5:6] * c - e[..., 4:5] * s) * n_b


def needle_tip(t1: np.ndarray, t2: np.ndarray, insertion_mm, rotation_rad,
               errors: NeedleErrors | np.ndarray | None = None) -> np.ndarray:
    """The needle tip in the base frame, (..., 3) mm.

    Parameters
    ----------
    t1, t2 : array_like, shape (..., 3), mm
        The stage ends (the guide line), e.g. from
        :func:`~trusbot.kinematics.assembly.stage_end_points`.
    insertion_mm, rotation_rad : array_like, shape (...)
        ``needle_insertion_mm`` s (mm) and ``needle_rotation_rad`` φ (rad). Note the
        order: insertion before rotation, the reverse of ``JOINT_NAMES``. Not checked
        against the stroke limits.
    errors : NeedleErrors or array_like (..., 6), optional
        Zero when omitted: then tip = T2 + u·s exactly (and φ plays no part).

    Returns
    -------
    ndarray, shape (..., 3), mm
        T2 + d·((1 + dscale) s + ds0) + e(φ), base frame.

    Examples
    --------
    >>> t1, t2 = np.array([0.0, 0.0, -25.0]), np.array([0.0, 0.0, -130.0])
    >>> needle_tip(t1, t2, 50.0, 0.0, NeedleErrors(ds0=1.0, dscale=0.01, ecc_a=0.2))
    array([   0.2,    0. , -181.5])
    """
    t2 = np.asarray(t2, float)
    u = needle_axis(t1, t2)
    s = np.asarray(insertion_mm, float)
    if errors is None:
        return t2 + u * s[..., None]
    e = _errors(errors)
    n_a, n_b, _, d = _path(u, e)
    length = (1.0 + e[..., 1:2]) * s[..., None] + e[..., 0:1]
    return t2 + d * length + _eccentricity(n_a, n_b, np.asarray(rotation_rad, float), e)


def needle_tip_jacobian(t1: np.ndarray, t2: np.ndarray, insertion_mm, rotation_rad,
                        errors: NeedleErrors | np.ndarray | None = None) -> np.ndarray:
    """Analytic d tip / d errors, (..., 3, 6), columns in ``NeedleErrors.NAMES`` order.

    Units: mm per mm (ds0, ecc_a, ecc_b), mm per unit scale (dscale), mm per rad (tilts).

    Parameters
    ----------
    t1, t2 : array_like, shape (..., 3), mm
        The stage ends (the guide line).
    insertion_mm, rotation_rad : array_like, shape (...)
        s (mm) and φ (rad), as :func:`needle_tip`.
    errors : NeedleErrors or array_like (..., 6), optional
        The errors the derivative is taken at; zero when omitted.

    Returns
    -------
    jacobian : ndarray, shape (..., 3, 6)
        Rows (x, y, z) of the tip; columns ds0, dscale, dtilt_a, dtilt_b, ecc_a, ecc_b
        (mm/mm, mm per unit scale, mm/rad, mm/rad, mm/mm, mm/mm).
    """
    u = needle_axis(t1, t2)
    s = np.asarray(insertion_mm, float)[..., None]
    phi = np.asarray(rotation_rad, float)
    e = _errors(errors)
    n_a, n_b, g, d = _path(u, e)
    a, b = e[..., 2:3], e[..., 3:4]
    norm = np.sqrt(1.0 + a * a + b * b)  # |g|: u, n_a, n_b are orthonormal
    length = (1.0 + e[..., 1:2]) * s + e[..., 0:1]
    dd_da = n_a / norm - g * a / norm**3
    dd_db = n_b / norm - g * b / norm**3
    c, sn = np.cos(phi)[..., None], np.sin(phi)[..., None]
    columns = np.broadcast_arrays(d, d * s, dd_da * length, dd_db * length,
                                  c * n_a - sn * n_b, sn * n_a + c * n_b)
    return np.stack(columns, axis=-1)


def _cross_matrix(v: np.ndarray) -> np.ndarray:
    """[v]× (..., 3, 3): [v]× w = v × w."""
    z = np.zeros_like(v[..., 0])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1), np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def needle_tip_axis_jacobian(u: np.ndarray, insertion_mm, rotation_rad,
                             errors: NeedleErrors | np.ndarray | None = None) -> np.ndarray:
    """Analytic ∂tip/∂u (..., 3, 3) of tip = T2 + d(u)·L + e(u, φ) at a unit guide direction ``u``.

    The derivative with respect to u as a free vector (the frame n_a = (u × ŷ)/|u × ŷ|,
    n_b = n_a × u and d = g/|g|, g = u + dtilt_a·n_a + dtilt_b·n_b, differentiated through);
    compose with ∂u/∂p = (I − u uᵀ)/|p| for u = p/|p|. mm per unit of u.

    Parameters
    ----------
    u : array_like, shape (..., 3)
        Unit guide direction T1→T2 (not along ±y).
    insertion_mm, rotation_rad : array_like, shape (...)
        s (mm) and φ (rad), as :func:`needle_tip`.
    errors : NeedleErrors or array_like (..., 6), optional
        The needle driver's errors; zero when omitted (then d = u/|u| and the result is
        s (I − u uᵀ)).

    Returns
    -------
    jacobian : ndarray, shape (..., 3, 3), mm
        ``jacobian[..., i, j]`` = ∂tip_i/∂u_j, with T2 held fixed.
    """
    u = np.asarray(u, float)
    e = _errors(errors)
    s = np.asarray(insertion_mm, float)[..., None, None]
    phi = np.asarray(rotation_rad, float)[..., None, None]
    n_a, n_b, g, d = _path(u, e)
    w = np.linalg.norm(np.stack([-u[..., 2], u[..., 0]], -1), axis=-1)[..., None, None]
    W = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])  # ∂(u × ŷ)/∂u
    eye = np.eye(3)
    dn_a = (eye - n_a[..., :, None] * n_a[..., None, :]) @ W / w
    dn_b = _cross_matrix(n_a) - _cross_matrix(u) @ dn_a
    a, b = e[..., 2, None, None], e[..., 3, None, None]
    norm = np.linalg.norm(g, axis=-1)[..., None, None]
    dd = (eye - d[..., :, None] * d[..., None, :]) @ (eye + a * dn_a + b * dn_b) / norm
    length = (1.0 + e[..., 1, None, None]) * s + e[..., 0, None, None]
    c, sn = np.cos(phi), np.sin(phi)
    c1 = e[..., 4, None, None] * c + e[..., 5, None, None] * sn
    c2 = e[..., 5, None, None] * c - e[..., 4, None, None] * sn
    return length * dd + c1 * dn_a + c2 * dn_b


def insertion_for_target(t1: np.ndarray, t2: np.ndarray, target_mm: np.ndarray, rotation_rad,
                         errors: NeedleErrors | np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The insertion that brings the tip nearest to ``target_mm``, and where the tip then misses it.

    The tip moves on the line T2 + e(φ) + d·λ; the insertion puts it at the foot of
    the target on that line: s = ((target − T2 − e(φ))·d − ds0)/(1 + dscale).

    Parameters
    ----------
    t1, t2 : array_like, shape (..., 3), mm
        The stage ends (the guide line), base frame.
    target_mm : array_like, shape (..., 3), mm
        The target, base frame.
    rotation_rad : array_like, shape (...), rad
        Needle rotation φ (moves the tip only through the eccentricity).
    errors : NeedleErrors or array_like (..., 6), optional
        The needle driver's errors; zero when omitted.

    Returns
    -------
    insertion_mm : ndarray, shape (...)
        The insertion s, mm; not checked against the stroke limits (it is negative for a
        target behind T2).
    miss_mm : ndarray, shape (..., 3)
        tip − target at that insertion (perpendicular to d): what the guide line must
        be moved by for the tip to land on the target.
    """
    t2 = np.asarray(t2, float)
    u = needle_axis(t1, t2)
    e = _errors(errors)
    n_a, n_b, _, d = _path(u, e)
    start = t2 + _eccentricity(n_a, n_b, np.asarray(rotation_rad, float), e)
    along = np.sum((np.asarray(target_mm, float) - start) * d, axis=-1)
    insertion = (along - e[..., 0]) / (1.0 + e[..., 1])
    tip = start + d * along[..., None]
    return insertion, tip - target_mm
