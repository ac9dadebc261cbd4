"""Needle planning: a target (and an entry point or direction) to all eight joints.

The needle line through the target meets the top and bottom stage planes at T1
and T2; each stage's IK (of the calibrated model, when one is given) puts its end
there; the insertion is the distance from T2 to the target; the probe turns so
that the target lies in the sagittal plane and moves so that it lies in the
transverse plane. Every limit is checked, and a refusal names the limit and by
how much it is broken (DESIGN.md §9).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .errors import SingularityError, TrusbotError, UnreachableError
from .kinematics.assembly import line_plane_intersection
from .kinematics.probe import probe_joints_for_target, sagittal_to_base, transverse_to_base
from .kinematics.robot import check_joint_limits, joints_to_mapping
from .kinematics.stage import singularity_margin_rad, stage_ik
from .params import Calibration, RobotGeometry

__all__ = ["Plan", "plan", "plan_from_image"]

_DESIGN = RobotGeometry()


@dataclass(frozen=True)
class Plan:
    """A planned insertion. Lengths in mm, angles in rad, points in the base frame.

    Attributes
    ----------
    joints : ndarray, shape (8,)
        In :data:`~trusbot.params.JOINT_NAMES` order.
    target_mm, t1_mm, t2_mm, insertion_point_mm : ndarray, shape (3,)
        Target, stage ends and where the needle crosses the insertion plane.
    direction : ndarray, shape (3,)
        Unit needle axis, into the patient.
    tilt_rad : float
        Angle between the needle and −z.
    depth_mm : float
        Distance from the insertion point to the target.
    """

    joints: np.ndarray
    target_mm: np.ndarray
    t1_mm: np.ndarray
    t2_mm: np.ndarray
    insertion_point_mm: np.ndarray
    direction: np.ndarray
    tilt_rad: float
    depth_mm: float

    def to_dict(self) -> dict:
        """JSON-ready form (DESIGN.md §8 ``plan --json``)."""
        return {
            "joints": joints_to_mapping(self.joints),
            "target_mm": self.target_mm.tolist(),
            "insertion_point_mm": self.insertion_point_mm.tolist(),
            "t1_mm": self.t1_mm.tolist(),
            "t2_mm": self.t2_mm.tolist(),
            "direction": self.direction.tolist(),
            "tilt_deg": math.degrees(self.tilt_rad),
            "depth_mm": self.depth_mm,
        }


def _point(value, name: str) -> np.ndarray:
    p = np.asarray(value, dtype=float).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise TrusbotError(f"{name} must be three finite numbers (x, y, z in mm), got {value!r}")
    return p


def plan(target, *, entry=None, direction=None, geometry: RobotGeometry = _DESIGN,
         calibration: Calibration | None = None, current: np.ndarray | None = None,
         needle_rotation_rad: float = 0.0) -> Plan:
    """Plan the eight joints that put the needle tip on ``target``.

    Parameters
    ----------
    target : array_like, shape (3,), mm
        Target in the base frame.
    entry : array_like, shape (3,), mm, optional
        A point the needle must pass through (above the target).
    direction : array_like, shape (3,), optional
        Needle direction into the patient; default −z. Not with ``entry``.
    geometry : RobotGeometry
    calibration : Calibration, optional
        Identified errors; planning then inverts the modified model, and keeps each
        stage at least ``geometry.min_singularity_margin_rad`` from the singular Δ those
        errors imply.
    current : array_like, shape (8,), optional
        Present joints: each stage takes the IK branch nearest to them.
    needle_rotation_rad : float
        Bevel angle to command.

    Returns
    -------
    Plan

    Raises
    ------
    UnreachableError
        Tilt above ``geometry.max_tilt_rad``, a stage out of reach, the target not
        beyond the bottom stage, the depth beyond the needle stroke, or a probe
        joint out of its limits (:class:`~trusbot.errors.JointLimitError`), or a stage
        too near its singular Δ (:class:`~trusbot.errors.SingularityError`).
    TrusbotError
        Non-finite input or an entry point not above the target.

    Examples
    --------
    >>> p = plan([5.0, 3.0, -200.0])
    >>> round(p.depth_mm, 6), round(p.to_dict()["joints"]["needle_insertion_mm"], 6)
    (60.0, 70.0)
    """
    cal = calibration or Calibration()
    t = _point(target, "target")
    if entry is not None and direction is not None:
        raise TrusbotError("give an entry point or a direction, not both")
    if entry is not None:
        e = _point(entry, "entry")
        d = t - e
        if d[2] >= 0 or np.linalg.norm(d) < 1e-9:
            raise TrusbotError(f"entry {e.tolist()} must lie above the target {t.tolist()} (larger z), "
                               "since the needle advances towards −z")
    elif direction is not None:
        d = _point(direction, "direction")
        if d[2] >= 0:
            raise TrusbotError(f"direction {d.tolist()} must point into the patient (negative z)")
    else:
        d = np.array([0.0, 0.0, -1.0])
    d = d / np.linalg.norm(d)
    tilt = math.acos(min(1.0, -d[2]))
    if tilt > geometry.max_tilt_rad + 1e-12:
        raise UnreachableError(
            f"needle tilt {math.degrees(tilt):.3f}° exceeds the {math.degrees(geometry.max_tilt_rad):.1f}° "
            f"limit by {math.degrees(tilt - geometry.max_tilt_rad):.3f}°",
            limit="tilt", value=math.degrees(tilt), allowed=math.degrees(geometry.max_tilt_rad))

    off = cal.assembly
    z1 = geometry.z_t_mm + off.dz_t
    z2 = geometry.z_b_mm + off.dz_b
    if not t[2] < z2:
        raise UnreachableError(
            f"target z = {t[2]:.3f} mm is not beyond the bottom stage (z = {z2:.3f} mm) "
            f"by {t[2] - z2:.3f} mm: the needle can only reach below it",
            limit="target beyond bottom stage", value=float(t[2]), allowed=z2)
    t1 = t + d * (z1 - t[2]) / d[2]
    t2 = t + d * (z2 - t[2]) / d[2]

    cur = None if current is None else np.asarray(current, float).reshape(8)
    top = stage_ik(t1[:2] - [off.dx_t, off.dy_t], geometry.top, cal.top,
                   current=None if cur is None else cur[2:4], stage_name="top stage")
    bottom = stage_ik(t2[:2] - [off.dx_b, off.dy_b], geometry.bottom, cal.bottom,
                      current=None if cur is None else cur[4:6], stage_name="bottom stage")

    for name, sol, errors in (("top", top, cal.top), ("bottom", bottom, cal.bottom)):
        margin = float(singularity_margin_rad(sol.joints, geometry.stage(name), errors))
        if margin < geometry.min_singularity_margin_rad:
            raise SingularityError(
                f"{name} stage pose Δ = {math.degrees(float(sol.delta_rad)):.2f}° is {math.degrees(margin):.2f}° "
                "from this calibration's singular Δ; at least "
                f"{math.degrees(geometry.min_singularity_margin_rad):.1f}° "
                f"is required: short by {math.degrees(geometry.min_singularity_margin_rad - margin):.2f}°",
                limit="singularity", value=math.degrees(margin),
                allowed=math.degrees(geometry.min_singularity_margin_rad))
    insertion = float(np.linalg.norm(t - t2))
    lo, hi = geometry.needle.insertion_limits_mm
    if not lo <= insertion <= hi:
        allowed = hi if insertion > hi else lo
        raise UnreachableError(
            f"target needs a needle insertion of {insertion:.3f} mm beyond T2; the stroke is "
            f"[{lo:.1f}, {hi:.1f}] mm: beyond by {abs(insertion - allowed):.3f} mm",
            limit="depth", value=insertion, allowed=allowed)
    rotation, translation = probe_joints_for_target(t, geometry.probe)
    q = np.concatenate([[rotation, translation], top.joints, bottom.joints,
                        [needle_rotation_rad, insertion]])
    check_joint_limits(q, geometry)
    ins_point = line_plane_intersection(t1, t2, geometry.insertion_plane_z_mm)
    depth = float(np.linalg.norm(t - ins_point)) * (1.0 if t[2] < ins_point[2] else -1.0)
    return Plan(joints=q, target_mm=t, t1_mm=t1, t2_mm=t2, insertion_point_mm=ins_point,
                direction=d, tilt_rad=tilt, depth_mm=depth)


def plan_from_image(point_mm, plane: Literal["sagittal", "transverse"], probe_rotation_rad: float,
                    probe_translation_mm: float, **kwargs) -> Plan:
    """Plan from a TRUS image point taken at the given probe joints.

    Parameters
    ----------
    point_mm : (float, float)
        (u, v) in the sagittal image or (a, b) in the transverse image, mm.
    plane : {"sagittal", "transverse"}
    probe_rotation_rad, probe_translation_mm : float
        Probe joints when the image was taken.
    **kwargs
        Passed to :func:`plan` (entry, direction, geometry, calibration, current).
    """
    geometry = kwargs.get("geometry", _DESIGN)
    pt = np.asarray(point_mm, float).reshape(-1)
    if pt.shape != (2,) or not np.all(np.isfinite(pt)):
        raise TrusbotError(f"image point must be two finite numbers in mm, got {point_mm!r}")
    if plane == "sagittal":
        target = sagittal_to_base(pt[0], pt[1], probe_rotation_rad, probe_translation_mm, geometry.probe)
    elif plane == "transverse":
        target = transverse_to_base(pt[0], pt[1], probe_rotation_rad, probe_translation_mm, geometry.probe)
    else:
        raise TrusbotError(f"plane must be 'sagittal' or 'transverse', not {plane!r}")
    return plan(target, **kwargs)
