"""The planner's arithmetic on coordinate columns: Python floats for one target, arrays for a batch.

Both classes offer the same few functions, and the kinematics each calls: :class:`_Floats`
the float forms the kinematics' own one-pose paths run, :class:`_Arrays` their public array
functions. The planner's checks (:mod:`trusbot.planning._checks`) are written once against them.
"""

from __future__ import annotations

import math

import numpy as np

from ..kinematics.assembly import _line_plane_floats, line_plane_intersection
from ..kinematics.compliance import deflected_stage_fk, deflected_stage_ik
from ..kinematics.probe import _probe_joints_one, probe_joints
from ..kinematics.robot import _limit_bounds, _limit_code_one, joint_limit_codes
from ..kinematics.stage_fk import _errors_of, _fk_floats, _margin_floats, singularity_margin_rad, stage_fk
from ..kinematics.stage_ik import _ik_floats, stage_ik
from ..params import RobotGeometry
from .result import _OK

class _Floats:
    """The column arithmetic of one target, on Python floats, and the kinematics' one-pose paths.

    numpy's ``arccos``/``cos``/``sin`` (not libm's ``math``): they are what the arrays use,
    so a target's plan is bit-equal to its row of a batch. The kinematics are called through
    the float forms their own one-pose paths run (no result objects), :class:`_Arrays` through
    their public array functions.
    """

    batch = False

    @staticmethod
    def where(cond, a, b):
        return a if cond else b

    @staticmethod
    def sqrt(x: float) -> float:
        return math.sqrt(x) if x >= 0.0 else math.nan

    @staticmethod
    def div(a: float, b: float) -> float:
        return a / b if b != 0.0 else math.nan

    @staticmethod
    def arccos(x: float) -> float:
        return float(np.arccos(x))

    @staticmethod
    def cos(x: float) -> float:
        return float(np.cos(x))

    @staticmethod
    def sin(x: float) -> float:
        return float(np.sin(x))

    @staticmethod
    def clip(x: float, lo: float, hi: float) -> float:
        return x if lo <= x <= hi else (lo if x < lo else hi if x > hi else math.nan)

    isfinite = staticmethod(math.isfinite)

    @staticmethod
    def any(c) -> bool:
        return bool(c)

    @staticmethod
    def vector(*xyz) -> np.ndarray:
        return np.array(xyz)

    @staticmethod
    def columns(a: np.ndarray) -> tuple:
        return tuple(a.tolist())

    @staticmethod
    def mark(code, ok, reason: int):
        return reason if code == _OK and not ok else code

    @staticmethod
    def stage_ik(x: float, y: float, sg, errors, comp, current) -> tuple:
        """(θ1, θ2, reachable, Δ) of one stage end: stage_ik's own one-point path."""
        if comp is None:
            near = None if current is None else tuple(current.tolist())
            th1, th2, ok, _, delta = _ik_floats(x, y, errors, sg, "auto", near)
            return th1, th2, ok, delta
        sol = deflected_stage_ik(np.array([x, y]), sg, errors, comp, strict=False, current=current)
        return (*sol.joints.tolist(), bool(sol.reachable), float(sol.delta_rad))

    @staticmethod
    def margin(sol: tuple, sg, errors) -> float:
        return _margin_floats(sol[0], sol[1], errors, sg)

    @staticmethod
    def line_plane(p1: tuple, p2: tuple, z_mm: float) -> tuple:
        """line_plane_intersection's own one-line path."""
        return _line_plane_floats(p1, p2, z_mm)

    @staticmethod
    def limit_code(q: np.ndarray, geometry: RobotGeometry) -> int:
        """joint_limit_codes' own one-pose path."""
        bounds = _limit_bounds(geometry)
        return _limit_code_one(q.tolist(), bounds[3], bounds[4])

    @staticmethod
    def probe_joints(t: np.ndarray, probe, errors) -> tuple:
        """(rotation, translation, code) of one target: probe_joints' own one-target path."""
        if errors is None:
            x, y, z = t.tolist()
            return _probe_joints_one(x, y, z, probe)
        j = probe_joints(t, probe, errors, strict=False)
        return float(j.rotation_rad), float(j.translation_mm), int(j.code)

    @staticmethod
    def stage_fk(joints: np.ndarray, sg, errors, comp) -> tuple:
        if comp is None:
            th1, th2 = joints.tolist()
            return _fk_floats(th1, th2, _errors_of(errors), sg)
        return tuple(deflected_stage_fk(joints, sg, errors, comp).tolist())


class _Arrays:
    """The column arithmetic of a batch: numpy arrays (n,)."""

    batch = True
    where = staticmethod(np.where)
    sqrt = staticmethod(np.sqrt)
    div = staticmethod(np.divide)
    arccos = staticmethod(np.arccos)
    cos = staticmethod(np.cos)
    sin = staticmethod(np.sin)
    clip = staticmethod(np.clip)
    isfinite = staticmethod(np.isfinite)
    any = staticmethod(np.any)

    @staticmethod
    def vector(*xyz) -> np.ndarray:
        return np.stack(np.broadcast_arrays(*xyz), axis=-1)

    @staticmethod
    def columns(a: np.ndarray) -> tuple:
        return tuple(a[..., j] for j in range(a.shape[-1]))

    @staticmethod
    def mark(code, ok, reason: int):
        return np.where((code == _OK) & ~np.asarray(ok, dtype=bool), reason, code)

    @staticmethod
    def stage_ik(x, y, sg, errors, comp, current) -> tuple:
        """(θ1, θ2, reachable, Δ) columns of the stage ends (x, y)."""
        aim = np.stack(np.broadcast_arrays(x, y), axis=-1)
        if comp is None:
            sol = stage_ik(aim, sg, errors, strict=False, current=current)
        else:
            sol = deflected_stage_ik(aim, sg, errors, comp, strict=False, current=current)
        return sol.joints[:, 0], sol.joints[:, 1], sol.reachable, sol.delta_rad

    @staticmethod
    def margin(sol: tuple, sg, errors):
        return singularity_margin_rad(np.stack(sol[:2], axis=-1), sg, errors)

    @staticmethod
    def line_plane(p1: tuple, p2: tuple, z_mm: float) -> tuple:
        ins = line_plane_intersection(np.stack(np.broadcast_arrays(*p1), -1), np.stack(np.broadcast_arrays(*p2), -1),
                                      z_mm)
        return ins[..., 0], ins[..., 1], ins[..., 2]

    @staticmethod
    def limit_code(q: np.ndarray, geometry: RobotGeometry) -> np.ndarray:
        return joint_limit_codes(q, geometry)

    @staticmethod
    def probe_joints(t: np.ndarray, probe, errors) -> tuple:
        j = probe_joints(t, probe, errors, strict=False)
        return j.rotation_rad, j.translation_mm, j.code

    @staticmethod
    def stage_fk(joints: np.ndarray, sg, errors, comp) -> tuple:
        xy = stage_fk(joints, sg, errors) if comp is None else deflected_stage_fk(joints, sg, errors, comp)
        return xy[..., 0], xy[..., 1]


def _norm(ops, x, y, z):
    return ops.sqrt(x * x + y * y + z * z)


def _off_line(ops, p, through, u):
    """Distance of point p from the line through ``through`` along the unit ``u`` (columns)."""
    rx, ry, rz = p[0] - through[0], p[1] - through[1], p[2] - through[2]
    along = rx * u[0] + ry * u[1] + rz * u[2]
    return _norm(ops, rx - along * u[0], ry - along * u[1], rz - along * u[2])
