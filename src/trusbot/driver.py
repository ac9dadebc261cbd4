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
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # the interface sits below params in the layers; only its type is named
    from .params import RobotGeometry

__all__ = ["RobotDriver"]


@runtime_checkable
class RobotDriver(Protocol):
    """What trusbot needs of a robot."""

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
        """

    def move_joints(self, target: np.ndarray, *, wait: bool = True) -> float:
        """Start a synchronised move to ``target`` (8,); return its expected duration, s.

        With ``wait`` the call returns when the move has reached ``target``; a move
        stopped on the way (from another thread) raises
        :class:`~trusbot.errors.EmergencyStopError` or :class:`~trusbot.errors.DriverError`,
        never returns as if it had arrived. Raises
        :class:`~trusbot.errors.JointLimitError`, :class:`~trusbot.errors.InterlockError`
        (and its subclasses) and moves nothing when a rule refuses.
        """

    def read_joints(self) -> np.ndarray:
        """Present joint values from the encoders, shape (8,), rad and mm."""

    def is_moving(self) -> bool:
        """Whether a move is under way."""

    def wait(self, timeout_s: float | None = None) -> None:
        """Block until the present move has ended (at once when none is under way).

        Raises :class:`~trusbot.errors.DriverTimeoutError` after ``timeout_s``
        (None: the move's expected duration plus a margin the driver chooses) and
        :class:`~trusbot.errors.HardwareFault` when the move ends in a fault.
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
