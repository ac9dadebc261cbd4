"""The driver interface between trusbot and a robot: the twin, or the TwinCAT PLC.

Everything that drives a robot (the BRP controller, the demo, ``collect``) depends
on this interface only, never on a concrete driver. A driver owns the joint state
and checks :func:`trusbot.safety.check_move` before every command it sends;
positions are the eight joints of :data:`trusbot.params.JOINT_NAMES` (rad, mm).

Time is the driver's own affair: the twin's simulated clock, or the PLC's real one.
A caller that must know when a move (or homing) has ended polls
:meth:`RobotDriver.is_moving` or calls :meth:`RobotDriver.wait`; a caller that
must stay responsive (the BRP controller) starts moves and homing with
``wait=False`` and polls. Implementations are thread-safe: :meth:`RobotDriver.stop`
and :meth:`RobotDriver.emergency_stop` may come from another thread at any time.

Rules every implementation keeps (DESIGN.md §9)
-----------------------------------------------
- A move is refused, and nothing moves, when :func:`~trusbot.safety.check_move`
  refuses it, when the robot is not homed (except a needle-only retraction, which
  is always allowed once an emergency stop is reset), when a fault is present, or
  when the emergency stop is latched. Joints a move holds are checked with one
  encoder count of tolerance (``check_move``'s ``resolution``): a drive stops at a
  count, which may lie a fraction of a count beyond a limit.
- A command inside the limits ends inside them (or within one count of them).
- Homing retracts the needle first, as its own interlocked step, before any probe
  or positioner joint moves.
- After a fault or an emergency stop the robot never resumes motion by itself.
- A move or homing has arrived only when the controller says done for *that* command
  and the encoders read its target within their resolution (DESIGN.md §9); it is never
  assumed. A caller that started it with ``wait=False`` polls :meth:`RobotDriver.is_moving`
  and, once it is False, calls :meth:`RobotDriver.wait`, which returns only if the move
  arrived and otherwise raises the cause (the ADS driver's next
  :meth:`RobotDriver.move_joints` also raises it if nobody asked). Readings are checked before they are believed
  (:func:`trusbot.safety.check_reading`); an unknown needle position counts as inserted
  (:func:`trusbot.safety.needle_inserted`).
- Every detected fault stops motion first (STOP), then latches (:attr:`RobotDriver.fault`)
  and raises; a timeout comes from :class:`MotionBounds`, never from the controller.

What the methods raise, besides refusals (:class:`~trusbot.errors.JointLimitError`,
:class:`~trusbot.errors.InterlockError`): :class:`~trusbot.errors.MoveNotArrivedError`
(stopped on the way: the machine's panel, another client's STOP, :meth:`RobotDriver.stop`
from another thread; not a fault), :class:`~trusbot.errors.EmergencyStopError`,
:class:`~trusbot.errors.HardwareFault` and its :class:`~trusbot.errors.ReadingFault`
(latched: :meth:`RobotDriver.reset` and :meth:`RobotDriver.home` before moving),
:class:`~trusbot.errors.DriverTimeoutError` (no acknowledgement, no end within the
bound; latched), :class:`~trusbot.errors.DriverLinkError` (a link lost; the ADS driver
reconnects by itself, the fault stays latched) and
:class:`~trusbot.errors.PlcUnreachableError` (never reached, when opened).
:meth:`RobotDriver.is_moving` and :attr:`RobotDriver.fault` never raise for a fault (they
latch it); only a lost link raises from :meth:`RobotDriver.is_moving`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from ..errors import ConfigError

if TYPE_CHECKING:  # the interface sits below params in the layers; only its type is named
    from ..params import RobotGeometry

__all__ = ["RobotDriver", "MotionBounds", "AXIS_SPEEDS"]

#: The axes' configured speeds, rad/s or mm/s, JOINT_NAMES order: what the robot's drives are
#: set to (and the twin's, :class:`trusbot.twin.robot.DriveConfig`).
AXIS_SPEEDS = (0.5, 10.0, 0.8, 0.8, 0.8, 0.8, 3.0, 5.0)


@dataclass(frozen=True)
class MotionBounds:
    """How long a move or a homing may take at most: trusbot's own bound, never the PLC's word.

    A move of ``Δq`` (8,) takes ``max_k |Δq_k| / speed_k`` at the axes' configured speeds;
    the bound is that times ``factor`` plus ``margin_s``. Homing (needle alone, then the rest,
    each to its switch and back to home) is bounded by each group's slowest axis crossing its
    whole travel twice (a disc: a turn; a serial joint: its limits' range), summed, times
    ``factor`` plus ``margin_s``.

    Attributes
    ----------
    speeds : tuple of 8 float
        rad/s or mm/s, > 0 (the slowest the drives are configured to move).
    factor : float
        Slack on the duration, >= 1.
    margin_s : float
        Added, s (start-up latency of the drives and the PLC).
    """

    speeds: tuple[float, ...] = AXIS_SPEEDS
    factor: float = 1.5
    margin_s: float = 2.0

    def __post_init__(self) -> None:
        if len(self.speeds) != 8 or not all(math.isfinite(v) and v > 0 for v in self.speeds):
            raise ConfigError(f"MotionBounds.speeds {self.speeds} needs 8 finite speeds > 0 (rad/s, mm/s)")
        if not (math.isfinite(self.factor) and self.factor >= 1.0):
            raise ConfigError(f"MotionBounds.factor = {self.factor} must be a finite number >= 1")
        if not (math.isfinite(self.margin_s) and self.margin_s >= 0.0):
            raise ConfigError(f"MotionBounds.margin_s = {self.margin_s} s must be finite and >= 0")

    def move_s(self, start: np.ndarray, target: np.ndarray) -> float:
        """The longest a move from ``start`` to ``target`` (8,) may take, s.

        Parameters
        ----------
        start, target : array_like, 8 values
            Joints in ``JOINT_NAMES`` order, rad and mm (any shape of 8 elements).

        Returns
        -------
        float
            ``factor`` · max_k |target_k − start_k| / speed_k + ``margin_s``, s: the
            slowest axis decides (a synchronised move).

        Examples
        --------
        >>> round(MotionBounds().move_s(np.zeros(8), np.r_[np.zeros(7), 50.0]), 6)  # 10 s at 5 mm/s
        17.0
        """
        travel = np.abs(np.asarray(target, float).reshape(8) - np.asarray(start, float).reshape(8))
        return self.factor * float(np.max(travel / np.asarray(self.speeds))) + self.margin_s

    def homing_s(self, geometry: RobotGeometry) -> float:
        """The longest homing may take, s: the needle alone, then the other seven axes.

        Parameters
        ----------
        geometry : RobotGeometry
            Its serial joints' limits give their travel (rad, mm); a disc's travel is one turn.

        Returns
        -------
        float
            ``factor`` · (t_needle + max of the other seven t_k) + ``margin_s``, s, with
            t_k = 2 · travel_k / speed_k (to the switch and back).
        """
        spans = np.array([np.ptp(geometry.probe.rotation_limits_rad), np.ptp(geometry.probe.translation_limits_mm),
                          *(2 * math.pi,) * 4, np.ptp(geometry.needle.rotation_limits_rad),
                          np.ptp(geometry.needle.insertion_limits_mm)])
        crossing = 2.0 * spans / np.asarray(self.speeds)
        return self.factor * float(crossing[7] + crossing[:7].max()) + self.margin_s


@runtime_checkable
class RobotDriver(Protocol):
    """What trusbot needs of a robot.

    Attributes
    ----------
    geometry : RobotGeometry
        The designed geometry whose joint limits the driver enforces.
    homed : bool
        Whether every joint has found its home since the last reset.
    estop_latched : bool
        Whether an emergency stop is latched (moves refused until :meth:`reset`).
    fault : str or None
        The present drive or link fault, in words; ``None`` when there is none.
    """

    @property
    def geometry(self) -> RobotGeometry:
        """The designed geometry whose joint limits the driver enforces."""

    @property
    def homed(self) -> bool:
        """Whether every joint has found its home since the last reset."""

    @property
    def estop_latched(self) -> bool:
        """Whether an emergency stop is latched (moves refused until :meth:`reset`)."""

    @property
    def fault(self) -> str | None:
        """The present drive or link fault, in words; ``None`` when there is none."""

    def home(self, *, wait: bool = True) -> None:
        """Home all eight joints on their switches (needle first, retracting it).

        The needle insertion homes first, alone (a retraction); only then do the
        probe, positioner and needle-rotation joints move. With ``wait`` the call
        returns when homing has ended; without, it returns once homing has started:
        :meth:`is_moving` is True until it ends, :attr:`homed` becomes True when it
        succeeds, and :attr:`fault` names a failure. :meth:`stop` and
        :meth:`emergency_stop` abort homing (the robot is then not homed).

        Raises :class:`~trusbot.errors.EmergencyStopError` when latched and
        :class:`~trusbot.errors.HardwareFault` when a fault is present or (waiting)
        a switch never trips or a drive faults; the robot is then not homed.

        Parameters
        ----------
        wait : bool
            Return when homing has ended (True) or once it has started (False).
        """

    def move_joints(self, target: np.ndarray, *, wait: bool = True) -> float:
        """Start a synchronised move to ``target`` (8,); return its expected duration, s.

        With ``wait`` the call returns only when the move has arrived: the controller says
        done for this move's command and the encoders read ``target`` within their
        resolution. Anything else raises and never returns as if it had arrived: a stop on
        the way (the machine's panel, another client's STOP, :meth:`stop` from another
        thread: :class:`~trusbot.errors.MoveNotArrivedError`), an emergency stop
        (:class:`~trusbot.errors.EmergencyStopError`), a fault or a reading that cannot be
        believed (:class:`~trusbot.errors.HardwareFault`,
        :class:`~trusbot.errors.ReadingFault`), a lost link
        (:class:`~trusbot.errors.DriverLinkError`), no acknowledgement or no end within
        trusbot's own bound (:class:`~trusbot.errors.DriverTimeoutError`, after a STOP).
        Raises :class:`~trusbot.errors.JointLimitError`, :class:`~trusbot.errors.InterlockError`
        (and its subclasses) and moves nothing when a rule refuses, or when the previous
        move ended without arriving and nobody called :meth:`wait` to hear why.

        Parameters
        ----------
        target : array_like, shape (8,)
            Joints in ``JOINT_NAMES`` order, rad and mm, checked by
            :func:`~trusbot.safety.check_move` before anything is sent.
        wait : bool
            Return when the move has arrived (True) or once it has started (False).

        Returns
        -------
        float
            The move's expected duration, s, as the driver's controller predicts it (the
            PLC's ``fExpectedDurationS``, the twin's own motion law): information, never the
            bound the driver enforces (:class:`MotionBounds`).
        """

    def read_joints(self) -> np.ndarray:
        """Present joint values from the encoders, shape (8,), rad and mm.

        Returns
        -------
        ndarray, shape (8,)
            ``JOINT_NAMES`` order, rad and mm; checked
            (:func:`~trusbot.safety.check_reading`) before it is returned.
        """

    def is_moving(self) -> bool:
        """Whether a move or homing is under way: its command has not ended (whatever a
        late ``bMoving`` says) or an axis moves. When it turns False, :meth:`wait` says
        whether the move arrived.

        Returns
        -------
        bool
            True while the command runs or an axis moves.
        """

    def wait(self, timeout_s: float | None = None) -> None:
        """Block until the present (or last) move has ended; return only if it arrived.

        Returns at once when no move is under way and the last one arrived (or was
        stopped by this driver's :meth:`stop`, which its caller knows of). Raises as
        :meth:`move_joints` with ``wait`` does when the move ended any other way, and
        :class:`~trusbot.errors.DriverTimeoutError` (after a STOP) when it has not ended
        after ``timeout_s`` (None: the driver's own bound from the move's length and the
        axes' speeds, :class:`MotionBounds`; never a duration the controller sends).

        Parameters
        ----------
        timeout_s : float or None
            The longest to wait, s; None: the driver's :class:`MotionBounds`.
        """

    def stop(self) -> None:
        """Stop where the robot is now (controlled stop; new moves allowed)."""

    def emergency_stop(self) -> None:
        """Stop at once and latch: every move is refused until :meth:`reset`."""

    def reset(self) -> None:
        """Clear a latched emergency stop and faults; the robot must be homed again.

        Only a needle retraction may move before the next :meth:`home`.
        """

    def close(self) -> None:
        """Release the connection (stops motion first where a link is involved)."""
