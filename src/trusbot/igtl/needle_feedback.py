"""The needle tip seen by the navigator (BRP ``NPOS_``), taken as a detection that corrects the plan.

3D Slicer's ProstateBRPInterface, while ``HAS_REACHED_TARGET`` is "0", sends the needle tip
it tracks in the images as TRANSFORM ``NPOS_<HHMMSSffffff>``: the tip in RAS (the image
frame of the ``CLB_`` registration), the rotation set to the identity. The robot's side of
it (ProstateBRP's robot acknowledges with ``ACK_<id>`` and a STATUS) is here:

=====================================  ==================================================
received                               sent
=====================================  ==================================================
TRANSFORM ``NPOS_<id>``                TRANSFORM ``ACK_<id>`` (echo); then either STATUS
                                       ``NEEDLE_POSITION`` 1 with TRANSFORM
                                       ``REACHABLE_TARGET`` (the corrected plan's tip),
                                       TRANSFORM ``NEEDLE_TIP`` (the robot's estimate of
                                       the tip, image frame, z along the needle) and STRING
                                       ``NEEDLE_TIP_95_MM`` (its 95 % radius, mm); or STATUS
                                       ``NEEDLE_POSITION`` 10 (a tip not believed: not a
                                       position, a rotation, or farther from the model's tip
                                       than :data:`MAX_DEVIATION_MM`), 13 (no registration,
                                       no target, not homed, needle not in), 14 (MANUAL)
=====================================  ==================================================

The tip is converted to the base frame with the session's registration and taken by a
small Kalman filter (:class:`~trusbot.closed_loop.TipFilter`) of the tip's deviation from
where the robot's model puts it: its prior is the plan's tip-error budget, the reported
tip's uncertainty :data:`~trusbot.closed_loop.DEFAULT_NPOS_SD_MM` per axis (BRP carries
none), a random walk of 0.08 mm per √mm inserted between reports. The corrected plan aims
the needle so that its straight path from the estimated tip would pass through the target:
the aim moves by the miss the estimate predicts. With no motion under way it replaces the
session's plan, so the next ``MOVE_TO_TARGET`` makes the safe sequence again — needle out
first, then probe and positioner to the corrected plan, then in; while a move runs, the
detection is kept and the correction only reported (the status says which).
"""

from __future__ import annotations

import logging

import numpy as np

from ..closed_loop import DEFAULT_NPOS_SD_MM, TipFilter
from ..errors import TrusbotError, UnreachableError
from ..kinematics.robot import robot_fk
from ..planning import Plan, plan
from ..safety import needle_inserted
from .brp import BRPController, Phase, tip_tolerance_mm
from .controller_parts import ControllerFault, format_vector, needle_pose
from .messages import Status, status_message, string_message, transform_message

__all__ = ["NeedleFeedbackController", "MAX_DEVIATION_MM", "NPOS_PROCESS_SD_MM"]

log = logging.getLogger("trusbot.igtl")

#: A reported tip farther than this from where the model puts the tip is not believed, mm.
MAX_DEVIATION_MM = 15.0
#: Random walk of the tip's deviation per √mm inserted between reports, mm.
NPOS_PROCESS_SD_MM = 0.08


class NeedleFeedbackController(BRPController):
    """:class:`~trusbot.igtl.brp.BRPController` that also takes the navigator's ``NPOS_`` tips."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._tip: TipFilter | None = None  # of the tip's deviation from the model, base frame
        self._tip_insertion = 0.0
        self._tip_plan: Plan | None = None  # the plan the filter belongs to
        self._target_mm: np.ndarray | None = None  # the target the corrections aim at

    def handle(self, message, early=None, epoch: int | None = None) -> list:
        if message.message_type == "TRANSFORM" and message.device_name.startswith("NPOS_"):
            with self.lock:
                if epoch is not None and epoch != self._epoch:
                    return self.preempted(message, "STOP or EMERGENCY")
                try:
                    return self._needle_position(message.device_name[5:], np.asarray(message.matrix, float))
                except ControllerFault as exc:  # a detected fault (a reading not believed): motion stops first
                    ended = self._fail(str(exc)) if self._motion is not None else []
                    stopped = "motion stopped" if ended else self._stop_first()
                    log.warning("NPOS_%s not used: %s; %s", message.device_name[5:], exc, stopped)
                    return [transform_message(f"ACK_{message.device_name[5:]}", message.matrix), *ended,
                            status_message("NEEDLE_POSITION", Status.HARDWARE_FAILURE, self.phase.value,
                                           f"{exc}; {stopped}")]
                except TrusbotError as exc:
                    log.warning("NPOS_%s not used: %s", message.device_name[5:], exc)
                    return [transform_message(f"ACK_{message.device_name[5:]}", message.matrix),
                            status_message("NEEDLE_POSITION", Status.NOT_READY, self.phase.value, str(exc))]
        return super().handle(message, early, epoch)

    def end_session(self, reason: str = "the client disconnected") -> None:
        super().end_session(reason)
        with self.lock:
            self._tip, self._tip_plan, self._target_mm = None, None, None

    def _refuse(self, echo, query_id: str, code: Status, why: str) -> list:
        log.warning("NPOS_%s refused in %s: %s", query_id, self.phase.value, why)
        return [echo, status_message("NEEDLE_POSITION", code, self.phase.value, why)]

    def _needle_position(self, query_id: str, matrix: np.ndarray) -> list:
        echo = transform_message(f"ACK_{query_id}", matrix)
        if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
            return self._refuse(echo, query_id, Status.CONFIG_ERROR, "the tip is not a finite 4x4 transform")
        if not (np.allclose(matrix[:3, :3], np.eye(3), atol=1e-6) and np.allclose(matrix[3], [0, 0, 0, 1])):
            return self._refuse(echo, query_id, Status.CONFIG_ERROR,
                                "NPOS_ carries a tip position only: its rotation must be the identity")
        if self.phase is Phase.MANUAL:
            return self._refuse(echo, query_id, Status.MANUAL_MODE, "robot is in MANUAL")
        if self.image_from_base is None:
            return self._refuse(echo, query_id, Status.NOT_READY, "no calibration (CLB_) in this session")
        if self.plan is None:
            return self._refuse(echo, query_id, Status.NOT_READY, "no target (TGT_) in this session")
        if not self.robot.homed:
            return self._refuse(echo, query_id, Status.NOT_READY, "robot is not homed")
        q = self._read()
        if not needle_inserted(q):
            return self._refuse(echo, query_id, Status.NOT_READY, "the needle is not inserted: no tip to correct")
        tip_base = (np.linalg.inv(self.image_from_base) @ matrix[:, 3])[:3]
        pose = robot_fk(q, self.geometry, self.calibration)
        model_tip, axis = pose.needle_tip_mm, pose.needle_axis / np.linalg.norm(pose.needle_axis)
        off = float(np.linalg.norm(tip_base - model_tip))
        if off > MAX_DEVIATION_MM:
            return self._refuse(echo, query_id, Status.CONFIG_ERROR,
                                f"the reported tip is {off:.1f} mm from where the robot's model puts it "
                                f"(more than {MAX_DEVIATION_MM:g} mm): not believed")
        if self._tip is None or self._tip_plan is not self.plan:  # a new target (TGT_): a new filter
            self._target_mm = self.plan.target_mm.copy()
            self._tip = TipFilter(np.zeros(3), self._prior(q))
            self._tip_insertion = float(q[7])
            self._tip_plan = self.plan
        assert self._target_mm is not None
        inserted = max(float(q[7]) - self._tip_insertion, 0.0)
        self._tip.predict(np.zeros(3), NPOS_PROCESS_SD_MM ** 2 * inserted, axis)
        self._tip_insertion = float(q[7])
        self._tip.update(np.eye(3), tip_base - model_tip, np.eye(3) * DEFAULT_NPOS_SD_MM ** 2)
        estimate = model_tip + self._tip.x
        # the straight path on from the estimated tip: where it passes the target, and the aim that cancels it
        rel = self._target_mm - estimate
        miss = rel - (rel @ axis) * axis
        aim = self._target_mm + miss
        try:
            corrected = plan(aim, geometry=self.geometry, calibration=self.calibration, current=q)
        except UnreachableError as exc:
            return self._refuse(echo, query_id, Status.CONFIG_ERROR, f"the corrected plan is unreachable: {exc}")
        applied = self._motion is None
        if applied:  # the plan and its arrival tolerance of the tip go together (as TGT_ sets them)
            self.plan = corrected
            self.tip_tolerance_mm = tip_tolerance_mm(corrected.joints, self.resolution, self.geometry,
                                                     self.calibration)
            self._tip_plan = corrected
        radius = self._tip.radius_95_mm
        log.info("NPOS_%s image %s mm = base %s mm (model tip %s, %.2f mm off): estimate %s, 95 %% %.2f mm; "
                 "aim moved by %.2f mm%s", query_id, format_vector(matrix[:3, 3]), format_vector(tip_base),
                 format_vector(model_tip), off, format_vector(estimate), radius, float(np.linalg.norm(miss)),
                 "" if applied else " (not applied: moving)")
        words = (f"tip {float(np.linalg.norm(self._tip.x)):.2f} mm off the model, 95 % radius {radius:.2f} mm; "
                 f"aim moved by {float(np.linalg.norm(miss)):.2f} mm: "
                 + ("the plan is corrected (MOVE_TO_TARGET retracts the needle first, then re-inserts)"
                    if applied else "a move is under way: the correction is not applied"))
        pose_c = robot_fk(corrected.joints, self.geometry, self.calibration)
        frame = self.image_from_base
        return [echo, status_message("NEEDLE_POSITION", Status.OK, "NEEDLE_POSITION", words),
                transform_message("REACHABLE_TARGET", frame @ needle_pose(pose_c.needle_tip_mm, pose_c.needle_axis)),
                transform_message("NEEDLE_TIP", frame @ needle_pose(estimate, axis)),
                string_message("NEEDLE_TIP_95_MM", f"{radius:.3f}")]

    def _prior(self, q: np.ndarray) -> np.ndarray:
        """The plan's tip-error budget at the present joints: the filter's prior, mm²."""
        from ..uncertainty import sources_from_calibration, tip_error_budget
        sources = sources_from_calibration(self.calibration, joint_resolution=self.resolution)
        return np.asarray(tip_error_budget(q, sources, geometry=self.geometry,
                                           calibration=self.calibration).covariance_mm2, float)
