"""Forward kinematics of all eight joints and the joint-limit rules.

Joint vectors are ``(..., 8)`` in :data:`trusbot.params.JOINT_NAMES` order:
probe rotation, probe translation, θt1, θt2, θb1, θb2, needle rotation,
needle insertion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..errors import ConfigError, JointLimitError, ShapeError
from ..params import JOINT_NAMES, Calibration, RobotGeometry
from .assembly import needle_axis, stage_end_points
from .needle import needle_tip
from .probe import image_axes, probe_frame, probe_tip

__all__ = ["RobotPose", "robot_fk", "joints_from_mapping", "joints_to_mapping",
           "check_joint_limits", "joint_limit_codes", "joint_limits"]


@dataclass(frozen=True)
class RobotPose:
    """Everything the eight joints place, in the base frame (mm; unit vectors).

    Attributes
    ----------
    t1_mm, t2_mm : ndarray, shape (..., 3)
        Top and bottom stage ends.
    needle_axis : ndarray, shape (..., 3)
        Unit direction of the needle, into the patient.
    needle_tip_mm : ndarray, shape (..., 3)
        T2 + axis · needle_insertion_mm, or the calibrated needle driver's tip
        (:func:`~trusbot.kinematics.needle.needle_tip`).
    needle_rotation_rad : ndarray, shape (...)
        Bevel angle (moves no point of the axis).
    probe_tip_mm : ndarray, shape (..., 3)
        The probe tip (the origin of the probe frame).
    sagittal_normal, transverse_normal : ndarray, shape (..., 3)
        Normals of the two image planes (e_a and the probe axis w; z by design).
    """

    t1_mm: np.ndarray
    t2_mm: np.ndarray
    needle_axis: np.ndarray
    needle_tip_mm: np.ndarray
    needle_rotation_rad: np.ndarray
    probe_tip_mm: np.ndarray
    sagittal_normal: np.ndarray
    transverse_normal: np.ndarray


def robot_fk(joints: np.ndarray, geometry: RobotGeometry = RobotGeometry(),
             calibration: Calibration | None = None) -> RobotPose:
    """Forward kinematics of the whole robot.

    Parameters
    ----------
    joints : array_like, shape (..., 8)
        In ``JOINT_NAMES`` order (rad and mm); not checked against the limits (see
        :func:`check_joint_limits`).
    geometry : RobotGeometry
        Stages, their planes, the needle driver and the probe manipulator (mm, rad).
    calibration : Calibration, optional
        All its parts: stages and assembly (T1, T2), needle driver (the tip), probe
        manipulator (probe tip and image planes).

    Returns
    -------
    RobotPose
        Every field with the joints' leading shape, base frame {B}, mm (directions unit).

    Examples
    --------
    >>> import numpy as np
    >>> q = np.zeros(8); q[2:6] = np.radians([-15, 15, -15, 15]); q[7] = 50.0
    >>> np.round(robot_fk(q).needle_tip_mm, 3)
    array([ -34.896,    0.   , -180.   ])
    """
    q = np.asarray(joints, dtype=float)
    if q.shape[-1:] != (8,):
        raise ShapeError(f"robot joints must have a last axis of 8 ({', '.join(JOINT_NAMES)}), "
                         f"got shape {q.shape}")
    t1, t2 = stage_end_points(q[..., 2:6], geometry, calibration)
    u = needle_axis(t1, t2)
    needle = None if calibration is None else calibration.needle
    if needle is None or needle.is_zero():
        tip = t2 + u * q[..., 7:8]
    else:
        tip = needle_tip(t1, t2, q[..., 7], q[..., 6], needle)
    probe = None if calibration is None else calibration.probe
    if probe is None or probe.is_zero():
        e_a, _ = image_axes(q[..., 0])
        w = np.array(np.broadcast_to(np.array([0.0, 0.0, 1.0]), e_a.shape))
        probe_origin = probe_tip(q[..., 0], q[..., 1], geometry.probe)
    else:
        R, probe_origin = probe_frame(q[..., 0], q[..., 1], geometry.probe, probe)
        e_a, w = R[..., 0], R[..., 2]
    return RobotPose(t1_mm=t1, t2_mm=t2, needle_axis=u, needle_tip_mm=tip,
                     needle_rotation_rad=q[..., 6], probe_tip_mm=probe_origin,
                     sagittal_normal=e_a, transverse_normal=w)


def joints_from_mapping(values: Mapping[str, float]) -> np.ndarray:
    """An (8,) joint vector from a {name: value} mapping with all of ``JOINT_NAMES``.

    Parameters
    ----------
    values : mapping of str to float
        Every name of ``JOINT_NAMES`` (rad and mm as the names say); extra keys are ignored.

    Returns
    -------
    ndarray, shape (8,)
        In ``JOINT_NAMES`` order; the values are not checked (see :func:`check_joint_limits`).

    Raises
    ------
    ConfigError
        Naming the missing joints.
    """
    missing = [n for n in JOINT_NAMES if n not in values]
    if missing:
        raise ConfigError(f"missing joints: {', '.join(missing)}")
    return np.array([float(values[n]) for n in JOINT_NAMES])


def joints_to_mapping(q: np.ndarray) -> dict[str, float]:
    """{name: value} of an (8,) joint vector.

    Parameters
    ----------
    q : array_like, 8 values
        In ``JOINT_NAMES`` order (rad and mm); any shape with 8 elements is flattened.

    Returns
    -------
    dict of str to float
        ``JOINT_NAMES[i]: q[i]``, in that order.
    """
    q = np.asarray(q, float).reshape(8)
    return {n: float(v) for n, v in zip(JOINT_NAMES, q)}


def joint_limits(geometry: RobotGeometry = RobotGeometry()) -> dict[str, tuple[float, float]]:
    """Limits of the serial joints and of each stage's Δ (keys ``delta_top_rad``, ``delta_bottom_rad``).

    Parameters
    ----------
    geometry : RobotGeometry
        Where the limits are configured.

    Returns
    -------
    dict of str to (float, float)
        (low, high) for ``probe_rotation_rad``, ``probe_translation_mm``,
        ``needle_rotation_rad``, ``needle_insertion_mm`` and the stages' Δ = θ2 − θ1,
        ``delta_top_rad`` and ``delta_bottom_rad``, in the unit each name ends with. The
        individual disc angles θ have no limit.
    """
    return {
        "probe_rotation_rad": geometry.probe.rotation_limits_rad,
        "probe_translation_mm": geometry.probe.translation_limits_mm,
        "needle_rotation_rad": geometry.needle.rotation_limits_rad,
        "needle_insertion_mm": geometry.needle.insertion_limits_mm,
        "delta_top_rad": geometry.top.delta_limits_rad,
        "delta_bottom_rad": geometry.bottom.delta_limits_rad,
    }


#: Joints with limits of their own, in :func:`joint_limits` order (then the two stages' Δ).
_LIMITED_JOINTS = (0, 1, 6, 7)


def _limit_bounds(geometry: RobotGeometry) -> tuple:
    """The six limits of :func:`joint_limits` widened by their 1e-12 tolerance: (low (6,), high (6,),
    names, low and high as lists).

    Kept on the (frozen) geometry after the first call.
    """
    cached = geometry.__dict__.get("_limit_bounds")
    if cached is None:
        limits = joint_limits(geometry)
        low = [lo - 1e-12 for lo, _ in limits.values()]
        high = [hi + 1e-12 for _, hi in limits.values()]
        cached = (np.array(low), np.array(high), tuple(limits), low, high)
        object.__setattr__(geometry, "_limit_bounds", cached)
    return cached


def joint_limit_codes(q: np.ndarray, geometry: RobotGeometry = RobotGeometry()) -> np.ndarray:
    """Which limit each joint vector breaks first, batch-first: 0 for none.

    Parameters
    ----------
    q : array_like, shape (..., 8)
        Joints in ``JOINT_NAMES`` order (rad and mm).
    geometry : RobotGeometry
        The limits (:func:`joint_limits`).

    Returns
    -------
    ndarray of int, shape (...)
        0 where every joint is finite and within its limits (1e-12 tolerance); 1 + j for
        the first non-finite joint j (``JOINT_NAMES`` order); 9 + i for the first of the
        six limits of :func:`joint_limits` broken (in its order), finite joints first.
    """
    q = np.asarray(q, float)
    if q.shape[-1:] != (8,):
        raise ShapeError(f"robot joints must have a last axis of 8 ({', '.join(JOINT_NAMES)}), "
                         f"got shape {q.shape}")
    low, high, _, low_list, high_list = _limit_bounds(geometry)
    if q.shape == (8,):  # one pose (the planner's, the safety check's): its float twin, tested equal
        return np.asarray(_limit_code_one(q.tolist(), low_list, high_list))
    values = np.concatenate([q[..., _LIMITED_JOINTS], q[..., 3:4] - q[..., 2:3], q[..., 5:6] - q[..., 4:5]],
                            axis=-1)
    bad = np.concatenate([~np.isfinite(q), ~((values >= low) & (values <= high))], axis=-1)
    return np.where(bad.any(axis=-1), bad.argmax(axis=-1) + 1, 0)


def _limit_code_one(q: list[float], low: list[float], high: list[float]) -> int:
    """:func:`joint_limit_codes` of one joint vector in Python floats."""
    for j, v in enumerate(q):
        if not math.isfinite(v):
            return 1 + j
    values = [q[0], q[1], q[6], q[7], q[3] - q[2], q[5] - q[4]]
    for i, v in enumerate(values):
        if not low[i] <= v <= high[i]:
            return 9 + i
    return 0


def check_joint_limits(q: np.ndarray, geometry: RobotGeometry = RobotGeometry()) -> None:
    """Raise :class:`JointLimitError` naming the first joint outside its limits.

    Parameters
    ----------
    q : array_like, shape (8,) or (..., 8)
        Joints in ``JOINT_NAMES`` order (rad and mm); a batch is checked row by row in C
        order (the error then names the flat row).
    geometry : RobotGeometry
        The limits (:func:`joint_limits`), each widened by 1e-12 (rad or mm).

    Returns
    -------
    None
        When every joint is finite and within its limits.

    Raises
    ------
    JointLimitError
        A non-finite joint (limits ±inf, the first in ``JOINT_NAMES`` order), else the first
        limit of :func:`joint_limits` broken (in its order), with the value, limits and unit.
    """
    q = np.asarray(q, float)
    codes = joint_limit_codes(q, geometry)
    if not codes.any():
        return
    flat = int(np.argmax(codes.reshape(-1) != 0))
    row = None if codes.ndim == 0 else flat
    values = q.reshape(-1, 8)[flat]
    code = int(codes.reshape(-1)[flat])
    if code <= 8:
        name = JOINT_NAMES[code - 1]
        raise JointLimitError(name, float(values[code - 1]), -math.inf, math.inf,
                              "rad" if name.endswith("_rad") else "mm", row=row)
    name = _limit_bounds(geometry)[2][code - 9]
    lo, hi = joint_limits(geometry)[name]
    index = code - 9
    v = float(values[_LIMITED_JOINTS[index]]) if index < 4 else \
        float(values[3] - values[2]) if index == 4 else float(values[5] - values[4])
    raise JointLimitError(name, v, lo, hi, "rad" if name.endswith("_rad") else "mm", row=row)
