"""The pictures of one planned insertion: the pose in 3D, and its animation.

Both take the plan's pieces (joints, target, T1, insertion point), so that a
:class:`~trusbot.planning.Plan`, the JSON ``plan --json`` writes, and the demo
draw the same picture.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ..errors import TrusbotError
from ..params import JOINT_NAMES, Calibration, RobotGeometry
from .animation import write_animation
from .draw import robot_figure
from .motion import Motion

__all__ = ["PlannedInsertion", "insertion_figure", "insertion_animation"]


@dataclass(frozen=True)
class PlannedInsertion:
    """What a picture of a plan needs (base frame, mm; joints in ``JOINT_NAMES`` order).

    Attributes
    ----------
    joints : ndarray (8,)
    target_mm, t1_mm, insertion_point_mm : ndarray (3,)
    tilt_deg, depth_mm : float
    """

    joints: np.ndarray
    target_mm: np.ndarray
    t1_mm: np.ndarray
    insertion_point_mm: np.ndarray
    tilt_deg: float = math.nan
    depth_mm: float = math.nan

    @classmethod
    def from_plan(cls, plan) -> PlannedInsertion:
        """From a :class:`~trusbot.planning.Plan`."""
        return cls(np.asarray(plan.joints, float), plan.target_mm, plan.t1_mm,
                   plan.insertion_point_mm, math.degrees(plan.tilt_rad), plan.depth_mm)

    @classmethod
    def from_dict(cls, doc, source: str = "<plan>") -> PlannedInsertion:
        """From what ``plan --json`` writes (:meth:`~trusbot.planning.Plan.to_dict`).

        Raises
        ------
        TrusbotError
            Not an object, a missing key or joint, or a value that is not a finite number.
        """
        if not isinstance(doc, dict):
            raise TrusbotError(f"{source}: expected the JSON object that 'plan --json' writes")
        missing = [k for k in ("joints", "target_mm", "t1_mm", "insertion_point_mm") if k not in doc]
        if missing:
            raise TrusbotError(f"{source}: missing key{'s' if len(missing) > 1 else ''} "
                               f"{', '.join(missing)} (is it the output of 'plan --json'?)")
        joints = doc["joints"]
        if not isinstance(joints, dict):
            raise TrusbotError(f"{source}: 'joints' must map the joint names to values")
        absent = [n for n in JOINT_NAMES if n not in joints]
        if absent:
            raise TrusbotError(f"{source}: 'joints' lacks {', '.join(absent)}")
        q = np.array([_number(joints[n], f"{source}: joints.{n}") for n in JOINT_NAMES])
        points = {k: _point(doc[k], f"{source}: {k}") for k in ("target_mm", "t1_mm", "insertion_point_mm")}
        extra = {k: _number(doc[k], f"{source}: {k}") for k in ("tilt_deg", "depth_mm") if k in doc}
        return cls(q, points["target_mm"], points["t1_mm"], points["insertion_point_mm"], **extra)

    def path_mm(self) -> np.ndarray:
        """The planned needle line from T1 to the target, (2, 3)."""
        return np.stack([self.t1_mm, self.target_mm])

    def caption(self) -> str:
        return (f"target ({', '.join(f'{v:.1f}' for v in self.target_mm)}) mm, "
                f"tilt {self.tilt_deg:.1f}°, depth {self.depth_mm:.1f} mm from the insertion plane")


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise TrusbotError(f"{where} = {value!r} is not a finite number")
    return float(value)


def _point(value, where: str) -> np.ndarray:
    if not isinstance(value, list) or len(value) != 3:
        raise TrusbotError(f"{where} must be three numbers (x, y, z in mm), got {value!r}")
    return np.array([_number(v, where) for v in value])


def insertion_figure(plan: PlannedInsertion, geometry: RobotGeometry = RobotGeometry(),
                     calibration: Calibration | None = None, *, start_joints=None,
                     start_label: str = "home", workspace: bool = True) -> Figure:
    """The planned pose in 3D with target, path, insertion point, circles and cone.

    Parameters
    ----------
    plan : PlannedInsertion
    geometry : RobotGeometry
    calibration : Calibration, optional
        The model the plan was made with (drawn; nominal when omitted).
    start_joints : array_like (8,), optional
        Also draw this pose (dashed, faded), e.g. where the robot starts.
    workspace : bool
        Draw the insertion circles and the reachable cone at the plan's insertion point.
    """
    poses = plan.joints[None] if start_joints is None else np.stack(
        [np.asarray(start_joints, float).reshape(8), plan.joints])
    labels = None if start_joints is None else [start_label, "planned insertion"]
    model = "calibrated" if calibration is not None else "nominal"
    fig, _ = robot_figure(poses, geometry, calibration, pose_labels=labels,
                          target_mm=plan.target_mm, path_mm=plan.path_mm(),
                          insertion_point_mm=plan.insertion_point_mm, workspace=workspace,
                          title=f"Planned insertion ({model} model): {plan.caption()}")
    return fig


def insertion_animation(motion: Motion, plan: PlannedInsertion, path: str | Path,
                        geometry: RobotGeometry = RobotGeometry(), calibration: Calibration | None = None,
                        **kwargs) -> int:
    """Animate ``motion`` (e.g. home → plan on the twin) with the plan's target and path.

    Keyword arguments go to :func:`~trusbot.viz.animation.write_animation`; returns the
    number of frames written.
    """
    kwargs.setdefault("workspace", True)
    return write_animation(motion, path, geometry, calibration, target_mm=plan.target_mm,
                           path_mm=plan.path_mm(), insertion_point_mm=plan.insertion_point_mm,
                           **kwargs)
