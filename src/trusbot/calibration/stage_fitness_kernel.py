"""The stage fitness, eq. (7), for a whole swarm at once by angle addition.

ε(x) = (1/M) Σ_i |f*(θ_i; x) − P_i|². With ψ_i = (θ1 + θ2)/2, h_i = Δ_i/2 of pose i
and δψ = (δθ1 + δθ2)/2, δh = (δθ2 − δθ1)/2 of particle x:

    cos(h_i + δh) = cos h_i cos δh − sin h_i sin δh,   sin(h_i + δh) = sin h_i cos δh + cos h_i sin δh,

and the same for ψ. So the trigonometry is done once per pose (when the fitness is
built) and once per particle (per call); each (particle, pose) pair costs a few
multiplications and one square root, ρ = r cos h* − L·sqrt(1 − (r/d1)² sin² h*).

Two implementations of that one formula:

- :func:`stage_fitness_numpy`: numpy, the four angle additions as one matrix product
  (particles·4, 4) @ (4, poses), then eight passes over (particles, poses);
- a compiled loop with numba, when numba is installed (the ``fast`` extra,
  ``pip install trusbot[fast]``): about 3× the numpy one on the 288-pose protocol
  (``bench/kinematics.py`` measures both). Its machine code is cached on disk
  (``cache=True``), and numba is imported only when a fitness is first evaluated,
  never at the import of trusbot. ``TRUSBOT_NUMBA=0`` turns it off.

Both agree with each other and with eq. (3) evaluated by :func:`~trusbot.kinematics.stage_fk`
to 1e-12 relative (``tests/calibration/test_stage_fitness_kernel.py``). NaN (an
impossible geometry) is returned as +inf.
"""

from __future__ import annotations

import math
import os
from functools import lru_cache
from typing import Callable

import numpy as np

from ..params import StageGeometry

__all__ = ["PoseTrig", "pose_trig", "stage_fitness_numpy", "stage_fitness", "compiled_kernel",
           "stage_residuals", "stage_residual_jacobian"]


_POSE_CHUNK = 65536


class PoseTrig:
    """Per-pose quantities of eq. (7), computed once for a data set.

    Attributes
    ----------
    W : ndarray, shape (4, M)
        cos h, sin h, cos ψ, sin ψ of each pose (h = Δ/2).
    px, py : ndarray, shape (M,)
        Measured positions, mm.
    geometry : StageGeometry
        The designed r, d1, d2 (mm) the errors are added to.

    Parameters
    ----------
    joints : array_like, shape (M, 2), rad
        Commanded (θ1, θ2) per pose.
    measured : array_like, shape (M, 2), mm
        Measured stage ends, stage frame.
    geometry : StageGeometry
        The designed geometry.
    """

    __slots__ = ("W", "px", "py", "geometry", "last_terms")

    def __init__(self, joints: np.ndarray, measured: np.ndarray, geometry: StageGeometry) -> None:
        q = np.asarray(joints, float)
        m = np.asarray(measured, float)
        W = np.empty((4, q.shape[0]))
        for start in range(0, q.shape[0], _POSE_CHUNK):  # temporaries of one chunk only
            rows = slice(start, start + _POSE_CHUNK)
            psi = 0.5 * (q[rows, 0] + q[rows, 1])
            h = 0.5 * (q[rows, 1] - q[rows, 0])
            np.cos(h, out=W[0, rows])
            np.sin(h, out=W[1, rows])
            np.cos(psi, out=W[2, rows])
            np.sin(psi, out=W[3, rows])
        self.W = W
        self.px = m[:, 0]  # views: both kernels take strided arrays
        self.py = m[:, 1]
        self.geometry = geometry
        self.last_terms: tuple = (b"", ())  # (x bytes, terms): least squares asks fun and jac at one x


def pose_trig(joints: np.ndarray, measured: np.ndarray, geometry: StageGeometry) -> PoseTrig:
    """:class:`PoseTrig` of joints (M, 2) rad and measured points (M, 2) mm.

    Parameters
    ----------
    joints : array_like, shape (M, 2), rad
        Commanded (θ1, θ2) per pose.
    measured : array_like, shape (M, 2), mm
        Measured stage ends, stage frame.
    geometry : StageGeometry
        The designed r, d1, d2, mm.

    Returns
    -------
    PoseTrig
        cos/sin of h and ψ per pose, and the measured x, y (views of ``measured``).
    """
    return PoseTrig(joints, measured, geometry)


_NUMPY_BLOCK = 1 << 18  # particle × pose pairs per block of the numpy form (memory bound)


def stage_fitness_numpy(X: np.ndarray, poses: PoseTrig) -> np.ndarray:
    """Eq. (7) for particles X (P, 7), shape (P,); numpy only.

    Swarms of up to :data:`_NUMPY_BLOCK` particle × pose pairs (28 × 288 is 8064) are one
    block; larger ones are summed over blocks of poses, so the temporaries stay bounded.

    Parameters
    ----------
    X : array_like, shape (P, 7)
        Particles: stage errors in ``StageErrors.NAMES`` order (rad, mm).
    poses : PoseTrig
        The data set (:func:`pose_trig`).

    Returns
    -------
    ndarray, shape (P,), mm²
        ε = (1/M) Σ_i |f*(θ_i; x) − P_i|²; +inf where a particle's geometry is impossible.
    """
    X = np.asarray(X, float)
    n, M = X.shape[0], poses.W.shape[1]
    if n * M <= _NUMPY_BLOCK:
        return _numpy_block(X, poses.W, poses.px, poses.py, poses.geometry, M)
    step = max(1, _NUMPY_BLOCK // max(n, 1))
    total = np.zeros(n)
    for start in range(0, M, step):
        rows = slice(start, start + step)
        part = _numpy_block(X, poses.W[:, rows], poses.px[rows], poses.py[rows], poses.geometry, 1)
        total += part
    total /= M
    return np.where(np.isfinite(total), total, np.inf)


def _numpy_block(X: np.ndarray, W: np.ndarray, px: np.ndarray, py: np.ndarray, g: StageGeometry,
                 divide_by: int) -> np.ndarray:
    """Σ over the poses of W of the squared residual norms, ÷ ``divide_by``, +inf where undefined."""
    n, M = X.shape[0], W.shape[1]
    dpsi = 0.5 * (X[:, 0] + X[:, 1])
    dh = 0.5 * (X[:, 1] - X[:, 0])
    r = g.r_mm + X[:, 2]
    d1 = g.d1_mm + X[:, 3]
    L = d1 + 2.0 * (g.d2_mm + X[:, 4])
    k = r / d1
    cdh, sdh, cdp, sdp = np.cos(dh), np.sin(dh), np.cos(dpsi), np.sin(dpsi)
    coef = np.zeros((n, 4, 4))
    coef[:, 0, 0], coef[:, 0, 1] = r * cdh, -r * sdh      # r cos h*
    coef[:, 1, 0], coef[:, 1, 1] = k * sdh, k * cdh       # (r/d1) sin h*
    coef[:, 2, 2], coef[:, 2, 3] = cdp, -sdp              # cos ψ*
    coef[:, 3, 2], coef[:, 3, 3] = sdp, cdp               # sin ψ*
    R = (coef.reshape(4 * n, 4) @ W).reshape(n, 4, M)
    A, B, C, D = R[:, 0], R[:, 1], R[:, 2], R[:, 3]
    B *= B
    np.subtract(1.0, B, out=B)
    with np.errstate(invalid="ignore"):
        np.sqrt(B, out=B)
        B *= L[:, None]
        A -= B                                            # ρ
        C *= A
        C += np.subtract.outer(X[:, 5], px)               # x residual
        D *= A
        D += np.subtract.outer(X[:, 6], py)               # y residual
        C *= C
        D *= D
        C += D
        value = C.sum(axis=1) / divide_by
    return np.where(np.isfinite(value), value, np.inf)


def _kernel_source(X, W, px, py, r0, d10, d20, out):  # pragma: no cover - compiled by numba
    """The loop numba compiles: the same operations as :func:`stage_fitness_numpy`."""
    n = X.shape[0]
    M = W.shape[1]
    for p in range(n):
        dpsi = 0.5 * (X[p, 0] + X[p, 1])
        dh = 0.5 * (X[p, 1] - X[p, 0])
        r = r0 + X[p, 2]
        d1 = d10 + X[p, 3]
        L = d1 + 2.0 * (d20 + X[p, 4])
        k = r / d1
        cdh, sdh = np.cos(dh), np.sin(dh)
        cdp, sdp = np.cos(dpsi), np.sin(dpsi)
        rc, rs, kc, ks = r * cdh, r * sdh, k * cdh, k * sdh
        dx, dy = X[p, 5], X[p, 6]
        acc = 0.0
        for i in range(M):
            ch, sh, cp, sp = W[0, i], W[1, i], W[2, i], W[3, i]
            s = ks * ch + kc * sh
            rho = rc * ch - rs * sh - L * np.sqrt(1.0 - s * s)
            ex = rho * (cp * cdp - sp * sdp) + (dx - px[i])
            ey = rho * (sp * cdp + cp * sdp) + (dy - py[i])
            acc += ex * ex + ey * ey
        out[p] = acc / M
    return out


@lru_cache(maxsize=1)
def compiled_kernel() -> Callable | None:
    """The numba-compiled kernel, or None (numba missing, or ``TRUSBOT_NUMBA=0``).

    The first call imports numba and loads (or, the very first time, compiles and
    caches) the machine code; later calls return it at once.

    Returns
    -------
    callable or None
        ``kernel(X (P, 7), W (4, M), px (M,), py (M,), r, d1, d2, out (P,)) -> out``, ε of
        eq. (7) per particle in mm² (NaN, not +inf, where undefined); None when numba is
        missing, fails to compile, or ``TRUSBOT_NUMBA=0``. The environment is read on the
        first call only (the result is cached).
    """
    if os.environ.get("TRUSBOT_NUMBA", "1").strip() == "0":
        return None
    try:
        import numba
    except ImportError:
        return None
    sig = "float64[:](float64[:, :], float64[:, :], float64[:], float64[:], float64, float64, float64, float64[:])"
    try:
        return numba.njit(sig, cache=True, nogil=True, error_model="numpy")(_kernel_source)
    except Exception:  # a broken numba install must not break calibration
        return None


def stage_fitness(X: np.ndarray, poses: PoseTrig) -> np.ndarray:
    """Eq. (7) for particles X (P, 7): the compiled kernel if available, else numpy.

    Parameters
    ----------
    X : array_like, shape (P, 7)
        Particles: stage errors in ``StageErrors.NAMES`` order (rad, mm).
    poses : PoseTrig
        The data set (:func:`pose_trig`).

    Returns
    -------
    ndarray, shape (P,), mm²
        As :func:`stage_fitness_numpy` (to 1e-12 relative).
    """
    kernel = compiled_kernel()
    if kernel is None:
        return stage_fitness_numpy(X, poses)
    X = np.ascontiguousarray(X, dtype=float)
    g = poses.geometry
    value = kernel(X, poses.W, poses.px, poses.py, float(g.r_mm), float(g.d1_mm),
                   float(g.d2_mm), np.empty(X.shape[0]))
    if not np.isfinite(value.sum()):  # one reduction in the common all-finite case
        value[~np.isfinite(value)] = np.inf
    return value


def _pose_terms(x: np.ndarray, poses: PoseTrig):
    """cos/sin of ψ* and h* at every pose for one error vector x (7,), by angle addition."""
    key = x.tobytes()
    last_key, last = poses.last_terms
    if key == last_key:
        return last
    g = poses.geometry
    dpsi = 0.5 * (x[0] + x[1])
    dh = 0.5 * (x[1] - x[0])
    cdh, sdh, cdp, sdp = math.cos(dh), math.sin(dh), math.cos(dpsi), math.sin(dpsi)
    ch, sh, cp, sp = poses.W
    c = ch * cdh - sh * sdh
    s = sh * cdh + ch * sdh
    cpsi = cp * cdp - sp * sdp
    spsi = sp * cdp + cp * sdp
    r = g.r_mm + x[2]
    d1 = g.d1_mm + x[3]
    L = d1 + 2.0 * (g.d2_mm + x[4])
    terms = (c, s, cpsi, spsi, r, d1, L)
    poses.last_terms = (key, terms)
    return terms


def stage_residuals(x: np.ndarray, poses: PoseTrig) -> np.ndarray:
    """Model minus measurement of eq. (7) for one error vector x (7,): shape (M, 2), mm.

    Parameters
    ----------
    x : array_like, shape (7,)
        Stage errors, ``StageErrors.NAMES`` order (rad, mm).
    poses : PoseTrig
        The data set; its cache of the per-pose trigonometry for the last x is updated.

    Returns
    -------
    ndarray, shape (M, 2), mm
        f*(θ_i; x) − P_i; NaN where the geometry is impossible.
    """
    x = np.asarray(x, float)
    c, s, cpsi, spsi, r, d1, L = _pose_terms(x, poses)
    ks = s * (r / d1)
    ks *= ks
    with np.errstate(invalid="ignore"):
        S = np.sqrt(1.0 - ks)
    rho = r * c - L * S
    out = np.empty((c.shape[0], 2))
    np.multiply(rho, cpsi, out=out[:, 0])
    out[:, 0] += x[5] - poses.px
    np.multiply(rho, spsi, out=out[:, 1])
    out[:, 1] += x[6] - poses.py
    return out


def stage_residual_jacobian(x: np.ndarray, poses: PoseTrig) -> np.ndarray:
    """∂(residuals)/∂x of eq. (7) at one error vector x (7,): shape (M, 2, 7).

    The columns of :func:`~trusbot.kinematics.stage_fk.stage_jacobian_errors` (same
    formulas: ∂T/∂δθ1,2 = ∓ρ_Δ e + ½ρ e⊥, ∂T/∂(δr, δd1, δd2) = (ρ_r, ρ_d1, ρ_d2) e,
    ∂T/∂(δx, δy) = unit vectors), with the trigonometry by angle addition.

    Parameters
    ----------
    x : array_like, shape (7,)
        The stage errors the derivative is taken at, ``StageErrors.NAMES`` order.
    poses : PoseTrig
        The data set.

    Returns
    -------
    ndarray, shape (M, 2, 7)
        mm/rad for δθ1, δθ2, mm/mm for the rest.
    """
    x = np.asarray(x, float)
    c, s, cpsi, spsi, r, d1, L = _pose_terms(x, poses)
    k2 = (r / d1) ** 2
    s2 = s * s
    with np.errstate(invalid="ignore", divide="ignore"):
        S = np.sqrt(1.0 - k2 * s2)
        rho = r * c - L * S
        LsS = L * s / S
        rho_delta = 0.5 * (k2 * c * LsS - r * s)
        rho_r = c + (r / d1**2) * s * LsS
        rho_d1 = -S - (r**2 / d1**3) * s * LsS
    # column k of J is a_k e + b_k e⊥ with e = (cos ψ*, sin ψ*), e⊥ = (−sin ψ*, cos ψ*)
    a = np.column_stack([-rho_delta, rho_delta, rho_r, rho_d1, -2.0 * S])   # (M, 5)
    half = (0.5 * rho)[:, None]                                            # b of δθ1, δθ2
    M = c.shape[0]
    J = np.zeros((M, 2, 7))
    np.multiply(a, cpsi[:, None], out=J[:, 0, :5])
    np.multiply(a, spsi[:, None], out=J[:, 1, :5])
    J[:, 0, :2] -= half * spsi[:, None]
    J[:, 1, :2] += half * cpsi[:, None]
    J[:, 0, 5] = 1.0
    J[:, 1, 6] = 1.0
    return J
