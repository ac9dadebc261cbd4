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
- **Arrival is measured, never assumed.** A step (retract, align, insert) is done only
  when the robot no longer moves, the driver confirms the move ended
  (:meth:`~trusbot.drivers.robot_driver.RobotDriver.wait` with no time left) and every encoder reads
  its command within :data:`ARRIVAL_COUNTS` counts of its own resolution; only then
  does the next step start. MOVE_TO_TARGET says 1 only when, besides, the tip by
  forward kinematics of the encoders lies within the plan's tolerance of the target
  (:func:`tip_tolerance_mm`). A step that stands still short of its command for
  :data:`STALL_S` (a stop from the machine's panel or from a second ADS client), runs
  beyond its own time bound, reads a non-finite encoder or reports an absurd duration
  is a fault.
- **Every detected fault stops motion first**, then ends the sequence: its awaited
  STATUS (START_UP, MOVE_TO_TARGET, RETRACT_NEEDLE) is 18 with the cause and where
  the needle is; nothing more moves until the operator's START_UP (or, in EMERGENCY,
  RETRACT_NEEDLE). A sequence that faulted before its insert never inserts.
- **Moves are watched.** A started MOVE_TO_TARGET ends with STATUS 1 unless STOP,
  EMERGENCY, MANUAL, RETRACT_NEEDLE, a new phase, a fault, the heartbeat or the end
  of the session interrupts it. A navigator waiting for START_UP, MOVE_TO_TARGET or
  RETRACT_NEEDLE is then told: that STATUS comes with 13 ("interrupted by ..."),
  before the replies to the interrupting command (18 for a fault).
- **STOP and EMERGENCY pre-empt everything** (:meth:`BRPController.urgent`): the
  server handles them on its reader, before queued work; the ACK is given first (no
  driver call before it), then the driver is stopped (outside the controller's lock,
  so that no poll or plan delays it), then the state follows. Planning a target holds
  no lock; a target planned while a STOP came in is not kept. STOP and MANUAL stop
  motion in every phase, EMERGENCY included (there the phase stays EMERGENCY).
- **START_UP is the operator's reset**: from any phase it resets the robot (a latched
  emergency stop, a fault, a link that came back) and homes.
- **Time.** The controller never makes time pass; it starts moves and homing
  without waiting and polls the driver in :meth:`BRPController.tick`; its time
  bounds count the ``dt_s`` of the ticks.
- **Log.** Phases, targets, moves and session changes are logged at INFO and every
  refusal at WARNING (logger ``trusbot.igtl``), so a session can be reconstructed.

The controller depends on :class:`trusbot.drivers.robot_driver.RobotDriver` only.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from enum import Enum

import numpy as np

from ..drivers.robot_driver import MotionBounds, RobotDriver
from ..errors import DriverError, HardwareFault, ReadingFault, TrusbotError, UnreachableError
from ..kinematics.robot import robot_fk
from ..params import Calibration, RobotGeometry
from ..params import JOINT_NAMES
from ..planning import PLAN_CHECK_TOLERANCE_MM, Plan
from ..safety import check_reading, insert_holding, insertion_steps, needle_inserted, retracted
from .controller_parts import ControllerFault, format_vector, needle_pose
from .messages import Status, status_message, string_message, transform_message

__all__ = ["Phase", "TRANSITIONS", "BRPController", "ARRIVAL_COUNTS", "STALL_S", "FROZEN_S", "arrival_tolerance",
           "tip_tolerance_mm"]

log = logging.getLogger("trusbot.igtl")

#: Interval of the CURRENT_POSITION broadcasts during motion, s.
POSITION_INTERVAL_S = 0.25
#: A joint has arrived when its encoder reads its command within this many counts: a drive
#: stops at the nearest count, or one count inside a limit the nearest would pass (at most
#: one count off), plus half a count for the rounding of the reading.
ARRIVAL_COUNTS = 1.5
#: A step that stands still (encoders unchanged, the robot not moving) short of its command
#: for this long has been stopped by someone else, s (a late moving flag is far shorter).
STALL_S = 0.5
#: A step whose every encoder stands still this long while the robot says it moves has frozen
#: encoders or a stuck flag, s (a moving joint changes its count thousands of times a second).
FROZEN_S = 1.0
#: Longest duration a driver may announce for one step, s; beyond it (or NaN, or < 0) the
#: number is not believed: a fault. (The step's time bound is trusbot's own,
#: :class:`~trusbot.drivers.robot_driver.MotionBounds`, never the announced duration.)
MAX_STEP_S = 600.0
#: Resolution assumed for a driver that does not say its own (rad, mm): exact reading only.
_NO_RESOLUTION = np.full(8, 1e-9)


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
#: The commands that pre-empt everything (handled before queued work, in every phase).
URGENT = (P.STOP, P.EMERGENCY)
#: Messages that only ask (never pre-empted: they move nothing).
_QUERIES = ("CURRENT_POSITION", "CURRENT_STATUS")
_ALWAYS = {P.STOP, P.EMERGENCY, P.MANUAL}
#: Allowed workphase transitions: from → to. STOP and EMERGENCY are allowed from
#: everywhere; after an EMERGENCY only START_UP (reset and home) leads on (RETRACT_NEEDLE,
#: not a phase, may reset and retract the needle before it; STOP and MANUAL there stop
#: motion but leave the phase EMERGENCY); START_UP (reset and home: the recovery after a
#: fault) from every other phase; MANUAL cannot go straight to MOVE_TO_TARGET.
TRANSITIONS: dict[Phase, set[Phase]] = {
    P.UNDEFINED: {P.START_UP} | _ALWAYS,
    P.START_UP: {P.START_UP, P.PLANNING, P.CALIBRATION} | _ALWAYS,
    P.PLANNING: {P.START_UP, P.PLANNING, P.CALIBRATION, P.TARGETING} | _ALWAYS,
    P.CALIBRATION: {P.START_UP, P.PLANNING, P.CALIBRATION, P.TARGETING} | _ALWAYS,
    P.TARGETING: {P.START_UP, P.PLANNING, P.CALIBRATION, P.TARGETING, P.MOVE_TO_TARGET} | _ALWAYS,
    P.MOVE_TO_TARGET: {P.START_UP, P.TARGETING, P.MOVE_TO_TARGET} | _ALWAYS,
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


def driver_resolution(robot) -> np.ndarray:
    """One encoder count per joint as the driver states it (``resolution``), rad and mm, (8,).

    A driver that states none (or a malformed one) gets :data:`_NO_RESOLUTION`: arrival
    then asks for the exact reading, which fails closed.
    """
    r = getattr(robot, "resolution", None)
    try:
        r = np.asarray(r() if callable(r) else r, float).reshape(8)
    except (TypeError, ValueError):
        return _NO_RESOLUTION.copy()
    return r if np.all(np.isfinite(r) & (r >= 0)) else _NO_RESOLUTION.copy()


def arrival_tolerance(resolution: np.ndarray) -> np.ndarray:
    """Per joint, how far an encoder may read from its command at arrival, rad and mm, (8,).

    :data:`ARRIVAL_COUNTS` counts of each joint's own ``resolution`` (8,), never mixing
    units: the probe's translation in mm of its 1-µm count, a disc in rad of its count.
    """
    return ARRIVAL_COUNTS * np.maximum(np.asarray(resolution, float).reshape(8), _NO_RESOLUTION)


def _off(q: np.ndarray, target: np.ndarray, tol: np.ndarray, joints) -> list[str]:
    """Words for the joints of ``joints`` whose reading ``q`` is not within ``tol`` of ``target``."""
    return [f"{JOINT_NAMES[i]} reads {q[i]:.6g}, commanded {target[i]:.6g}" for i in joints
            if not abs(q[i] - target[i]) <= tol[i]]


def tip_tolerance_mm(joints: np.ndarray, resolution: np.ndarray, geometry: RobotGeometry,
                     calibration: Calibration) -> float:
    """How far the tip may lie from the plan's target when every joint has arrived, mm.

    The plan's own check tolerance (:data:`~trusbot.planning.PLAN_CHECK_TOLERANCE_MM`) plus,
    to first order, each joint's arrival tolerance (:func:`arrival_tolerance`) carried to
    the tip: Σ_j |tip(q + δ_j e_j) − tip(q)|, by forward kinematics (eqs. 1–4) of the model
    the plan used.

    Parameters
    ----------
    joints : array_like, shape (8,)
        The planned joints, rad and mm.
    resolution : array_like, shape (8,)
        One encoder count per joint, rad and mm.
    """
    q = np.asarray(joints, float).reshape(8)
    delta = arrival_tolerance(resolution)
    moved = q + np.diag(delta)  # (8, 8): one joint moved by its tolerance per row
    tips = robot_fk(np.vstack([q, moved]), geometry, calibration).needle_tip_mm
    return float(PLAN_CHECK_TOLERANCE_MM + np.linalg.norm(tips[1:] - tips[0], axis=-1).sum())


@dataclass
class _Step:
    """A commanded step of a sequence, watched until it has arrived."""

    label: str
    target: np.ndarray  # what was commanded, (8,)
    deadline_s: float  # on the controller's tick clock
    last: np.ndarray | None = None
    still_s: float = 0.0


class BRPController:
    """Workphase logic over a robot driver; thread-safe, socket-free.

    Parameters
    ----------
    robot : RobotDriver
        The driver (the twin, or the PLC over ADS). Its ``resolution`` (one encoder
        count per joint, (8,), rad and mm), when it has one, sets the arrival tolerances.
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
        self.resolution = driver_resolution(robot)
        bounds = getattr(robot, "bounds", None)
        self.bounds = bounds if isinstance(bounds, MotionBounds) else MotionBounds()
        self.tolerance = arrival_tolerance(self.resolution)
        self.phase = Phase.UNDEFINED
        self.image_from_base: np.ndarray | None = None
        self.plan: Plan | None = None
        self.tip_tolerance_mm: float | None = None  # of self.plan
        self.lock = threading.RLock()
        self._steps: list[tuple[str, np.ndarray]] = []
        self._step: _Step | None = None
        self._motion: str | None = None  # "home", "move" or "retract" while one runs
        self._motion_epoch = 0
        self._deadline_s = np.inf  # of homing
        self._clock_s = 0.0  # the sum of the ticks' dt_s
        self._since_position = 0.0
        self._fault_reported = False
        self._notices: list = []  # statuses of interrupted sequences, sent before the next replies
        self._epoch = 0  # counts urgent commands: work begun before one is not kept
        self._read_epoch = 0  # the epoch of the message being handled
        self._epoch_lock = threading.Lock()

    # ------------------------------------------------------------------ helpers
    def warm_up(self) -> None:
        """Load what the first target needs (the tip-error budget's imports: seconds on a busy
        machine), so that no target waits for them; called by the server before it listens."""
        from ..uncertainty import plan_with_budget  # scipy.stats, ~0.7 s on an idle machine
        try:
            plan_with_budget(np.array([0.0, 0.0, -190.0]), geometry=self.geometry, calibration=self.calibration,
                             joint_resolution=self.resolution)
        except TrusbotError:
            pass  # a geometry that cannot reach the nominal target: the imports are done anyway

    def _frame(self) -> np.ndarray:
        return np.eye(4) if self.image_from_base is None else self.image_from_base

    def _read(self) -> np.ndarray:
        """The encoders, checked (:func:`~trusbot.safety.check_reading`): a reading that cannot
        be a position (NaN, inf, far beyond a limit) is a fault."""
        q = np.asarray(self.robot.read_joints(), float).reshape(8)
        try:
            check_reading(q, self.geometry)
        except ReadingFault as exc:
            raise ControllerFault(str(exc)) from None
        return q

    def current_pose_image(self) -> np.ndarray | None:
        """The needle-tip pose in the image frame; None when not homed or not finite."""
        if not self.robot.homed:
            return None
        try:
            q = self._read()
        except ControllerFault:
            return None
        pose = robot_fk(q, self.geometry, self.calibration)
        T = self._frame() @ needle_pose(pose.needle_tip_mm, pose.needle_axis)
        return T if np.all(np.isfinite(T)) else None

    def _position_messages(self) -> list:
        T = self.current_pose_image()
        if T is None:
            why = "robot is not homed: no position (START_UP homes it)"
            if self.robot.homed:
                why = "encoder reading not believed: no position"
            log.warning("CURRENT_POSITION refused: %s", why)
            return [status_message("CURRENT_POSITION", Status.NOT_READY, self.phase.value, why)]
        q = self._read()
        aligned = reached = False
        if self.plan is not None:
            aligned = not _off(q, self.plan.joints, self.tolerance, range(6))
            reached = aligned and not _off(q, self.plan.joints, self.tolerance, (6, 7))
        return [transform_message("CURRENT_POSITION", T),
                string_message("IS_IN_TARGETING_POS", "1" if aligned else "0"),
                string_message("HAS_REACHED_TARGET", "1" if reached else "0")]

    def _cancel_motion(self) -> None:
        self._steps = []
        self._step = None
        self._motion = None

    def _halt(self, why: str) -> str | None:
        """Stop the robot and forget any running sequence (its status says it was interrupted).

        Never raises: returns None when the stop was confirmed, else what happened instead
        (:meth:`_stop_robot`).
        """
        failure = self._stop_robot()
        self._interrupted(why)
        return failure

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

    def _needle_words(self) -> str:
        """Where the needle is, in words, for a status that ends a sequence (never raises)."""
        try:
            q = np.asarray(self.robot.read_joints(), float).reshape(8)
        except (TrusbotError, HardwareFault):
            return "the needle position is unknown (counts as inserted)"
        if not needle_inserted(q):
            return "the needle is retracted"
        if not np.isfinite(q[7]) or q[7] < 0:
            return f"the needle reads {q[7]} mm: its position is unknown (counts as inserted)"
        return f"the needle is at {q[7]:.3f} mm (RETRACT_NEEDLE retracts it)"

    def _stop_robot(self) -> str | None:
        """Stop the robot; if the stop is not confirmed, the emergency stop. Never raises.

        Returns None when the stop was confirmed, else what happened, in words.
        """
        try:
            self.robot.stop()
            return None
        except TrusbotError as exc:
            log.error("stop not confirmed (%s): emergency stop", exc)
            first = exc
        try:
            self.robot.emergency_stop()
            return f"the stop was not confirmed ({first}): emergency stop sent"
        except TrusbotError as exc:
            log.error("emergency stop not confirmed either: %s", exc)
            return f"the robot did not confirm the stop ({first})"

    def _stop_first(self) -> str:
        """:meth:`_stop_robot`, in words for a status."""
        return self._stop_robot() or "motion stopped"

    def _fail(self, why: str) -> list:
        """A detected fault: stop motion first, then end the sequence with 18 naming the cause."""
        stopped = self._stop_first()
        try:  # hear the driver's own account of the move's end (it is the same fault)
            self.robot.wait(0.0)
        except TrusbotError as exc:
            log.info("the driver's account: %s", exc)
        label = self._label()
        self._cancel_motion()
        self._fault_reported = True
        text = f"{why}; {stopped}; {self._needle_words()}"
        log.error("%s failed: %s", label, text)
        return [status_message(label, Status.HARDWARE_FAILURE, self.phase.value, text)]

    # ------------------------------------------------------------------ messages in
    @staticmethod
    def urgent(message) -> bool:
        """Whether ``message`` is a STOP or EMERGENCY command (it pre-empts all queued work)."""
        return (message.message_type == "STRING" and message.device_name.startswith("CMD_")
                and str(getattr(message, "string", "")).strip() in {p.value for p in URGENT})

    def preempted(self, message, by: str) -> list:
        """Replies to a queued message that an urgent command discarded before it ran (13)."""
        kind, name = message.message_type, message.device_name
        why = f"not done: pre-empted by {by}"
        log.warning("discarded %s '%s' queued before %s", kind, name, by)
        if kind == "STRING" and name.startswith("CMD_"):
            requested = message.string.strip()
            return [string_message(f"ACK_{name[4:]}", requested),
                    status_message(requested[:20] or "CMD", Status.NOT_READY, self.phase.value, why)]
        if kind == "TRANSFORM" and name[:4] in ("TGT_", "CLB_"):
            label = "TARGET" if name.startswith("TGT_") else "CALIBRATION"
            return [transform_message(f"ACK_{name[4:]}", message.matrix),
                    status_message(label, Status.NOT_READY, self.phase.value, why)]
        if kind == "STRING" and name == "RETRACT_NEEDLE":
            return [status_message("ACK_RETRACT_NEEDLE", Status.NOT_READY, self.phase.value, why)]
        return []

    @property
    def epoch(self) -> int:
        """How many STOP, EMERGENCY and session ends so far: work read before one is discarded."""
        return self._epoch

    def handle(self, message, early=None, epoch: int | None = None) -> list:
        """Replies to one message from the navigation.

        Parameters
        ----------
        message : pyigtl message
        early : callable, optional
            ``early(replies)`` is given the ACK of a STOP or EMERGENCY before any driver
            call (the server sends it at once); without it the ACK leads the replies.
        epoch : int, optional
            :attr:`epoch` when the message was read: if a STOP or EMERGENCY has come in
            since, the message is not carried out (:meth:`preempted` replies).
        """
        acked = False
        stopped: Exception | None = None
        if self.urgent(message):
            with self._epoch_lock:
                self._epoch += 1
            if early is not None:
                early([string_message(f"ACK_{message.device_name[4:]}", message.string.strip())])
                acked = True
            try:  # stop first, before the lock (a poll or a plan may hold it)
                if message.string.strip() == Phase.EMERGENCY.value:
                    self.robot.emergency_stop()
                else:
                    self.robot.stop()
            except (TrusbotError, HardwareFault) as exc:
                stopped = exc
        try:
            if message.message_type == "TRANSFORM" and message.device_name.startswith("TGT_"):
                out = self._target(message.device_name[4:], message.matrix, epoch)
            else:
                with self.lock:
                    # a sequence begun here belongs to the epoch the message was read in, so a
                    # STOP that came in meanwhile (its stop sent, its lock not yet taken) ends it
                    query = message.message_type == "STRING" and message.device_name in _QUERIES
                    fresh = epoch is None or self.urgent(message) or query  # a query moves nothing
                    self._read_epoch = self._epoch if fresh or epoch is None else epoch
                    if self._read_epoch != self._epoch:
                        out = self.preempted(message, "STOP or EMERGENCY")
                    else:
                        out = self._handle(message, stopped)
        except (TrusbotError, ControllerFault) as exc:  # the driver did not confirm: say so, never raise
            with self.lock:
                log.error("driver error while handling %s '%s': %s", message.message_type,
                          message.device_name, exc)
                why = f"driver error: {exc}" if isinstance(exc, DriverError) else str(exc)
                out = self._fail(why) if self._motion is not None else []
                if not out:
                    self._stop_first()
                    out = [status_message(self.phase.value, Status.HARDWARE_FAILURE, self.phase.value,
                                          f"{why}; {self._needle_words()}")]
        if acked:
            out = [m for m in out if not (m.device_name == f"ACK_{message.device_name[4:]}"
                                         and m.message_type == "STRING")]
        with self.lock:
            notices, self._notices = self._notices, []
        return notices + out  # an interrupted sequence's status first, then the replies

    def _handle(self, message, stopped: Exception | None = None) -> list:
        kind, name = message.message_type, message.device_name
        if kind == "STRING" and name.startswith("CMD_"):
            return self._command(name[4:], message.string.strip(), stopped)
        if kind == "STRING" and name == "CURRENT_POSITION":
            return self._position_messages()
        if kind == "STRING" and name == "CURRENT_STATUS":
            return [self._phase_status()]
        if kind == "STRING" and name == "RETRACT_NEEDLE":
            return self._retract()
        if kind == "TRANSFORM" and name.startswith("CLB_"):
            return self._calibrate(name[4:], message.matrix)
        log.info("ignored %s '%s' in %s", kind, name, self.phase.value)
        return []

    def _phase_status(self) -> object:
        fault = self.robot.fault
        if fault is not None:
            return status_message(self.phase.value, Status.HARDWARE_FAILURE, self.phase.value,
                                  f"hardware fault: {fault}")
        return status_message(self.phase.value, Status.OK, self.phase.value)

    def _command(self, query_id: str, requested: str, stopped: Exception | None = None) -> list:
        ack = string_message(f"ACK_{query_id}", requested)
        try:
            new = Phase(requested)
        except ValueError:
            log.warning("refused CMD_%s: unknown workphase %r", query_id, requested)
            return [ack, status_message("CURRENT_STATUS", Status.OK, self.phase.value),
                    status_message(f"CMD_{query_id}", Status.UNKNOWN_INSTRUCTION, self.phase.value,
                                   f"unknown workphase {requested!r}")]
        if new is Phase.EMERGENCY:  # first, before anything else
            try:
                self.robot.emergency_stop()
            except (TrusbotError, HardwareFault) as exc:
                stopped = exc
            self._interrupted("EMERGENCY")
        if new in (Phase.STOP, Phase.MANUAL):  # obeyed in every phase, whatever the transition
            failure = self._halt(new.value)
            if failure is not None:
                stopped = DriverError(failure)
        if new not in TRANSITIONS[self.phase] or new is Phase.UNDEFINED:
            if new is Phase.STOP:  # the stop is obeyed; the phase stays (EMERGENCY: START_UP next)
                log.warning("STOP in %s: motion stopped, the phase stays %s", self.phase.value,
                            self.phase.value)
                code, text = Status.OK, f"motion stopped; the phase stays {self.phase.value}"
                if stopped is not None:
                    code, text = Status.HARDWARE_FAILURE, f"the robot did not confirm the stop: {stopped}"
                return [ack, status_message("CURRENT_STATUS", Status.OK, self.phase.value),
                        status_message(new.value, code, self.phase.value, text)]
            code = Status.MANUAL_MODE if self.phase is Phase.MANUAL else Status.ACCESS_DENIED
            log.warning("refused phase %s -> %s: not an allowed transition", self.phase.value, new.value)
            text = f"{new.value} is not allowed from {self.phase.value}"
            if new is Phase.MANUAL:
                text += "; motion stopped"
            return [ack, status_message("CURRENT_STATUS", Status.OK, self.phase.value),
                    status_message(new.value, code, self.phase.value, text)]
        self._leave(self.phase)
        log.info("phase %s -> %s", self.phase.value, new.value)
        self.phase = new
        out = [ack, status_message("CURRENT_STATUS", Status.OK, new.value)]
        if new in URGENT + (Phase.MANUAL,) and stopped is not None:
            log.error("%s: the robot did not confirm the stop: %s", new.value, stopped)
            out.append(status_message(new.value, Status.HARDWARE_FAILURE, new.value,
                                      f"the robot did not confirm the stop: {stopped}; "
                                      f"{self._needle_words()}"))
            return out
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
            return status_message(name, Status.OK, name)  # halted in _command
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

    def _begin(self, motion: str) -> None:
        self._motion = motion
        self._motion_epoch = self._read_epoch
        self._step = None

    def _start_up(self):
        name = Phase.START_UP.value
        self._halt("START_UP")
        try:
            # the operator's reset: a latched stop, a fault, and what a fault may hide (a frozen
            # encoder is seen only in motion), so that homing starts from a clean controller
            fault = self.robot.fault
            log.info("START_UP: reset%s, then homing", f" ({fault})" if fault else "")
            self.robot.reset()
            self.robot.home(wait=False)
        except (TrusbotError, HardwareFault) as exc:
            log.warning("START_UP refused: %s", exc)
            return status_message(name, Status.HARDWARE_FAILURE, name, str(exc))
        self._fault_reported = False
        self._begin("home")
        self._deadline_s = self._clock_s + self.bounds.homing_s(self.geometry)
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
                 format_vector(self.image_from_base[:3, 3]))
        return [echo, status_message("CALIBRATION", Status.OK, "CALIBRATION")]

    def _target(self, query_id: str, matrix: np.ndarray, read_epoch: int | None = None) -> list:
        """A target: checked under the lock, planned without it (a STOP is never kept waiting)."""
        echo = transform_message(f"ACK_{query_id}", matrix)
        with self.lock:
            epoch = self._epoch if read_epoch is None else read_epoch
            refusal = None
            if epoch != self._epoch:
                refusal = (Status.NOT_READY, self.phase.value, "not done: pre-empted by STOP or EMERGENCY")
            elif self.phase is Phase.MANUAL:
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
            frame = self.image_from_base.copy()
            phase = self.phase
            current = self._read() if self.robot.homed else None
        target_image = np.asarray(matrix, float)[:, 3]
        target = (np.linalg.inv(frame) @ target_image)[:3]
        try:
            from ..uncertainty import plan_with_budget  # the budget the CLI and the demo ask too
            planned = plan_with_budget(target, geometry=self.geometry, calibration=self.calibration,
                                       current=current, joint_resolution=self.resolution)
            p, radius = planned.plan, float(planned.budget.radius_mm)
            tolerance = tip_tolerance_mm(p.joints, self.resolution, self.geometry, self.calibration)
        except UnreachableError as exc:
            with self.lock:
                if self._epoch == epoch:
                    self.plan = None
            log.warning("target TGT_%s image %s mm = base %s mm refused: %s", query_id,
                        format_vector(target_image[:3]), format_vector(target), exc)
            return [echo, status_message("TARGET", Status.CONFIG_ERROR, "TARGET", str(exc))]
        with self.lock:
            if (self._epoch != epoch or self.phase is not phase or self._motion is not None
                    or self.image_from_base is None or not np.array_equal(self.image_from_base, frame)):
                log.warning("target TGT_%s not kept: a command came in while it was planned", query_id)
                return [echo, status_message("TARGET", Status.NOT_READY, self.phase.value,
                                             "interrupted while planning (STOP, EMERGENCY or a new "
                                             "phase or registration): send the target again")]
            self.plan, self.tip_tolerance_mm = p, tolerance
        pose = robot_fk(p.joints, self.geometry, self.calibration)
        reach = frame @ needle_pose(pose.needle_tip_mm, pose.needle_axis)
        log.info("target TGT_%s image %s mm = base %s mm: planned joints %s, insertion %.3f mm",
                 query_id, format_vector(target_image[:3]), format_vector(target), format_vector(p.joints), p.joints[7])
        log.info("target TGT_%s: predicted tip error (95 %%) %.3f mm; arrival tolerance of the tip "
                 "%.4f mm", query_id, radius, tolerance)
        return [echo, status_message("TARGET", Status.OK, "TARGET"),
                transform_message("REACHABLE_TARGET", reach),
                string_message("TIP_ERROR_95_MM", f"{radius:.3f}")]

    def _start_move(self):
        name = Phase.MOVE_TO_TARGET.value
        reason = None
        p = self.plan
        fault = self.robot.fault
        if p is None:
            reason = (Status.NOT_READY, "no reachable target")
        elif fault is not None:
            reason = (Status.HARDWARE_FAILURE, f"hardware fault: {fault}")
        elif not self.robot.homed:
            reason = (Status.NOT_READY, "robot is not homed: START_UP first")
        if reason is not None or p is None:
            reason = reason or (Status.NOT_READY, "no reachable target")
            log.warning("MOVE_TO_TARGET refused: %s", reason[1])
            return status_message(name, reason[0], name, reason[1])
        try:
            q = self._read()
        except ControllerFault as exc:
            self._stop_first()
            log.warning("MOVE_TO_TARGET refused: %s", exc)
            return status_message(name, Status.HARDWARE_FAILURE, name, str(exc))
        self._steps = insertion_steps(q, p.joints)
        self._begin("move")
        log.info("MOVE_TO_TARGET started: retract, align, insert to %s", format_vector(p.joints))
        return None  # the OK status follows when the target is reached

    def _retract(self) -> list:
        name = "ACK_RETRACT_NEEDLE"
        fault = self.robot.fault
        if fault is not None and not self.robot.estop_latched:
            log.warning("RETRACT_NEEDLE refused: hardware fault %s", fault)
            return [status_message(name, Status.HARDWARE_FAILURE, self.phase.value,
                                   f"hardware fault: {fault}; send EMERGENCY, then "
                                   "RETRACT_NEEDLE to reset and retract")]
        self._halt("RETRACT_NEEDLE")
        if self.robot.estop_latched:
            log.warning("RETRACT_NEEDLE: emergency stop reset by the operator; the needle alone moves")
            self.robot.reset()
        try:
            q = self._read()
        except ControllerFault as exc:
            self._stop_first()
            log.warning("RETRACT_NEEDLE refused: %s", exc)
            return [status_message(name, Status.HARDWARE_FAILURE, self.phase.value, str(exc))]
        start = q[7]
        self._steps = [("retract", retracted(q))]
        self._begin("retract")
        log.info("RETRACT_NEEDLE started from %.3f mm", start)
        return [status_message(name, Status.OK, self.phase.value)]

    # ------------------------------------------------------------------ time
    def tick(self, dt_s: float) -> list:
        """Poll the driver (``dt_s`` wall seconds since the last tick); return messages to broadcast."""
        with self.lock:
            self._clock_s += max(0.0, float(dt_s)) if np.isfinite(dt_s) else 0.0
            try:
                out = self._tick(dt_s)
            except ControllerFault as exc:
                out = self._fail(str(exc))
            except TrusbotError as exc:
                log.error("driver error while polling: %s", exc)
                if self._motion is not None:
                    out = self._fail(f"driver error: {exc}")
                elif not self._fault_reported:
                    self._fault_reported = True
                    self._stop_first()
                    out = [status_message(self.phase.value, Status.HARDWARE_FAILURE, self.phase.value,
                                          f"driver error: {exc}")]
                else:
                    out = []
            notices, self._notices = self._notices, []  # e.g. a move the heartbeat stopped
            return notices + out

    def _label(self) -> str:
        return {"home": Phase.START_UP.value, "retract": "RETRACT_NEEDLE",
                "move": Phase.MOVE_TO_TARGET.value}.get(self._motion or "", self.phase.value)

    def _tick(self, dt_s: float) -> list:
        out: list = []
        if self._motion is not None and self._motion_epoch != self._epoch:
            return out  # a STOP or EMERGENCY is being handled: it ends this sequence
        fault = self.robot.fault
        if fault is not None:
            if not self._fault_reported or self._motion is not None:
                return self._fail(f"hardware fault: {fault}")
            return out
        if self._motion is None:
            return out
        if self._motion == "home":
            return self._watch_homing(dt_s)
        if self._step is not None and not self._watch_step(dt_s, out):
            return out
        if self._steps:
            self._start_step()
            return out
        done = self._motion
        q = self._read()
        if done == "move":
            self._check_tip(q)
        self._motion = None
        log.info("%s done at joints %s", done, format_vector(q))
        if done == "retract":
            out.append(status_message("RETRACT_NEEDLE", Status.OK, self.phase.value))
        else:
            out.append(status_message(Phase.MOVE_TO_TARGET.value, Status.OK, Phase.MOVE_TO_TARGET.value))
        T = self.current_pose_image()
        if T is not None:
            out.append(transform_message("CURRENT_POSITION", T))
        return out

    def _broadcast_position(self, dt_s: float, out: list) -> None:
        self._since_position += dt_s
        if self._since_position >= POSITION_INTERVAL_S:
            self._since_position = 0.0
            T = self.current_pose_image()
            if T is not None:
                out.append(transform_message("CURRENT_POSITION", T))

    def _watch_homing(self, dt_s: float) -> list:
        out: list = []
        if self.robot.is_moving():
            if self._clock_s > self._deadline_s:
                raise ControllerFault(f"homing did not end within {self.bounds.homing_s(self.geometry):.0f} s "
                             "(trusbot's bound at the axes' speeds)")
            self._broadcast_position(dt_s, out)
            return out
        self._motion = None
        if self.robot.homed:
            self._read()  # a homed robot whose encoders read NaN is not homed
            log.info("homing done")
            out.append(status_message(Phase.START_UP.value, Status.OK, Phase.START_UP.value))
        else:
            log.warning("homing did not complete")
            self._motion = "home"
            out += self._fail("homing did not complete")
        return out

    def _start_step(self) -> None:
        label, q = self._steps.pop(0)
        now = self._read()
        if label == "insert":
            q = insert_holding(now, q)
        try:
            duration = float(self.robot.move_joints(q, wait=False))
        except HardwareFault as exc:
            raise ControllerFault(f"step {label} refused by the robot: {exc}") from None
        except TrusbotError as exc:
            raise ControllerFault(f"step {label} refused by the robot: {exc}") from None
        if not 0.0 <= duration <= MAX_STEP_S:  # NaN fails too
            raise ControllerFault(f"step {label}: the robot announced a duration of {duration} s "
                         f"(not in [0, {MAX_STEP_S:.0f}] s): not believed")
        self._step = _Step(label, np.asarray(q, float).copy(), self._clock_s + self.bounds.move_s(now, q))
        log.info("%s step %s: joints %s (%.2f s)", self._label(), label, format_vector(q), duration)

    def _watch_step(self, dt_s: float, out: list) -> bool:
        """Whether the running step has arrived (measured); raise :class:`ControllerFault` if it cannot."""
        step = self._step
        assert step is not None
        q = self._read()
        if self._clock_s > step.deadline_s:
            off = _off(q, step.target, self.tolerance, range(8))
            raise ControllerFault(f"step {step.label} did not arrive within its time bound "
                         f"(trusbot's, at the axes' speeds)"
                         f"{': ' + '; '.join(off) if off else ''}")
        still = step.last is not None and np.array_equal(q, step.last)
        step.still_s = step.still_s + dt_s if still else 0.0
        step.last = q
        if self.robot.is_moving():
            if step.still_s >= FROZEN_S:
                raise ControllerFault(f"step {step.label}: every encoder unchanged for {step.still_s:.2f} s while "
                             "the robot says it moves (frozen encoders or a stuck flag)")
            self._broadcast_position(dt_s, out)
            return False
        off = _off(q, step.target, self.tolerance, range(8))
        try:  # the move has ended: the driver says whether it arrived (done for its command)
            self.robot.wait(0.0)
        except TrusbotError as exc:
            raise ControllerFault(f"step {step.label} did not arrive: {exc}") from None
        if not off:
            log.info("%s step %s arrived", self._label(), step.label)
            self._step = None
            return True
        if step.still_s >= STALL_S:
            raise ControllerFault(f"step {step.label} stopped short of its target, the robot not moving for "
                         f"{step.still_s:.2f} s: {'; '.join(off)}")
        return False

    def _check_tip(self, q: np.ndarray) -> None:
        """MOVE_TO_TARGET's last check: the tip by FK of the encoders is at the plan's target."""
        p = self.plan
        if p is None:
            raise ControllerFault("the plan was cleared during the move")
        tip = robot_fk(q, self.geometry, self.calibration).needle_tip_mm
        miss = float(np.linalg.norm(tip - p.target_mm))
        tolerance = self.tip_tolerance_mm if self.tip_tolerance_mm is not None else PLAN_CHECK_TOLERANCE_MM
        if not miss <= tolerance:
            raise ControllerFault(f"the tip by the encoders is {miss:.4f} mm from the target (tolerance "
                         f"{tolerance:.4f} mm)")

    # ------------------------------------------------------------------ the link
    def link_lost(self) -> None:
        """The navigation went silent during a move: stop motion (a move must be watched)."""
        with self.lock:
            try:
                moving = self._motion is not None or self.robot.is_moving()
            except TrusbotError:
                moving = True
            if moving:
                log.warning("navigation silent during a %s: motion stopped", self._motion or "move")
                self._halt("the navigation's silence (heartbeat)")

    def end_session(self, reason: str = "the client disconnected") -> None:
        """The navigation session is over: stop all motion and forget it (a new one starts fresh).

        Phase UNDEFINED, no registration, no target, no motion; the robot keeps its
        homing (the next session's START_UP homes it again).
        """
        with self._epoch_lock:
            self._epoch += 1
        with self.lock:
            try:
                if self._motion is not None or self.robot.is_moving():
                    log.warning("session ended during a %s: motion stopped", self._motion or "move")
            except TrusbotError:
                pass
            self._stop_robot()
            self._cancel_motion()
            self._notices = []
            self.phase = Phase.UNDEFINED
            self.image_from_base = None
            self.plan = None
            self.tip_tolerance_mm = None
            log.info("session ended (%s): phase UNDEFINED, registration and target cleared", reason)

