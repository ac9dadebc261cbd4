"""Needle planning: targets (and entry points or directions) to all eight joints, batch-first.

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

:func:`plan` takes targets of shape ``(..., 3)`` and returns one :class:`Plan` of
that leading shape, with a ``status`` and a ``reason`` per target, like Robotics
Toolbox's ``IKSolution``; one target ``(3,)`` is the batch of shape ``()``. Every
check is written once (:mod:`trusbot.planning._checks`), as arithmetic on coordinate columns that
are Python floats for one target (a numpy call costs more than a float operation on
three numbers) and arrays for a batch: the same operations in the same order, and
numpy's transcendental functions in both, so one target's plan is bit-equal to its
row of a batch (property-tested). The kinematics it calls (stage IK, probe joints,
singularity margin, joint limits) have one-pose paths bit-equal to their arrays.

A refused target gets NaN joints, its ``status`` and a ``reason`` with the numbers. One
target raises that refusal instead, by default (``strict``): every single-target caller
relies on it (the CLI's exit code 3, the BRP server's refusal, the demo, the closed loop);
a batch never raises for a row.

The forward-kinematics check of DESIGN.md §9 is the IKs' own residuals: each stage
end by its forward kinematics at the IK's joints placed by eq. (4), the tip and the
needle line from them, the target in the image planes of the probe joints — the
terms of :func:`~trusbot.kinematics.robot.robot_fk`, composed without its overhead
(tested equal to it to 1e-9 on perturbed joints).
"""

from ._checks import PLAN_CHECK_TOLERANCE_MM, PLAN_CHECKS
from .planner import check_plan, plan, plan_from_image, plan_misses
from .result import PLAN_STATUS, Plan

__all__ = ["Plan", "plan", "plan_from_image", "check_plan", "plan_misses", "PLAN_CHECK_TOLERANCE_MM",
           "PLAN_STATUS", "PLAN_CHECKS"]
