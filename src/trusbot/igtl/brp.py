"""The BRP "workphase" protocol of a prostate robot, as an explicit state machine.

Navigation (3D Slicer's ProstateBRP module) → robot, and the robot's replies:

=====================================  ==================================================
received                               sent
=====================================  ==================================================
STRING ``CMD_<id>`` = phase            STRING ``ACK_<id>`` = phase; STATUS
                                       ``CURRENT_STATUS`` (code 1, phase in error name);
                                       STATUS <phase>: 1 OK, 13 NOT_READY, 18 hardware
                                       failure, 5 ACCESS_DENIED / 14 MANUAL_MODE when the
                                       transition is not allowed (the phase stays), 12
                                       for an unknown phase (non-ASCII text included)
TRANSFORM ``CLB_<id>`` (CALIBRATION)   TRANSFORM ``ACK_<id>`` (echo); STATUS
                                       ``CALIBRATION`` 1, or 10 if not a rigid transform
TRANSFORM ``TGT_<id>`` (TARGETING)     TRANSFORM ``ACK_<id>`` (echo); STATUS ``TARGET`` 1
                                       and TRANSFORM ``REACHABLE_TARGET`` and STRING
                                       ``TIP_ERROR_95_MM`` (the predicted 95 % tip-error
                                       radius, mm, as text; registration error not
                                       included: CLB_ has no fiducials), or 10 (out of
                                       range, with the limit), 13 (no calibration),
                                       14 (MANUAL), 6 BUSY (a move is under way)
STRING ``CURRENT_POSITION``            TRANSFORM ``CURRENT_POSITION`` (needle tip, image
                                       frame); STRING ``IS_IN_TARGETING_POS``, STRING
                                       ``HAS_REACHED_TARGET`` ("1"/"0"). Not homed: STATUS
                                       ``CURRENT_POSITION`` 13 instead (no transform)
STRING ``CURRENT_STATUS``              STATUS <phase> (1, or 18 after a fault)
STRING ``RETRACT_NEEDLE``              STATUS ``ACK_RETRACT_NEEDLE`` 1 (18 with a fault),
                                       then STATUS ``RETRACT_NEEDLE`` 1 when retracted
=====================================  ==================================================

START_UP homes the robot (the driver retracts the needle first, alone, then homes
the other joints); STATUS ``START_UP`` 1 follows when homing has ended (18 if it
failed). MOVE_TO_TARGET moves in three synchronised moves: retract the needle,
align probe and positioner with the needle out, insert; STATUS ``MOVE_TO_TARGET``
1 and TRANSFORM ``CURRENT_POSITION`` follow when the tip is there. The
calibration transform is image_from_base (robot base pose in image coordinates,
mm); targets arrive in image coordinates and are planned in the base frame with
a needle parallel to the base z axis. Pose matrices sent have their z column
along the needle, pointing into the patient.

Rules
-----
- **Sessions.** A navigation session is one connection. When it ends (the client
  disconnects or is replaced), :meth:`BRPController.end_session` stops all motion
  and forgets the session: phase UNDEFINED, no registration, no target. A new
  client starts from START_UP.
- **Emergency stop and the needle.** EMERGENCY stops at once and latches. Two
  ways lead on, both under the operator's command: START_UP resets the latch and
  homes (which retracts the needle first, alone); or RETRACT_NEEDLE, which resets
  the latch and retracts the needle alone (the only motion allowed before homing),
  leaving the phase EMERGENCY so that START_UP must follow. With a drive fault
  present RETRACT_NEEDLE is refused (18): send EMERGENCY, then RETRACT_NEEDLE.
- **Moves are watched.** A started MOVE_TO_TARGET ends with STATUS 1 unless STOP,
  EMERGENCY, MANUAL, RETRACT_NEEDLE, a new phase, a fault, the heartbeat or the end
  of the session interrupts it. A navigator waiting for START_UP, MOVE_TO_TARGET or
  RETRACT_NEEDLE is then told: that STATUS comes with 13 ("interrupted by ..."),
  before the replies to the interrupting command (18 for a fault).
- **Time.** The controller never makes time pass; it starts moves and homing
  without waiting and polls the driver in :meth:`BRPController.tick`.
- **Log.** Phases, targets, moves and session changes are logged at INFO and every
  refusal at WARNING (logger ``trusbot.igtl``), so a session can be reconstructed.

The controller depends on :class:`trusbot.driver.RobotDriver` only.
"""

from __future__ import annotations

import logging
import threading
from enum import Enum

import numpy as np

from ..driver import RobotDriver
from ..errors import DriverError, HardwareFault, TrusbotError, UnreachableError
from ..kinematics.robot import robot_fk
from ..params import Calibration, RobotGeometry
from ..planning import Plan
from ..safety import insert_holding, insertion_steps
from ..uncertainty import plan_with_budget
from .messages import Status, status_message, string_message, transform_message

__all__ = ["Phase", "TRANSITIONS", "BRPController"]

log = logging.getLogger("trusbot.igtl")

#: Interval of the CURRENT_POSITION broadcasts during motion, s.
POSITION_INTERVAL_S = 0.25


def _fmt(v) -> str:
    return "(" + ", ".join(f"{x:.3f}" for x in np.asarray(v, float).reshape(-1)) + ")"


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
#: everywhere; after an EMERGENCY only START_UP (reset and home) leads on (RETRACT_NEEDLE,
#: not a phase, may reset and retract the needle before it); MANUAL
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
    robot : RobotDriver
        The driver (the twin, or the PLC over ADS).
    geometry : RobotGeometry, optional
        Default (``None``): the driver's, so it depends on ``robot``.
    calibration : Calibration
        The model the controller plans with.
    """

    def __init__(self, robot: RobotDriver, geometry: RobotGeometry | None = None,
                 calibration: Calibration | None = None) -> None:
        self.robot = robot
        self.geometry = robot.geometry if geometry is None else geometry
        self.calibration = calibration or Calibration()
        self.phase = Phase.UNDEFINED
        self.image_from_base: np.ndarray | None = None
        self.plan: Plan | None = None
        self.lock = threading.RLock()
        self._steps: list[tuple[str, np.ndarray]] = []
        self._motion: str | None = None  # "home", "move" or "retract" while one runs
        self._since_position = 0.0
        self._fault_reported = False
        self._notices: list = []  # statuses of interrupted sequences, sent before the next replies

    # ------------------------------------------------------------------ helpers
    def _frame(self) -> np.ndarray:
        return np.eye(4) if self.image_from_base is None else self.image_from_base

    def current_pose_image(self) -> np.ndarray | None:
        """The needle-tip pose in the image frame; None when not homed or not finite."""
        if not self.robot.homed:
            return None
        pose = robot_fk(self.robot.read_joints(), self.geometry, self.calibration)
        T = self._frame() @ _needle_frame(pose.needle_tip_mm, pose.needle_axis)
        return T if np.all(np.isfinite(T)) else None

    def _position_messages(self) -> list:
        T = self.current_pose_image()
        if T is None:
            log.warning("CURRENT_POSITION refused: the robot is not homed")
            return [status_message("CURRENT_POSITION", Status.NOT_READY, self.phase.value,
                                   "robot is not homed: no position (START_UP homes it)")]
        q = self.robot.read_joints()
        aligned = reached = False
        if self.plan is not None:
            aligned = bool(np.allclose(q[:6], self.plan.joints[:6], atol=1e-4))
            reached = aligned and abs(q[7] - self.plan.joints[7]) < 1e-3
        return [transform_message("CURRENT_POSITION", T),
                string_message("IS_IN_TARGETING_POS", "1" if aligned else "0"),
                string_message("HAS_REACHED_TARGET", "1" if reached else "0")]

    def _cancel_motion(self) -> None:
        self._steps = []
        self._motion = None

    def _halt(self, why: str) -> None:
        """Stop the robot and forget any running sequence (its status says it was interrupted)."""
        self.robot.stop()
        self._interrupted(why)

    def _interrupted(self, why: str) -> None:
        """End the running sequence: its awaited status (START_UP, MOVE_TO_TARGET, RETRACT_NEEDLE) is 13."""
        if self._motion is not None:
            label = self._label()
            log.info("%s interrupted: %s", label, why)
            text = f"interrupted by {why}"
            if self._motion == "home":
                text += ": the robot is not homed (START_UP homes it)"
            self._notices.append(status_message(label, Status.NOT_READY, self.phase.value, text))
        self._cancel_motion()

    # ------------------------------------------------------------------ messages in
    def handle(self, message) -> list:
        """Replies to one message from the navigation."""
        with self.lock:
            try:
                out = self._handle(message)
                notices, self._notices = self._notices, []
                return notices + out  # an interrupted sequence's status first, then the replies
            except DriverError as exc:  # the driver did not confirm: say so, never raise
                log.error("driver error while handling %s '%s': %s", message.message_type,
                          message.device_name, exc)
                return [status_message(self.phase.value, Status.HARDWARE_FAILURE, self.phase.value,
                                       f"driver error: {exc}")]

    def _handle(self, message) -> list:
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
            log.warning("refused CMD_%s: unknown workphase %r", query_id, requested)
            return [ack, status_message("CURRENT_STATUS", Status.OK, self.phase.value),
                    status_message(f"CMD_{query_id}", Status.UNKNOWN_INSTRUCTION, self.phase.value,
                                   f"unknown workphase {requested!r}")]
        if new is Phase.EMERGENCY:  # first, before anything else
            self.robot.emergency_stop()
            self._interrupted("EMERGENCY")
        if new not in TRANSITIONS[self.phase] or new is Phase.UNDEFINED:
            code = Status.MANUAL_MODE if self.phase is Phase.MANUAL else Status.ACCESS_DENIED
            log.warning("refused phase %s -> %s: not an allowed transition", self.phase.value, new.value)
            return [ack, status_message("CURRENT_STATUS", Status.OK, self.phase.value),
                    status_message(new.value, code, self.phase.value,
                                   f"{new.value} is not allowed from {self.phase.value}")]
        self._leave(self.phase)
        log.info("phase %s -> %s", self.phase.value, new.value)
        self.phase = new
        out = [ack, status_message("CURRENT_STATUS", Status.OK, new.value)]
        status = self._enter(new)
        if status is not None:
            out.append(status)
        return out

    def _leave(self, phase: Phase) -> None:
        if phase is Phase.MOVE_TO_TARGET and self._motion == "move":
            self._halt("the phase changed")

    def _enter(self, phase: Phase):
        name = phase.value
        if phase is Phase.START_UP:
            return self._start_up()
        if phase in (Phase.STOP, Phase.MANUAL):
            self._halt(name)
            return status_message(name, Status.OK, name)
        if phase is Phase.EMERGENCY:
            log.warning("EMERGENCY: all motion stopped and latched")
            return status_message(name, Status.OK, name,
                                  "all motion stopped; START_UP (or RETRACT_NEEDLE) to go on")
        if phase is Phase.TARGETING:
            if self.image_from_base is None:
                log.warning("TARGETING not ready: no calibration received")
                return status_message(name, Status.NOT_READY, name, "no calibration received")
            return status_message(name, Status.OK, name)
        if phase is Phase.MOVE_TO_TARGET:
            return self._start_move()
        return status_message(name, Status.OK, name)

    def _start_up(self):
        name = Phase.START_UP.value
        self._halt("START_UP")
        try:
            if self.robot.estop_latched:
                log.info("START_UP: emergency stop reset by the operator")
                self.robot.reset()
            self.robot.home(wait=False)
        except TrusbotError as exc:
            log.warning("START_UP refused: %s", exc)
            return status_message(name, Status.HARDWARE_FAILURE, name, str(exc))
        self._fault_reported = False
        self._motion = "home"
        log.info("homing started (needle retracted first)")
        return None  # the status follows when homing has ended

    def _calibrate(self, query_id: str, matrix: np.ndarray) -> list:
        echo = transform_message(f"ACK_{query_id}", matrix)
        if self.phase is not Phase.CALIBRATION:
            log.warning("refused CLB_%s in %s: send CMD CALIBRATION first", query_id, self.phase.value)
            return [echo, status_message("CALIBRATION", Status.NOT_READY, self.phase.value,
                                         "send CMD CALIBRATION first")]
        if not _is_rigid(matrix):
            log.warning("refused CLB_%s: registration is not a rigid transform", query_id)
            return [echo, status_message("CALIBRATION", Status.CONFIG_ERROR, "CALIBRATION",
                                         "registration is not a rigid transform")]
        self.image_from_base = np.asarray(matrix, float)
        self.plan = None
        log.info("registration CLB_%s: image_from_base translation %s mm", query_id,
                 _fmt(self.image_from_base[:3, 3]))
        return [echo, status_message("CALIBRATION", Status.OK, "CALIBRATION")]

    def _target(self, query_id: str, matrix: np.ndarray) -> list:
        echo = transform_message(f"ACK_{query_id}", matrix)
        refusal = None
        if self.phase is Phase.MANUAL:
            refusal = (Status.MANUAL_MODE, "MANUAL", "robot is in MANUAL")
        elif self.phase not in (Phase.TARGETING, Phase.MOVE_TO_TARGET):
            refusal = (Status.NOT_READY, self.phase.value, "send CMD TARGETING first")
        elif self.image_from_base is None:
            refusal = (Status.NOT_READY, self.phase.value, "no calibration")
        elif self._motion is not None:
            refusal = (Status.BUSY, self.phase.value,
                       f"a {self._motion} is under way: STOP first, or wait until it has ended")
        if refusal is not None or self.image_from_base is None:
            refusal = refusal or (Status.NOT_READY, self.phase.value, "no calibration")
            log.warning("refused TGT_%s in %s: %s", query_id, self.phase.value, refusal[2])
            return [echo, status_message("TARGET", *refusal)]
        target_image = np.asarray(matrix, float)[:, 3]
        target = (np.linalg.inv(self.image_from_base) @ target_image)[:3]
        current = self.robot.read_joints() if self.robot.homed else None
        try:
            planned = plan_with_budget(target, geometry=self.geometry, calibration=self.calibration,
                                       current=current, joint_resolution=_encoder_resolution(self.robot))
            p = planned.plan
        except UnreachableError as exc:
            self.plan = None
            log.warning("target TGT_%s image %s mm = base %s mm refused: %s", query_id,
                        _fmt(target_image[:3]), _fmt(target), exc)
            return [echo, status_message("TARGET", Status.CONFIG_ERROR, "TARGET", str(exc))]
        self.plan = p
        pose = robot_fk(p.joints, self.geometry, self.calibration)
        reach = self.image_from_base @ _needle_frame(pose.needle_tip_mm, pose.needle_axis)
        log.info("target TGT_%s image %s mm = base %s mm: planned joints %s, insertion %.3f mm",
                 query_id, _fmt(target_image[:3]), _fmt(target), _fmt(p.joints), p.joints[7])
        radius = float(planned.budget.radius_mm)
        log.info("target TGT_%s: predicted tip error (95 %%) %.3f mm", query_id, radius)
        return [echo, status_message("TARGET", Status.OK, "TARGET"),
                transform_message("REACHABLE_TARGET", reach),
                string_message("TIP_ERROR_95_MM", f"{radius:.3f}")]

    def _start_move(self):
        name = Phase.MOVE_TO_TARGET.value
        reason = None
        p = self.plan
        if p is None:
            reason = (Status.NOT_READY, "no reachable target")
        elif self.robot.fault is not None:
            reason = (Status.HARDWARE_FAILURE, f"hardware fault: {self.robot.fault}")
        elif not self.robot.homed:
            reason = (Status.NOT_READY, "robot is not homed: START_UP first")
        if reason is not None or p is None:
            reason = reason or (Status.NOT_READY, "no reachable target")
            log.warning("MOVE_TO_TARGET refused: %s", reason[1])
            return status_message(name, reason[0], name, reason[1])
        self._steps = insertion_steps(self.robot.read_joints(), p.joints)
        self._motion = "move"
        log.info("MOVE_TO_TARGET started: retract, align, insert to %s", _fmt(p.joints))
        return None  # the OK status follows when the target is reached

    def _retract(self) -> list:
        name = "ACK_RETRACT_NEEDLE"
        if self.robot.fault is not None and not self.robot.estop_latched:
            log.warning("RETRACT_NEEDLE refused: hardware fault %s", self.robot.fault)
            return [status_message(name, Status.HARDWARE_FAILURE, self.phase.value,
                                   f"hardware fault: {self.robot.fault}; send EMERGENCY, then "
                                   "RETRACT_NEEDLE to reset and retract")]
        self._halt("RETRACT_NEEDLE")
        if self.robot.estop_latched:
            log.warning("RETRACT_NEEDLE: emergency stop reset by the operator; the needle alone moves")
            self.robot.reset()
        q = self.robot.read_joints()
        q[7] = 0.0
        self._steps = [("retract", q)]
        self._motion = "retract"
        log.info("RETRACT_NEEDLE started from %.3f mm", self.robot.read_joints()[7])
        return [status_message(name, Status.OK, self.phase.value)]

    # ------------------------------------------------------------------ time
    def tick(self, dt_s: float) -> list:
        """Poll the driver (``dt_s`` wall seconds since the last tick); return messages to broadcast."""
        with self.lock:
            try:
                out = self._tick(dt_s)
                notices, self._notices = self._notices, []  # e.g. a move the heartbeat stopped
                return notices + out
            except DriverError as exc:
                log.error("driver error while polling: %s", exc)
                label = self._label()
                self._cancel_motion()
                return [status_message(label, Status.HARDWARE_FAILURE, self.phase.value, f"driver error: {exc}")]

    def _label(self) -> str:
        return {"home": Phase.START_UP.value, "retract": "RETRACT_NEEDLE",
                "move": Phase.MOVE_TO_TARGET.value}.get(self._motion or "", self.phase.value)

    def _tick(self, dt_s: float) -> list:
        out: list = []
        fault = self.robot.fault
        if fault is not None:
            if not self._fault_reported:
                self._fault_reported = True
                label = self._label()
                log.error("hardware fault during %s: %s; motion stopped", label, fault)
                self.robot.stop()
                self._cancel_motion()
                out.append(status_message(label, Status.HARDWARE_FAILURE, self.phase.value,
                                          f"hardware fault: {fault}; motion stopped"))
            return out
        if self._motion is None:
            return out
        if self.robot.is_moving():
            self._since_position += dt_s
            if self._since_position >= POSITION_INTERVAL_S:
                self._since_position = 0.0
                T = self.current_pose_image()
                if T is not None:
                    out.append(transform_message("CURRENT_POSITION", T))
            return out
        if self._motion == "home":
            self._motion = None
            if self.robot.homed:
                log.info("homing done")
                out.append(status_message(Phase.START_UP.value, Status.OK, Phase.START_UP.value))
            else:
                log.warning("homing did not complete")
                out.append(status_message(Phase.START_UP.value, Status.HARDWARE_FAILURE,
                                          Phase.START_UP.value, "homing did not complete"))
            return out
        if self._steps:
            label, q = self._steps.pop(0)
            if label == "insert":
                q = insert_holding(self.robot.read_joints(), q)
            try:
                duration = self.robot.move_joints(q, wait=False)
            except (TrusbotError, HardwareFault) as exc:
                name = self._label()
                log.warning("%s step %s refused by the robot: %s", name, label, exc)
                self._cancel_motion()
                # a fault that struck between this tick's fault check and the step is a fault
                faulted = isinstance(exc, HardwareFault)
                self._fault_reported = self._fault_reported or faulted
                out.append(status_message(name, Status.HARDWARE_FAILURE if faulted else Status.NOT_READY,
                                          self.phase.value, str(exc)))
                return out
            log.info("%s step %s: joints %s (%.2f s)", self._label(), label, _fmt(q), duration)
            return out
        done = self._motion
        self._motion = None
        log.info("%s done at joints %s", done, _fmt(self.robot.read_joints()))
        if done == "retract":
            out.append(status_message("RETRACT_NEEDLE", Status.OK, self.phase.value))
        else:
            out.append(status_message(Phase.MOVE_TO_TARGET.value, Status.OK, Phase.MOVE_TO_TARGET.value))
        T = self.current_pose_image()
        if T is not None:
            out.append(transform_message("CURRENT_POSITION", T))
        return out

    # ------------------------------------------------------------------ the link
    def link_lost(self) -> None:
        """The navigation went silent during a move: stop motion (a move must be watched)."""
        with self.lock:
            if self._motion is not None or self.robot.is_moving():
                log.warning("navigation silent during a %s: motion stopped", self._motion or "move")
                self._halt("the navigation's silence (heartbeat)")

    def end_session(self, reason: str = "the client disconnected") -> None:
        """The navigation session is over: stop all motion and forget it (a new one starts fresh).

        Phase UNDEFINED, no registration, no target, no motion; the robot keeps its
        homing (the next session's START_UP homes it again).
        """
        with self.lock:
            try:
                if self._motion is not None or self.robot.is_moving():
                    log.warning("session ended during a %s: motion stopped", self._motion or "move")
                self.robot.stop()
            except DriverError as exc:
                log.error("could not stop the robot at the end of the session: %s", exc)
            self._cancel_motion()
            self._notices = []
            self.phase = Phase.UNDEFINED
            self.image_from_base = None
            self.plan = None
            log.info("session ended (%s): phase UNDEFINED, registration and target cleared", reason)


def _encoder_resolution(robot: RobotDriver) -> np.ndarray | None:
    """One count of each joint of the drives (the ADS driver and the twin report it), else None."""
    resolution = getattr(robot, "resolution", None)
    return None if resolution is None else np.asarray(resolution(), float)
