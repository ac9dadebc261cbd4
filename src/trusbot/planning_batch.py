"""Needle planning for many targets at once: :func:`plan_many`, the batch form of
:func:`~trusbot.planning.plan`.

The geometry of every target (needle line, T1 and T2, the two stage IKs, the probe
joints, every limit) is evaluated as arrays. A target that any check refuses is then
planned again by :func:`~trusbot.planning.plan` alone, so its refusal carries exactly the
message of the single-target planner (the limit and by how much it is broken, DESIGN.md
§9); the feasible rows equal what :func:`~trusbot.planning.plan` returns for them. The
probe joints (of a calibrated probe too) are :func:`~trusbot.kinematics.probe.probe_joints`,
the one probe solver both planners call. A calibrated needle driver fails the batch's
design-model check, so such rows are planned (compensated) by :func:`~trusbot.planning.plan` alone. Like every
planner, the batch checks its joints by forward kinematics of the same model (the checks of
:func:`~trusbot.planning.check_plan`, as arrays) before it returns them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import TrusbotError
from .kinematics.assembly import line_plane_intersection
from .kinematics.probe import probe_joints, sagittal_off_plane, transverse_off_plane
from .kinematics.robot import robot_fk
from .kinematics.compliance import compliance_of, deflected_stage_ik
from .kinematics.stage_fk import singularity_margin_rad
from .params import Calibration, RobotGeometry
from .planning import PLAN_CHECK_TOLERANCE_MM, plan

__all__ = ["PlanBatch", "plan_many"]


@dataclass(frozen=True)
class PlanBatch:
    """Plans of N targets. Lengths in mm, angles in rad, points in the base frame.

    Attributes
    ----------
    joints : ndarray, shape (N, 8)
        In :data:`~trusbot.params.JOINT_NAMES` order; NaN in refused rows.
    feasible : ndarray of bool, shape (N,)
    refusals : tuple of (str or None), length N
        The single-target planner's message for each refused row, None where feasible.
    target_mm, t1_mm, t2_mm, insertion_point_mm, direction : ndarray, shape (N, 3)
    tilt_rad, depth_mm : ndarray, shape (N,)
    """

    joints: np.ndarray
    feasible: np.ndarray
    refusals: tuple
    target_mm: np.ndarray
    t1_mm: np.ndarray
    t2_mm: np.ndarray
    insertion_point_mm: np.ndarray
    direction: np.ndarray
    tilt_rad: np.ndarray
    depth_mm: np.ndarray

    def __len__(self) -> int:
        return self.joints.shape[0]


def _rows(value, n: int, name: str) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.ndim == 1:
        a = np.broadcast_to(a, (n, a.shape[0]))
    if a.shape != (n, 3):
        raise TrusbotError(f"{name} must have shape (3,) or ({n}, 3) (x, y, z in mm), got {np.shape(value)}")
    return a


def plan_many(targets, *, entries=None, directions=None, geometry: RobotGeometry = RobotGeometry(),
              calibration: Calibration | None = None, current: np.ndarray | None = None,
              needle_rotation_rad: float = 0.0) -> PlanBatch:
    """Plan the eight joints for each of N targets (the batch form of :func:`~trusbot.planning.plan`).

    Parameters
    ----------
    targets : array_like, shape (N, 3), mm
        Targets in the base frame.
    entries : array_like, shape (N, 3) or (3,), mm, optional
        Points the needle must pass through. Not with ``directions``.
    directions : array_like, shape (N, 3) or (3,), optional
        Needle directions into the patient; default −z.
    geometry, calibration, needle_rotation_rad
        As for :func:`~trusbot.planning.plan`.
    current : array_like, shape (8,) or (N, 8), optional
        Present joints: each stage takes the IK branch nearest to them.

    Returns
    -------
    PlanBatch
        Refused targets are marked, never clipped; nothing raises for one bad row.

    Raises
    ------
    TrusbotError
        Malformed arrays, or both ``entries`` and ``directions``.

    Examples
    --------
    >>> b = plan_many([[5.0, 3.0, -200.0], [0.0, 0.0, -100.0]])
    >>> b.feasible.tolist(), round(float(b.depth_mm[0]), 6)
    ([True, False], 60.0)
    """
    t = np.asarray(targets, dtype=float)
    if t.ndim != 2 or t.shape[1] != 3:
        raise TrusbotError(f"targets must have shape (N, 3) (x, y, z in mm), got {np.shape(targets)}")
    n = t.shape[0]
    if entries is not None and directions is not None:
        raise TrusbotError("give entry points or directions, not both")
    cal = calibration or Calibration()
    with np.errstate(invalid="ignore", divide="ignore"):
        if entries is not None:
            d = t - _rows(entries, n, "entries")
        elif directions is not None:
            d = _rows(directions, n, "directions").copy()
        else:
            d = np.broadcast_to(np.array([0.0, 0.0, -1.0]), (n, 3)).copy()
        norm = np.sqrt(np.sum(d * d, axis=1))
        ok = np.all(np.isfinite(t), axis=1) & np.all(np.isfinite(d), axis=1) & (d[:, 2] < 0) & (norm >= 1e-9)
        d = d / norm[:, None]
        tilt = np.arccos(np.minimum(1.0, -d[:, 2]))
        ok &= tilt <= geometry.max_tilt_rad + 1e-12
        off = cal.assembly
        z1 = geometry.z_t_mm + off.dz_t
        z2 = geometry.z_b_mm + off.dz_b
        ok &= t[:, 2] < z2
        t1 = t + d * ((z1 - t[:, 2]) / d[:, 2])[:, None]
        t2 = t + d * ((z2 - t[:, 2]) / d[:, 2])[:, None]
        cur = None if current is None else np.broadcast_to(np.asarray(current, float), (n, 8))
        top = deflected_stage_ik(t1[:, :2] - [off.dx_t, off.dy_t], geometry.top, cal.top,
                                 compliance_of(cal, "top"), strict=False,
                                 current=None if cur is None else cur[:, 2:4])
        bottom = deflected_stage_ik(t2[:, :2] - [off.dx_b, off.dy_b], geometry.bottom, cal.bottom,
                                    compliance_of(cal, "bottom"), strict=False,
                                    current=None if cur is None else cur[:, 4:6])
        ok &= top.reachable & bottom.reachable
        for sol, name, errors in ((top, "top", cal.top), (bottom, "bottom", cal.bottom)):
            margin = singularity_margin_rad(sol.joints, geometry.stage(name), errors)
            ok &= margin >= geometry.min_singularity_margin_rad
        insertion = np.sqrt(np.sum((t - t2) ** 2, axis=1))
        lo, hi = geometry.needle.insertion_limits_mm
        ok &= (insertion >= lo) & (insertion <= hi)
        probe = probe_joints(t, geometry.probe, cal.probe, strict=False)
        ok &= probe.reachable
        q = np.column_stack([probe.rotation_rad, probe.translation_mm, top.joints, bottom.joints,
                             np.full(n, float(needle_rotation_rad)), insertion])
        limits = [(6, geometry.needle.rotation_limits_rad), (7, geometry.needle.insertion_limits_mm)]
        for j, (jlo, jhi) in limits:
            ok &= (q[:, j] >= jlo - 1e-12) & (q[:, j] <= jhi + 1e-12)
        for (j1, j2), (dlo, dhi) in (((2, 3), geometry.top.delta_limits_rad),
                                     ((4, 5), geometry.bottom.delta_limits_rad)):
            delta = q[:, j2] - q[:, j1]
            ok &= (delta >= dlo - 1e-12) & (delta <= dhi + 1e-12)
        ok &= np.all(np.isfinite(q), axis=1)
        ins_point = line_plane_intersection(t1, t2, geometry.insertion_plane_z_mm)
        depth = np.sqrt(np.sum((t - ins_point) ** 2, axis=1)) * np.where(t[:, 2] < ins_point[:, 2], 1.0, -1.0)
        ok &= _fk_check(q, t, t1, t2, None if entries is None else _rows(entries, n, "entries"),
                        geometry, cal)
    refusals: list[str | None] = [None] * n
    for i in np.flatnonzero(~ok):
        # the single-target planner names the limit and by how much; a row within rounding
        # of a limit that it accepts after all is taken from it
        kwargs = {"entry": None if entries is None else _rows(entries, n, "entries")[i],
                  "direction": None if directions is None else _rows(directions, n, "directions")[i]}
        try:
            single = plan(t[i], geometry=geometry, calibration=cal, needle_rotation_rad=needle_rotation_rad,
                          current=None if cur is None else cur[i], **kwargs)
        except TrusbotError as exc:
            refusals[i] = str(exc)
            q[i] = np.nan
        else:
            ok[i] = True
            q[i], t1[i], t2[i], d[i] = single.joints, single.t1_mm, single.t2_mm, single.direction
            ins_point[i], tilt[i], depth[i] = single.insertion_point_mm, single.tilt_rad, single.depth_mm
    return PlanBatch(joints=q, feasible=ok, refusals=tuple(refusals), target_mm=t, t1_mm=t1, t2_mm=t2,
                     insertion_point_mm=ins_point, direction=d, tilt_rad=tilt, depth_mm=depth)


def _fk_check(q, t, t1, t2, entries, geometry: RobotGeometry, cal: Calibration) -> np.ndarray:
    """Rows whose joints pass :func:`~trusbot.planning.check_plan`'s forward-kinematics checks."""
    pose = robot_fk(q, geometry, cal)
    u = pose.needle_axis

    def off_line(points):
        rel = points - pose.t2_mm
        rel = rel - np.sum(rel * u, axis=-1, keepdims=True) * u
        return np.sqrt(np.sum(rel * rel, axis=-1))

    off_sagittal = sagittal_off_plane(t, q[:, 0], q[:, 1], geometry.probe, errors=cal.probe)
    off_transverse = transverse_off_plane(t, q[:, 0], q[:, 1], geometry.probe, errors=cal.probe)
    misses = [np.sqrt(np.sum((pose.needle_tip_mm - t) ** 2, axis=-1)), off_line(t1),
              np.sqrt(np.sum((pose.t2_mm - t2) ** 2, axis=-1)), np.abs(off_sagittal), np.abs(off_transverse)]
    if entries is not None:
        misses.append(off_line(entries))
    ok = np.ones(q.shape[0], dtype=bool)
    for miss in misses:
        ok &= miss <= PLAN_CHECK_TOLERANCE_MM  # NaN fails too
    return ok
