"""Needle planning: a target (and an entry point or direction) to all eight joints.

The needle line through the target meets the top and bottom stage planes at T1
and T2; each stage's IK (of the calibrated model, when one is given) puts its end
there; the insertion is the distance from T2 to the target; the probe turns so
that the target lies in the sagittal plane and moves so that it lies in the
transverse plane. A calibrated needle driver (its tip off the guide line T1→T2 by
a tilt and an eccentricity, its stroke offset and scaled) is compensated by moving
the guide line until the calibrated tip is on the target and its path has the
requested direction; a calibrated probe by solving its frame for the two planes.
Every limit is checked, and a refusal names the limit and by how much it is broken
(DESIGN.md §9).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .errors import PlanCheckError, SingularityError, TrusbotError, UnreachableError
from .kinematics.assembly import line_plane_intersection, needle_axis
from .kinematics.needle import insertion_for_target, needle_direction
from .kinematics.probe import (probe_joints_for_target, sagittal_off_plane, sagittal_to_base,
                               transverse_off_plane, transverse_to_base)
from .kinematics.robot import check_joint_limits, joints_to_mapping, robot_fk
from .kinematics.compliance import compliance_of, deflected_stage_ik
from .kinematics.stage_fk import singularity_margin_rad
from .params import Calibration, RobotGeometry

__all__ = ["Plan", "plan", "plan_from_image", "check_plan", "PLAN_CHECK_TOLERANCE_MM"]


#: Largest distance, mm, by which the forward kinematics of a plan's joints (same model)
#: may miss the target, the entry point, or the image planes (the IK is exact to ~1e-9 mm).
PLAN_CHECK_TOLERANCE_MM = 1e-3

#: The design model (no errors), shared: building a Calibration checks its five error sets,
#: a fifth of an uncalibrated plan()'s time.
_DESIGN = Calibration()

#: Fixed-point steps that move the guide line for a calibrated needle driver (each one
#: shrinks the miss by the square of the needle errors; three reach 1e-10 mm).
_COMPENSATION_ITERATIONS = 20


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
        Distance from the insertion point to the target, mm; negative when the target lies
        above the insertion plane.
    notes : tuple of str
        Every change made to the request, explained (e.g. the probe moved from the
        joints an image was taken at).
    """

    joints: np.ndarray
    target_mm: np.ndarray
    t1_mm: np.ndarray
    t2_mm: np.ndarray
    insertion_point_mm: np.ndarray
    direction: np.ndarray
    tilt_rad: float
    depth_mm: float
    notes: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        """JSON-ready form (DESIGN.md §8 ``plan --json``).

        Returns
        -------
        dict
            ``joints`` (name: value, rad and mm), ``target_mm``, ``insertion_point_mm``,
            ``t1_mm``, ``t2_mm``, ``direction`` (lists of 3), ``tilt_deg`` (degrees),
            ``depth_mm``, ``notes``.
        """
        return {
            "joints": joints_to_mapping(self.joints),
            "target_mm": self.target_mm.tolist(),
            "insertion_point_mm": self.insertion_point_mm.tolist(),
            "t1_mm": self.t1_mm.tolist(),
            "t2_mm": self.t2_mm.tolist(),
            "direction": self.direction.tolist(),
            "tilt_deg": math.degrees(self.tilt_rad),
            "depth_mm": self.depth_mm,
            "notes": list(self.notes),
        }


def _norm(v: np.ndarray) -> float:
    """Length of a 3-vector (scalar arithmetic: np.linalg.norm costs more than the plan's IK)."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    return math.sqrt(x * x + y * y + z * z)


def _point(value, name: str) -> np.ndarray:
    p = np.asarray(value, dtype=float).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise TrusbotError(f"{name} must be three finite numbers (x, y, z in mm), got {value!r}")
    return p


def plan(target, *, entry=None, direction=None, geometry: RobotGeometry = RobotGeometry(),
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
        The designed geometry: stages and planes, needle stroke, probe, ``max_tilt_rad``,
        ``insertion_plane_z_mm``, ``min_singularity_margin_rad``.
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
        Eight joints (rad and mm) checked by :func:`check_plan` before they are returned.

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
    cal = calibration or _DESIGN
    t = _point(target, "target")
    if entry is not None and direction is not None:
        raise TrusbotError("give an entry point or a direction, not both")
    if entry is not None:
        e = _point(entry, "entry")
        d = t - e
        if d[2] >= 0 or _norm(d) < 1e-9:
            raise TrusbotError(f"entry {e.tolist()} must lie above the target {t.tolist()} (larger z), "
                               "since the needle advances towards −z")
    elif direction is not None:
        d = _point(direction, "direction")
        if d[2] >= 0:
            raise TrusbotError(f"direction {d.tolist()} must point into the patient (negative z)")
    else:
        d = np.array([0.0, 0.0, -1.0])
    d = d / _norm(d)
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
    cur = None if current is None else np.asarray(current, float).reshape(8)
    needle = None if cal.needle.is_zero() else cal.needle
    aim, guide = t, d
    for _ in range(_COMPENSATION_ITERATIONS):
        t1 = aim + guide * (z1 - aim[2]) / guide[2]
        t2 = aim + guide * (z2 - aim[2]) / guide[2]
        if needle is None:
            insertion = _norm(t - t2)
            break
        # the calibrated tip misses the target by `miss` and its path turns from `d`:
        # move the guide line by both (each step removes all but second-order terms)
        ins, miss = insertion_for_target(t1, t2, t, needle_rotation_rad, needle)
        path = needle_direction(needle_axis(t1, t2), needle)
        insertion = float(ins)
        if _norm(miss) < 1e-10 and _norm(path - d) < 1e-12:
            break
        aim = aim - miss
        guide = guide + (d - path)
        guide = guide / _norm(guide)
    # the joints whose deflected stage ends (the load's compliance, when calibrated) reach T1, T2
    top = deflected_stage_ik(t1[:2] - [off.dx_t, off.dy_t], geometry.top, cal.top, compliance_of(cal, "top"),
                             current=None if cur is None else cur[2:4], stage_name="top stage")
    bottom = deflected_stage_ik(t2[:2] - [off.dx_b, off.dy_b], geometry.bottom, cal.bottom,
                                compliance_of(cal, "bottom"),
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
    lo, hi = geometry.needle.insertion_limits_mm
    if not lo <= insertion <= hi:
        allowed = hi if insertion > hi else lo
        raise UnreachableError(
            f"target needs a needle insertion of {insertion:.3f} mm beyond T2; the stroke is "
            f"[{lo:.1f}, {hi:.1f}] mm: beyond by {abs(insertion - allowed):.3f} mm",
            limit="depth", value=insertion, allowed=allowed)
    rotation, translation = probe_joints_for_target(t, geometry.probe, errors=cal.probe)
    q = np.concatenate([[rotation, translation], top.joints, bottom.joints,
                        [needle_rotation_rad, insertion]])
    check_joint_limits(q, geometry)
    # where the needle itself (the line through the target along d) crosses the skin
    ins_point = line_plane_intersection(t1, t2, geometry.insertion_plane_z_mm) if needle is None else \
        line_plane_intersection(t, t - d, geometry.insertion_plane_z_mm)
    depth = _norm(t - ins_point) * (1.0 if t[2] < ins_point[2] else -1.0)
    result = Plan(joints=q, target_mm=t, t1_mm=t1, t2_mm=t2, insertion_point_mm=ins_point,
                  direction=d, tilt_rad=tilt, depth_mm=depth)
    check_plan(result, geometry, cal, entry=None if entry is None else _point(entry, "entry"))
    return result


def check_plan(result: Plan, geometry: RobotGeometry = RobotGeometry(), calibration: Calibration | None = None,
               *, entry=None, tolerance_mm: float = PLAN_CHECK_TOLERANCE_MM) -> None:
    """Check a plan by forward kinematics of the same model (DESIGN.md §9).

    The joints' needle tip must be on the target, their guide line through T1, T2,
    the needle's own line through the entry point (when given), and the target in
    both TRUS image planes, each within ``tolerance_mm``. Every planner calls this before it returns.

    Parameters
    ----------
    result : Plan
        The plan to check (its joints, target, T2 and the T1 on its line).
    geometry : RobotGeometry
        The geometry it was planned with.
    calibration : Calibration, optional
        The model it was planned with (the design when omitted).
    entry : array_like, shape (3,), mm, optional
        The entry point the needle line must pass through.
    tolerance_mm : float
        The largest miss allowed for each check, mm.

    Raises
    ------
    PlanCheckError
        Naming what is missed and by how much.
    """
    cal = calibration or _DESIGN
    pose = robot_fk(result.joints, geometry, cal)
    u = pose.needle_axis
    # the needle's own line: the guide line u for an uncalibrated driver
    path = u if cal.needle.is_zero() else needle_direction(u, cal.needle)

    def off_line(point, through, direction) -> float:
        rel = np.asarray(point, float) - through
        return _norm(rel - np.dot(rel, direction) * direction)

    q = result.joints
    off_sagittal = sagittal_off_plane(result.target_mm, q[0], q[1], geometry.probe, errors=cal.probe)
    off_transverse = transverse_off_plane(result.target_mm, q[0], q[1], geometry.probe, errors=cal.probe)
    checks = [("the needle tip misses the target", _norm(pose.needle_tip_mm - result.target_mm)),
              ("T1 is off the planned needle line", off_line(result.t1_mm, pose.t2_mm, u)),
              ("T2 is off the planned needle line", _norm(pose.t2_mm - result.t2_mm)),
              ("the target is off the sagittal image plane", abs(float(off_sagittal))),
              ("the target is off the transverse image plane", abs(float(off_transverse)))]
    if entry is not None:
        checks.append(("the needle line misses the entry point", off_line(entry, pose.needle_tip_mm, path)))
    for what, miss in checks:
        if not miss <= tolerance_mm:  # NaN fails too
            raise PlanCheckError(
                f"plan refused by its forward-kinematics check: {what} by {miss:.6g} mm "
                f"(tolerance {tolerance_mm:g} mm) with the same model; the calibration or "
                "geometry is inconsistent", limit="forward-kinematics check", value=miss,
                allowed=tolerance_mm)


def _probe_errors(kwargs: dict):
    calibration = kwargs.get("calibration")
    return None if calibration is None else calibration.probe


def plan_from_image(point_mm, plane: Literal["sagittal", "transverse"], probe_rotation_rad: float,
                    probe_translation_mm: float, **kwargs) -> Plan:
    """Plan from a TRUS image point taken at the given probe joints.

    Parameters
    ----------
    point_mm : (float, float)
        (u, v) in the sagittal image or (a, b) in the transverse image, mm.
    plane : {"sagittal", "transverse"}
        Which image the point was picked in.
    probe_rotation_rad, probe_translation_mm : float
        Probe joints when the image was taken, rad and mm.
    **kwargs
        Passed to :func:`plan` (entry, direction, geometry, calibration, current).

    Returns
    -------
    Plan
        :func:`plan` of the point mapped to the base frame (by the calibrated probe when the
        calibration has one); ``notes`` says where the plan moves the probe from the joints
        the image was taken at.

    Raises
    ------
    TrusbotError
        An image point that is not two finite numbers, or an unknown plane; and as :func:`plan`.
    """
    geometry = kwargs.get("geometry", RobotGeometry())
    pt = np.asarray(point_mm, float).reshape(-1)
    if pt.shape != (2,) or not np.all(np.isfinite(pt)):
        raise TrusbotError(f"image point must be two finite numbers in mm, got {point_mm!r}")
    if plane == "sagittal":
        target = sagittal_to_base(pt, probe_rotation_rad, probe_translation_mm, geometry.probe,
                                  errors=_probe_errors(kwargs))
    elif plane == "transverse":
        target = transverse_to_base(pt, probe_rotation_rad, probe_translation_mm, geometry.probe,
                                    errors=_probe_errors(kwargs))
    else:
        raise TrusbotError(f"plane must be 'sagittal' or 'transverse', not {plane!r}")
    result = plan(target, **kwargs)
    notes = []
    rotation, translation = float(result.joints[0]), float(result.joints[1])
    if abs(translation - probe_translation_mm) > 1e-9:
        notes.append(f"probe_translation_mm: the image was taken at {probe_translation_mm:.3f} mm; the plan "
                     f"moves the probe to {translation:.3f} mm so that the target lies in the transverse "
                     "image plane")
    if abs(rotation - probe_rotation_rad) > 1e-9:
        notes.append(f"probe_rotation_rad: the image was taken at {math.degrees(probe_rotation_rad):.3f}°; "
                     f"the plan turns the probe to {math.degrees(rotation):.3f}° so that the target lies "
                     "in the sagittal image plane")
    return dataclasses.replace(result, notes=result.notes + tuple(notes))
