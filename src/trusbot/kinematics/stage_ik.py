"""Inverse kinematics of one scissor stage: the closed-form inverse of eq. (3).

With c = cos(Δ*/2) (Δ* the modified Δ), k = r/d1 and L = d1 + 2 d2, eq. (1) squared,
(r c − ρ)² = L² (1 − k² (1 − c²)), is a quadratic in c. Its root with
r c − ρ = L S ≥ 0 (S = sqrt(1 − k² sin²(Δ*/2))) and c ≥ cos(Δ_singular/2) is the
solution; one Newton step on ρ(c) − ρ_target brings it to machine precision. The
direction gives ψ (the disc centre ρ = 0 leaves ψ free: the present ψ is kept), and
θ1, θ2 = ψ ∓ Δ*/2 − δθ1,2.

A target at distance d from the disc centre has up to two solutions, ρ = −d
(the ρ < 0 branch, DESIGN.md §3's default) and ρ = +d (where d < ρ(Δ_max)).
:func:`stage_ik` is batch-first over points *and* error sets: ``points (..., 2)``
against ``errors (..., 7)`` broadcast together. Its result says per point whether it
is reachable, and if not why (:data:`IK_REASONS`), and gives the forward check's
residual, like Robotics Toolbox's ``IKSolution``.

The formula is written once, for arrays (:func:`_solve_branch`); one point with one
error set (the planner's case) runs the same steps in Python floats (a tenth of
the array path's time): the same operations in the same order, and numpy's own
``arccos``/``arctan2`` (its vectorised loops differ from libm's ``math`` in the last
bit for a few % of inputs), so the two are bit-equal (property-tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Literal

import numpy as np

from ..errors import ConfigError, ShapeError, UnreachableError
from ..params import StageErrors, StageGeometry
from .chunks import map_chunks
from .stage_fk import DELTA_TOLERANCE_RAD, _errors_array, _errors_of, stage_fk, stage_reach

__all__ = ["stage_ik", "StageIK", "IK_REASONS"]

#: Why a point has no solution (``StageIK.reason``); ``"ok"`` where it has one.
IK_REASONS = ("ok", "target not finite", "no such branch", "beyond reach", "inside reach")

#: Tolerances of the root selection: the quadratic's roots carry rounding of ~1e-12.
_ROOT_TOL_MM = 1e-9
_ROOT_TOL_C = 1e-12
#: Below this distance from the disc centre ψ is taken from the present joints, mm.
_CENTRE_MM = 1e-12

Branch = Literal["auto", "negative", "positive"]


@dataclass(frozen=True)
class StageIK:
    """Result of :func:`stage_ik`.

    Attributes
    ----------
    joints : ndarray, shape (..., 2), rad
        (θ1, θ2), θ1 in [−π, π); NaN where unreachable.
    reachable : ndarray of bool, shape (...)
        A solution with Δ within the limits exists (on the branch asked for).
    branch : ndarray of int, shape (...)
        −1 for the ρ < 0 solution, +1 for ρ > 0, 0 where unreachable.
    delta_rad : ndarray, shape (...)
        The commanded Δ = θ2 − θ1, rad (the modified Δ* less δθ2 − δθ1; NaN where unreachable).
    """

    joints: np.ndarray
    reachable: np.ndarray
    branch: np.ndarray
    delta_rad: np.ndarray
    target_mm: np.ndarray = field(repr=False, compare=False, default_factory=lambda: np.zeros(2))
    errors: np.ndarray = field(repr=False, compare=False, default_factory=lambda: np.zeros(7))
    geometry: StageGeometry = field(repr=False, compare=False, default=StageGeometry())
    requested: str = field(repr=False, compare=False, default="auto")

    @property
    def residual_mm(self) -> np.ndarray:
        """|f*(joints) − target| per point, mm, shape (...): the forward check; NaN where unreachable.

        Returns
        -------
        residual : ndarray, shape (...), mm
            Distance between eq. (3) at the solved joints (with the same errors) and the
            target; about 1e-13 mm where reachable, NaN where not. Computed on each access.
        """
        with np.errstate(invalid="ignore"):
            fk = stage_fk(self.joints, self.geometry, self.errors)
        return np.linalg.norm(fk - self.target_mm, axis=-1)

    @property
    def reason(self) -> np.ndarray:
        """Per point one of :data:`IK_REASONS`, shape (...) (``"ok"`` where reachable).

        Returns
        -------
        reason : ndarray of str, shape (...)
            ``"ok"``, ``"target not finite"``, ``"no such branch"`` (the branch asked for
            does not exist within the limits), ``"beyond reach"`` or ``"inside reach"``
            (the point is nearer the disc centre than the branch, or an annulus, reaches).
            Computed on each access, a Python loop over the unreachable points.
        """
        return _reasons(self)


def _constants(x: np.ndarray, geometry: StageGeometry) -> tuple:
    """(δθ1, δθ2, r, L, k², a, cc0, c_min, δx, δy) of the inverse for errors ``x`` (..., 7).

    a and cc0 are the quadratic's coefficients: a c² + b c + (d² + cc0) = 0 with
    b = −2 r ρ; c_min = cos(Δ_singular/2).
    """
    r = geometry.r_mm + x[..., 2]
    d1 = geometry.d1_mm + x[..., 3]
    L = d1 + 2.0 * (geometry.d2_mm + x[..., 4])
    with np.errstate(divide="ignore", invalid="ignore"):
        k2 = (r / d1) ** 2
        c_min = np.sqrt(np.clip(1.0 - 1.0 / k2, 0.0, 1.0))
    return (x[..., 0], x[..., 1], r, L, k2, r * r - L * L * k2, L * L * k2 - L * L, c_min,
            x[..., 5], x[..., 6])


@lru_cache(maxsize=64)
def _constants_of(errors: StageErrors | None, geometry: StageGeometry) -> tuple[float, ...]:
    return tuple(float(v) for v in _constants(_errors_of(errors), geometry))


def _point_constants(errors: StageErrors | None, geometry: StageGeometry) -> tuple[float, ...]:
    """:func:`_constants` of one (frozen) error set as Python floats, kept on the instance with
    its geometry (hashing the two dataclasses for a cache look-up costs a third of the IK)."""
    if errors is None:
        return _constants_of(None, geometry)
    cached = errors.__dict__.get("_ik_constants")
    if cached is None or cached[0] is not geometry:
        cached = (geometry, _constants_of(errors, geometry))
        object.__setattr__(errors, "_ik_constants", cached)
    return cached[1]


def _solve_branch(p: np.ndarray, k: tuple, sign: float, geometry: StageGeometry,
                  centre_psi: np.ndarray | None, q_out: np.ndarray, delta_out: np.ndarray) -> None:
    """The inverse of eq. (3) on one branch for points ``p`` (n, 2), written into the outputs.

    ``k`` is :func:`_constants` (scalars, or arrays of n rows); ``centre_psi`` (n,) the
    modified ψ* of the present joints, used at the disc centre (NaN or None: none).
    Unreachable rows (no root, or a Δ outside the limits) get NaN.
    """
    dth1, dth2, r, L, k2, a, cc0, c_min, dx, dy = k
    psi_offset = math.pi if sign < 0 else 0.0
    lo, hi = geometry.delta_limits_rad
    two_pi = 2.0 * math.pi
    # in place where it can be: the temporaries of a chunk stay in cache (kinematics/chunks.py)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):  # 1e308 targets: inf, refused
        qx = p[:, 0] - dx
        qy = p[:, 1] - dy
        dist2 = qx * qx
        dist2 += qy * qy
        rho = np.sqrt(dist2)
        if sign < 0:
            np.negative(rho, out=rho)
        b = rho * (-2.0 * r)
        disc = b * b
        disc -= (4.0 * a) * (dist2 + cc0)
        np.sqrt(disc, out=disc)
        two_a = 2.0 * a
        c = np.subtract(disc, b)                 # first root (−b + √D)/(2a)
        c /= two_a
        other = np.add(b, disc, out=b)           # second root (−b − √D)/(2a)
        other /= -two_a
        low_c, high_c = c_min - _ROOT_TOL_C, 1.0 + _ROOT_TOL_C
        first_ok = (r * c - rho >= -_ROOT_TOL_MM) & (c >= low_c) & (c <= high_c)
        other_ok = (r * other - rho >= -_ROOT_TOL_MM) & (other >= low_c) & (other <= high_c)
        c = np.where(first_ok, c, np.where(other_ok, other, np.nan))
        S = c * c                                # one Newton step on ρ(c) − ρ_target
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
        h = np.arccos(c, out=c)                  # Δ*/2
        psi = np.arctan2(qy, qx, out=qx)
        if centre_psi is not None:
            at_centre = (dist2 < _CENTRE_MM**2) & np.isfinite(centre_psi)
            psi = np.where(at_centre, centre_psi - psi_offset, psi)
        psi += psi_offset
        th1 = psi - h
        th1 -= dth1
        th2 = np.add(psi, h, out=psi)
        th2 -= dth2
        delta = np.subtract(th2, th1, out=delta_out)
        ok = (delta >= lo - DELTA_TOLERANCE_RAD) & (delta <= hi + DELTA_TOLERANCE_RAD)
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


def _branch(p: np.ndarray, x: np.ndarray, geometry: StageGeometry, sign: float,
            centre_psi: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Joints (n, 2) and commanded Δ (n,) of one branch; ``x`` (7,) or (n, 7); chunked."""
    n = p.shape[0]
    q = np.empty((n, 2))
    delta = np.empty(n)
    inputs: list[np.ndarray] = [p]
    if x.ndim == 2:
        inputs.append(x)
    if centre_psi is not None:
        inputs.append(centre_psi)
    shared = None if x.ndim == 2 else _constants(x, geometry)

    def kernel(*arrays: np.ndarray) -> None:
        pc, rest = arrays[0], list(arrays[1:-2])
        k = _constants(rest.pop(0), geometry) if shared is None else shared
        centre = rest.pop(0) if centre_psi is not None else None
        _solve_branch(pc, k, sign, geometry, centre, arrays[-2], arrays[-1])

    map_chunks(kernel, n, tuple(inputs), (q, delta))
    return q, delta


def _wrap(angle):
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def _wrap_scalar(angle: float) -> float:
    """:func:`_wrap` of a float (Python's float ``%`` is numpy's ``mod``)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def _point_branch(qx: float, qy: float, sign: float, k: tuple[float, ...], geometry: StageGeometry,
                  centre_psi: float | None) -> tuple[float, float, float, bool]:
    """:func:`_solve_branch` for one point in scalar ``math``: θ1, θ2, commanded Δ, ok."""
    dth1, dth2, r, L, k2, a, cc0, c_min, _, _ = k
    lo, hi = geometry.delta_limits_rad
    dist2 = qx * qx + qy * qy
    rho = sign * math.sqrt(dist2)
    b = -2.0 * r * rho
    disc2 = b * b - 4.0 * a * (dist2 + cc0)
    if not disc2 >= 0.0:
        return math.nan, math.nan, math.nan, False
    disc = math.sqrt(disc2)
    c = math.nan
    for root in ((disc - b) / (2.0 * a), -(b + disc) / (2.0 * a)):
        if r * root - rho >= -_ROOT_TOL_MM and c_min - _ROOT_TOL_C <= root <= 1.0 + _ROOT_TOL_C:
            c = root
            break
    if math.isnan(c):
        return math.nan, math.nan, math.nan, False
    S2 = 1.0 + k2 * (c * c - 1.0)
    if S2 > 0.0:
        S = math.sqrt(S2)
        fp = r - L * k2 * c / S
        if fp != 0.0:
            c -= (r * c - L * S - rho) / fp
    h = float(np.arccos(min(1.0, max(-1.0, c))))
    psi_offset = math.pi if sign < 0 else 0.0
    if centre_psi is not None and dist2 < _CENTRE_MM**2:
        direction = centre_psi - psi_offset
    else:
        direction = float(np.arctan2(qy, qx))
    psi = direction + psi_offset
    th1 = psi - h - dth1
    th2 = psi + h - dth2
    delta = th2 - th1
    if not lo - DELTA_TOLERANCE_RAD <= delta <= hi + DELTA_TOLERANCE_RAD:
        return math.nan, math.nan, math.nan, False
    shift = math.floor((th1 + math.pi) / (2.0 * math.pi)) * -(2.0 * math.pi)
    return th1 + shift, th2 + shift, delta, True


def _ik_floats(px: float, py: float, errors: StageErrors | None, geometry: StageGeometry, branch: str,
               current: tuple[float, float] | None) -> tuple[float, float, bool, int, float]:
    """One point (px, py) with one error set, in Python floats: θ1, θ2, ok, branch sign used, Δ.

    What :func:`stage_ik` runs for one point (and the planner for one target).
    """
    k = _point_constants(errors, geometry)
    qx, qy = px - k[8], py - k[9]
    centre = None
    if current is not None:
        c1, c2 = current
        centre = 0.5 * (c1 + c2 + k[0] + k[1])
    if branch == "positive":
        sol, sign = _point_branch(qx, qy, 1.0, k, geometry, centre), 1
    elif branch == "negative":
        sol, sign = _point_branch(qx, qy, -1.0, k, geometry, centre), -1
    else:
        neg = _point_branch(qx, qy, -1.0, k, geometry, centre)
        if current is None and neg[3]:
            sol, sign = neg, -1
        else:
            pos = _point_branch(qx, qy, 1.0, k, geometry, centre)
            if current is None or not neg[3]:
                use_pos = pos[3] and not neg[3]
            else:
                use_pos = pos[3] and (
                    max(abs(_wrap_scalar(pos[0] - c1)), abs(_wrap_scalar(pos[1] - c2)))
                    < max(abs(_wrap_scalar(neg[0] - c1)), abs(_wrap_scalar(neg[1] - c2))))
            sol, sign = (pos, 1) if use_pos else (neg, -1)
    th1, th2, delta, ok = sol
    return th1, th2, ok, sign, delta


def _ik_point(p: np.ndarray, errors: StageErrors | None, geometry: StageGeometry, branch: str,
              current) -> tuple[np.ndarray, bool, int, float]:
    """One point with one error set: joints (2,), ok, branch sign used, Δ."""
    near = None
    if current is not None:
        cur = np.asarray(current, float).reshape(-1)
        if cur.shape != (2,):
            raise ShapeError(f"current joints for one point must have shape (2,), got {np.shape(current)}")
        near = (float(cur[0]), float(cur[1]))
    th1, th2, ok, sign, delta = _ik_floats(float(p[0]), float(p[1]), errors, geometry, branch, near)
    return np.array([th1, th2]), ok, sign, delta


def stage_ik(points: np.ndarray, geometry: StageGeometry = StageGeometry(),
             errors: StageErrors | np.ndarray | None = None, *, branch: Branch = "auto",
             current: np.ndarray | None = None, strict: bool = True,
             stage_name: str = "stage") -> StageIK:
    """Joint values that put the (modified) stage end at ``points``: inverse of eq. (3).

    Parameters
    ----------
    points : array_like, shape (..., 2), mm
        Targets in the stage frame.
    geometry : StageGeometry
        Designed r, d1, d2 (mm) and the Δ limits (rad) a solution must respect.
    errors : StageErrors or array_like (..., 7), optional
        The calibrated errors (``StageErrors.NAMES`` order), broadcast against the
        points' leading shape; the IK then inverts f* (zero: eq. 1).
    branch : {"auto", "negative", "positive"}
        Which of the two solutions inside ρ(Δ_max): ``"auto"`` takes the one nearer
        to ``current`` if given, else ρ < 0 (DESIGN.md §3), and the other where the
        chosen one has none.
    current : array_like, shape (..., 2) or (2,), rad, optional
        Present joints: they choose the branch (and ψ at the disc centre). The
        result always has θ1 in [−π, π), so joint values stay bounded.
    strict : bool
        A point is unreachable when no branch allowed for it has a solution with Δ
        within ``geometry.delta_limits_rad``. If true (the default), raise
        :class:`~trusbot.errors.UnreachableError` for the first unreachable point in
        C order (never its subclass :class:`~trusbot.errors.JointLimitError`: a Δ
        limit is reported as the reach it allows). The message names the point, its
        flat row index in a batch, its distance from the disc centre and the reach
        of the branch asked for (of the whole stage for ``"auto"``) and by how much it
        misses; the error's ``limit`` is ``"<stage_name> reach"``, ``value`` the
        distance, ``allowed`` the nearest reachable distance, mm. If false, nothing
        is raised: unreachable points get ``reachable`` False, ``branch`` 0, NaN
        ``joints`` and ``delta_rad``, and a ``reason``.
    stage_name : str
        Used in error messages.

    Returns
    -------
    StageIK
        ``joints`` (..., 2) rad, ``reachable``, ``branch``, ``delta_rad`` (...), and on
        demand ``reason`` and ``residual_mm`` (...). The leading shape is that of the
        points broadcast with the errors.

    Raises
    ------
    UnreachableError
        If ``strict`` and a point is unreachable (see ``strict``).
    ShapeError
        If the points' (or errors') last axis is not 2 (7).

    Examples
    --------
    >>> import numpy as np
    >>> sol = stage_ik(np.array([10.0, 5.0]))
    >>> np.allclose(stage_fk(sol.joints), [10.0, 5.0])
    True
    >>> stage_ik(np.array([[10.0, 5.0], [40.0, 0.0]]), strict=False).reason.tolist()
    ['ok', 'beyond reach']
    """
    p = np.asarray(points, dtype=float)
    if p.shape[-1:] != (2,):
        raise ShapeError(f"stage points must have a last axis of 2 (x, y), got shape {p.shape}")
    if branch not in ("auto", "negative", "positive"):
        raise ConfigError(f"branch must be 'auto', 'negative' or 'positive', not {branch!r}")
    x = _errors_array(errors)
    if p.shape == (2,) and x.ndim == 1:
        hashable = errors if errors is None or isinstance(errors, StageErrors) else StageErrors.from_array(x)
        q, ok, sign, delta = _ik_point(p, hashable, geometry, branch, current)
        sol = StageIK(joints=q, reachable=np.asarray(ok), branch=np.asarray(sign if ok else 0),
                      delta_rad=np.asarray(delta), target_mm=p, errors=x, geometry=geometry,
                      requested=branch)
        all_ok = ok
    else:
        sol = _ik_batch(p, x, geometry, branch, current)
        all_ok = bool(sol.reachable.all())
    if strict and not all_ok:
        _raise_unreachable(sol, stage_name)
    return sol


def _ik_batch(p: np.ndarray, x: np.ndarray, geometry: StageGeometry, branch: str, current) -> StageIK:
    shape = np.broadcast_shapes(p.shape[:-1], x.shape[:-1])
    flat_p = np.ascontiguousarray(np.broadcast_to(p, shape + (2,))).reshape(-1, 2)
    flat_x = x if x.ndim == 1 else np.ascontiguousarray(np.broadcast_to(x, shape + (7,))).reshape(-1, 7)
    centre = None
    cur = None
    if current is not None:
        cur = np.broadcast_to(np.asarray(current, float), shape + (2,)).reshape(-1, 2)
        centre = 0.5 * (cur[:, 0] + cur[:, 1] + flat_x[..., 0] + flat_x[..., 1])
        centre = np.ascontiguousarray(np.broadcast_to(centre, (flat_p.shape[0],)))
    first = 1.0 if branch == "positive" else -1.0
    q, delta = _branch(flat_p, flat_x, geometry, first, centre)
    ok = np.isfinite(delta)
    use_pos = np.full(ok.shape, first > 0)
    if branch == "auto":
        # the other branch where it may be chosen: everywhere with `current`, else where ρ < 0 has none
        todo = np.ones(ok.shape, bool) if cur is not None else ~ok
        if todo.any():
            sub_x = flat_x if flat_x.ndim == 1 else flat_x[todo]
            q_pos, d_pos = _branch(flat_p[todo], sub_x, geometry, 1.0,
                                   None if centre is None else centre[todo])
            ok_pos = np.isfinite(d_pos)
            if cur is not None:
                better = (np.max(np.abs(_wrap(q_pos - cur[todo])), axis=-1)
                          < np.max(np.abs(_wrap(q[todo] - cur[todo])), axis=-1))
                take = ok_pos & (~ok[todo] | better)
            else:
                take = ok_pos
            idx = np.flatnonzero(todo)[take]
            q[idx], delta[idx], ok[idx], use_pos[idx] = q_pos[take], d_pos[take], True, True
    sign = np.where(ok, np.where(use_pos, 1, -1), 0)
    return StageIK(joints=q.reshape(shape + (2,)), reachable=ok.reshape(shape),
                   branch=sign.reshape(shape), delta_rad=delta.reshape(shape),
                   target_mm=flat_p.reshape(shape + (2,)),
                   errors=flat_x if flat_x.ndim == 1 else flat_x.reshape(shape + (7,)),
                   geometry=geometry, requested=branch)


def _reason_row(d: float, finite: bool, x: np.ndarray, geometry: StageGeometry, requested: str):
    """Why a target at distance ``d`` has no solution, and the reach it misses: (reason, what, allowed)."""
    if not finite:
        return "target not finite", None, None
    reach = stage_reach(geometry, StageErrors.from_array(x))
    if requested != "auto":
        interval = reach.branch_interval_mm(1.0 if requested == "positive" else -1.0)
        if interval is None:
            return "no such branch", reach, None
        lo, hi = interval
    else:
        lo, hi = reach.inner_mm, reach.outer_mm
    if d > hi:
        return "beyond reach", reach, (lo, hi)
    return "inside reach", reach, (lo, hi)


def _reasons(sol: StageIK) -> np.ndarray:
    ok = np.asarray(sol.reachable)
    out = np.full(ok.shape, "ok", dtype=f"<U{max(map(len, IK_REASONS))}")
    if ok.all():
        return out
    target = np.asarray(sol.target_mm)
    x = np.broadcast_to(sol.errors, ok.shape + (7,))
    for idx in zip(*np.nonzero(~ok)) if ok.ndim else [()]:
        px, py = target[idx]
        d = math.hypot(px - x[idx][5], py - x[idx][6])
        out[idx] = _reason_row(d, bool(np.isfinite(d)), x[idx], sol.geometry, sol.requested)[0]
    return out


def _mm(value: float) -> str:
    """A length for a message: 3 decimals, or 6 significant digits when it is huge."""
    return f"{value:.3f}" if abs(value) < 1e6 else f"{value:.6g}"


def _raise_unreachable(sol: StageIK, stage_name: str) -> None:
    """The :class:`UnreachableError` for the first unreachable point of ``sol``."""
    ok = np.asarray(sol.reachable)
    idx = np.unravel_index(int(np.argmin(ok.reshape(-1))), ok.shape) if ok.ndim else ()
    x = np.broadcast_to(sol.errors, ok.shape + (7,))[idx]
    geometry = sol.geometry
    px, py = (float(v) for v in np.asarray(sol.target_mm)[idx])
    d = math.hypot(px - float(x[5]), py - float(x[6]))
    where = f" (row {int(np.ravel_multi_index(idx, ok.shape))})" if ok.ndim else ""
    lo, hi = geometry.delta_limits_rad
    limits = f"Δ ∈ [{math.degrees(lo):.1f}°, {math.degrees(hi):.1f}°]"
    reason, reach, interval = _reason_row(d, math.isfinite(d), x, geometry, sol.requested)
    if reason == "target not finite":
        raise UnreachableError(f"{stage_name} target ({_mm(px)}, {_mm(py)}) mm{where} is not a finite point",
                               limit=f"{stage_name} reach", value=d)
    positive = sol.requested == "positive"
    if reason == "no such branch":
        raise UnreachableError(
            f"{stage_name} target ({_mm(px)}, {_mm(py)}) mm{where}: the ρ {'>' if positive else '<'} 0 "
            f"branch does not exist within {limits} (the stage reaches {reach.describe()} on the other)",
            limit=f"{stage_name} reach", value=d)
    inner, outer = interval
    allowed = outer if d > outer else inner
    if sol.requested != "auto":
        span = f"{outer:.3f}" if inner == 0.0 else f"{inner:.3f}–{outer:.3f}"
        what = f"the ρ {'>' if positive else '<'} 0 branch reaches {span} mm"
    else:
        # the reachable set is an annulus for some Δ limits (DESIGN §3 / stage_fk)
        what = "the stage reaches " + (f"{outer:.3f} mm" if inner == 0.0 else reach.describe())
    side = "beyond" if d > allowed else "inside"
    raise UnreachableError(
        f"{stage_name} target ({_mm(px)}, {_mm(py)}) mm{where} is {_mm(d)} mm from the disc centre; "
        f"{what} within {limits}: {side} by {_mm(abs(d - allowed))} mm",
        limit=f"{stage_name} reach", value=d, allowed=allowed)
