"""The BRP "workphase" protocol of a prostate robot, as an explicit state machine.

Navigation (3D Slicer's ProstateBRP module) → robot, and the robot's replies:

=====================================  ==================================================
received                               sent
=====================================  ==================================================
STRING ``CMD_<id>`` = phase            STRING ``ACK_<id>`` = phase; STATUS
                                       ``CURRENT_STATUS`` (code 1, phase in error name);
                                       STATUS <phase>: 1 OK, 13 NOT_READY, 18 hardware
                                       failure, 5 ACCESS_DENIED / 14 MANUAL_MODE when the
                                       transition is not allowed (the phase stays)
TRANSFORM ``CLB_<id>`` (CALIBRATION)   TRANSFORM ``ACK_<id>`` (echo); STATUS
                                       ``CALIBRATION`` 1, or 10 if not a rigid transform
TRANSFORM ``TGT_<id>`` (TARGETING)     TRANSFORM ``ACK_<id>`` (echo); STATUS ``TARGET`` 1
                                       and TRANSFORM ``REACHABLE_TARGET``, or 10 (out of
                                       range, with the limit), 13 (no calibration),
                                       14 (MANUAL)
STRING ``CURRENT_POSITION``            TRANSFORM ``CURRENT_POSITION`` (needle tip, image
                                       frame); STRING ``IS_IN_TARGETING_POS``, STRING
                                       ``HAS_REACHED_TARGET`` ("1"/"0")
STRING ``CURRENT_STATUS``              STATUS <phase> (1, or 18 after a fault)
STRING ``RETRACT_NEEDLE``              STATUS ``ACK_RETRACT_NEEDLE`` 1, then STATUS
                                       ``RETRACT_NEEDLE`` 1 when retracted
=====================================  ==================================================

MOVE_TO_TARGET moves the twin in three synchronised moves: retract the needle,
align probe and positioner with the needle out, insert; STATUS ``MOVE_TO_TARGET``
1 and TRANSFORM ``CURRENT_POSITION`` follow when the tip is there. The
calibration transform is image_from_base (robot base pose in image coordinates,
mm); targets arrive in image coordinates and are planned in the base frame with
a needle parallel to the base z axis. Pose matrices sent have their z column
along the needle, pointing into the patient.
"""

from __future__ import annotations

import logging
import math
import threading
from enum import Enum

import numpy as np

from ..errors import EmergencyStopError, InterlockError, TrusbotError, UnreachableError
from ..kinematics.robot import robot_fk
from ..params import Calibration, RobotGeometry
from ..planning import Plan, plan
from ..safety import insert_holding, insertion_steps
from ..twin.robot import HardwareFault, VirtualRobot
from .messages import Status, status_message, string_message, transform_message

__all__ = ["Phase", "TRANSITIONS", "BRPController"]

log = logging.getLogger("trusbot.igtl")


class Phase(str, Enum):
    UNDEFINED = "UNDEFINED"
    START_UP = "START_UP"
    PLANNING = "PLANNING"
    CALIBRATION = "CALIBRATION"
    TARGETING = "TARGETING"
    MOVE_TO_TARGET = "MOVE_TO_TARGET"
    MANUAL = "MANUAL"
    STOP = "STOP"
    EMERGENCY = "EMERGENCY"


P = Phase
_ALWAYS = {P.STOP, P.EMERGENCY, P.MANUAL}
#: Allowed workphase transitions: from → to. STOP and EMERGENCY are allowed from
#: everywhere; after an EMERGENCY only START_UP (reset and home) leads on; MANUAL
#: cannot go straight to MOVE_TO_TARGET.
TRANSITIONS: dict[Phase, set[Phase]] = {
    P.UNDEFINED: {P.START_UP} | _ALWAYS,
    P.START_UP: {P.START_UP, P.PLANNING, P.CALIBRATION} | _ALWAYS,
    P.PLANNING: {P.START_UP, P.PLANNING, P.CALIBRATION, P.TARGETING} | _ALWAYS,
    P.CALIBRATION: {P.START_UP, P.PLANNING, P.CALIBRATION, P.TARGETING} | _ALWAYS,
    P.TARGETING: {P.PLANNING, P.CALIBRATION, P.TARGETING, P.MOVE_TO_TARGET} | _ALWAYS,
    P.MOVE_TO_TARGET: {P.TARGETING, P.MOVE_TO_TARGET} | _ALWAYS,
    P.MANUAL: {P.START_UP, P.PLANNING, P.CALIBRATION, P.TARGETING} | _ALWAYS,
    P.STOP: {P.START_UP, P.PLANNING, P.CALIBRATION, P.TARGETING} | _ALWAYS,
    P.EMERGENCY: {P.START_UP, P.EMERGENCY},
}


def _is_rigid(T: np.ndarray) -> bool:
    T = np.asarray(T, float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return (np.allclose(R.T @ R, np.eye(3), atol=1e-3) and abs(np.linalg.det(R) - 1) < 1e-3
            and np.allclose(T[3], [0, 0, 0, 1], atol=1e-6))


def _needle_frame(tip: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """A pose whose z column is the needle axis (into the patient) and origin the tip."""
    z = axis / np.linalg.norm(axis)
    x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, tip
    return T


class BRPController:
    """Workphase logic over a robot driver; thread-safe, socket-free.

    Parameters
    ----------
    robot : VirtualRobot
        The driver (the twin here).
    geometry : RobotGeometry
    calibration : Calibration
        The model the controller plans with.
    speed : float
        Simulated seconds per real second.
    """

    def __init__(self, robot: VirtualRobot, geometry: RobotGeometry = RobotGeometry(),
                 calibration: Calibration | None = None, speed: float = 10.0) -> None:
        if not (math.isfinite(speed) and speed > 0):
            raise TrusbotError(f"speed {speed} must be a positive number")
        self.robot = robot
        self.geometry = geometry
        self.calibration = calibration or Calibration()
        self.speed = speed
        self.phase = Phase.UNDEFINED
        self.image_from_base: np.ndarray | None = None
        self.plan: Plan | None = None
        self.lock = threading.RLock()
        self._steps: list[tuple[str, np.ndarray]] = []
        self._motion: str | None = None  # "move" or "retract" while a sequence runs
        self._since_position = 0.0
        self._fault_reported = False

    # ------------------------------------------------------------------ helpers
    def _frame(self) -> np.ndarray:
        return np.eye(4) if self.image_from_base is None else self.image_from_base

    def current_pose_image(self) -> np.ndarray:
        pose = robot_fk(self.robot.read_joints(), self.geometry, self.calibration)
        return self._frame() @ _needle_frame(pose.needle_tip_mm, pose.needle_axis)

    def _position_messages(self) -> list:
        q = self.robot.read_joints()
        aligned = reached = False
        if self.plan is not None:
            aligned = bool(np.allclose(q[:6], self.plan.joints[:6], atol=1e-4))
            reached = aligned and abs(q[7] - self.plan.joints[7]) < 1e-3
        return [transform_message("CURRENT_POSITION", self.current_pose_image()),
                string_message("IS_IN_TARGETING_POS", "1" if aligned else "0"),
                string_message("HAS_REACHED_TARGET", "1" if reached else "0")]

    def _cancel_motion(self) -> None:
        self._steps = []
        self._motion = None

    # ------------------------------------------------------------------ messages in
    def handle(self, message) -> list:
        """Replies to one message from the navigation."""
        with self.lock:
            kind, name = message.message_type, message.device_name
            if kind == "STRING" and name.startswith("CMD_"):
                return self._command(name[4:], message.string.strip())
            if kind == "STRING" and name == "CURRENT_POSITION":
                return self._position_messages()
            if kind == "STRING" and name == "CURRENT_STATUS":
                return [self._phase_status()]
            if kind == "STRING" and name == "RETRACT_NEEDLE":
                return self._retract()
            if kind == "TRANSFORM" and name.startswith("CLB_"):
                return self._calibrate(name[4:], message.matrix)
            if kind == "TRANSFORM" and name.startswith("TGT_"):
                return self._target(name[4:], message.matrix)
            log.info("ignored %s '%s' in %s", kind, name, self.phase.value)
            return []

    def _phase_status(self) -> object:
        if self.robot.fault is not None:
            return status_message(self.phase.value, Status.HARDWARE_FAILURE, self.phase.value,
                                  f"hardware fault: {self.robot.fault}")
        return status_message(self.phase.value, Status.OK, self.phase.value)

    def _command(self, query_id: str, requested: str) -> list:
        ack = string_message(f"ACK_{query_id}", requested)
        try:
            new = Phase(requested)
        except ValueError:
            return [ack, status_message("CURRENT_STATUS", Status.OK, self.phase.value),
                    status_message(f"CMD_{query_id}", Status.UNKNOWN_INSTRUCTION, self.phase.value,
                                   f"unknown workphase {requested!r}")]
        if new is Phase.EMERGENCY:  # first, before anything else
            self.robot.emergency_stop()
            self._cancel_motion()
        if new not in TRANSITIONS[self.phase] or new is Phase.UNDEFINED:
            code = Status.MANUAL_MODE if self.phase is Phase.MANUAL else Status.ACCESS_DENIED
            log.warning("refused %s -> %s", self.phase.value, new.value)
            return [ack, status_message("CURRENT_STATUS", Status.OK, self.phase.value),
                    status_message(new.value, code, self.phase.value,
                                   f"{new.value} is not allowed from {self.phase.value}")]
        self._leave(self.phase)
        self.phase = new
        out = [ack, status_message("CURRENT_STATUS", Status.OK, new.value)]
        status = self._enter(new)
        if status is not None:
            out.append(status)
        return out

    def _leave(self, phase: Phase) -> None:
        if phase is Phase.MOVE_TO_TARGET and self._motion == "move":
            self.robot.stop()
            self._cancel_motion()

    def _enter(self, phase: Phase):
        name = phase.value
        if phase is Phase.START_UP:
            try:
                if self.robot.estop_latched:
                    self.robot.reset()
                self.robot.home()
                self._fault_reported = False
            except (HardwareFault, InterlockError) as exc:
                return status_message(name, Status.HARDWARE_FAILURE, name, str(exc))
            return status_message(name, Status.OK, name)
        if phase in (Phase.STOP, Phase.MANUAL):
            self.robot.stop()
            self._cancel_motion()
            return status_message(name, Status.OK, name)
        if phase is Phase.EMERGENCY:
            return status_message(name, Status.OK, name, "all motion stopped; START_UP to resume")
        if phase is Phase.TARGETING:
            if self.image_from_base is None:
                return status_message(name, Status.NOT_READY, name, "no calibration received")
            return status_message(name, Status.OK, name)
        if phase is Phase.MOVE_TO_TARGET:
            return self._start_move()
        return status_message(name, Status.OK, name)

    def _calibrate(self, query_id: str, matrix: np.ndarray) -> list:
        echo = transform_message(f"ACK_{query_id}", matrix)
        if self.phase is not Phase.CALIBRATION:
            return [echo, status_message("CALIBRATION", Status.NOT_READY, self.phase.value,
                                         "send CMD CALIBRATION first")]
        if not _is_rigid(matrix):
            return [echo, status_message("CALIBRATION", Status.CONFIG_ERROR, "CALIBRATION",
                                         "registration is not a rigid transform")]
        self.image_from_base = np.asarray(matrix, float)
        self.plan = None
        return [echo, status_message("CALIBRATION", Status.OK, "CALIBRATION")]

    def _target(self, query_id: str, matrix: np.ndarray) -> list:
        echo = transform_message(f"ACK_{query_id}", matrix)
        if self.phase is Phase.MANUAL:
            return [echo, status_message("TARGET", Status.MANUAL_MODE, "MANUAL", "robot is in MANUAL")]
        if self.phase not in (Phase.TARGETING, Phase.MOVE_TO_TARGET):
            return [echo, status_message("TARGET", Status.NOT_READY, self.phase.value,
                                         "send CMD TARGETING first")]
        if self.image_from_base is None:
            return [echo, status_message("TARGET", Status.NOT_READY, self.phase.value, "no calibration")]
        target_image = np.asarray(matrix, float)[:, 3]
        target = (np.linalg.inv(self.image_from_base) @ target_image)[:3]
        try:
            p = plan(target, geometry=self.geometry, calibration=self.calibration,
                     current=self.robot.read_joints())
        except UnreachableError as exc:
            self.plan = None
            return [echo, status_message("TARGET", Status.CONFIG_ERROR, "TARGET", str(exc))]
        self.plan = p
        pose = robot_fk(p.joints, self.geometry, self.calibration)
        reach = self.image_from_base @ _needle_frame(pose.needle_tip_mm, pose.needle_axis)
        return [echo, status_message("TARGET", Status.OK, "TARGET"),
                transform_message("REACHABLE_TARGET", reach)]

    def _start_move(self):
        name = Phase.MOVE_TO_TARGET.value
        if self.plan is None:
            return status_message(name, Status.NOT_READY, name, "no reachable target")
        if self.robot.fault is not None:
            return status_message(name, Status.HARDWARE_FAILURE, name, f"hardware fault: {self.robot.fault}")
        self._steps = insertion_steps(self.robot.read_joints(), self.plan.joints)
        self._motion = "move"
        return None  # the OK status follows when the target is reached

    def _retract(self) -> list:
        q = self.robot.read_joints()
        q[7] = 0.0
        self.robot.stop()
        self._steps = [("retract", q)]
        self._motion = "retract"
        return [status_message("ACK_RETRACT_NEEDLE", Status.OK, self.phase.value)]

    # ------------------------------------------------------------------ time
    def tick(self, dt_s: float) -> list:
        """Advance the twin by ``dt_s`` real seconds; return messages to broadcast."""
        with self.lock:
            out = []
            self.robot.advance(dt_s * self.speed)
            if self.robot.fault is not None:
                if not self._fault_reported:
                    self._fault_reported = True
                    self._cancel_motion()
                    self.robot.stop()
                    out.append(status_message(self.phase.value, Status.HARDWARE_FAILURE, self.phase.value,
                                              f"hardware fault: {self.robot.fault}; motion stopped"))
                return out
            if self._motion is None or self.robot.is_moving():
                if self._motion is not None:
                    self._since_position += dt_s
                    if self._since_position >= 0.25:
                        self._since_position = 0.0
                        out.append(transform_message("CURRENT_POSITION", self.current_pose_image()))
                return out
            if self._steps:
                label, q = self._steps.pop(0)
                if label == "insert":
                    q = insert_holding(self.robot.read_joints(), q)
                try:
                    self.robot.move_joints(q, wait=False)
                except (InterlockError, EmergencyStopError, TrusbotError) as exc:
                    name = "RETRACT_NEEDLE" if self._motion == "retract" else Phase.MOVE_TO_TARGET.value
                    self._cancel_motion()
                    out.append(status_message(name, Status.NOT_READY, self.phase.value, str(exc)))
                return out
            done = self._motion
            self._motion = None
            if done == "retract":
                out.append(status_message("RETRACT_NEEDLE", Status.OK, self.phase.value))
            else:
                out.append(status_message(Phase.MOVE_TO_TARGET.value, Status.OK, Phase.MOVE_TO_TARGET.value))
            out.append(transform_message("CURRENT_POSITION", self.current_pose_image()))
            return out

    def link_lost(self) -> None:
        """The navigation link is gone: stop any motion (a move must be watched)."""
        with self.lock:
            if self._motion is not None or self.robot.is_moving():
                log.warning("navigation link lost during a move: motion stopped")
                self.robot.stop()
                self._cancel_motion()
