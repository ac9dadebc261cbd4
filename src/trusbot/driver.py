"""The driver interface between trusbot and a robot: the twin, or hardware later.

A driver owns the joint state and enforces :func:`trusbot.safety.check_move` on
every command. Positions are the eight joints of :data:`trusbot.params.JOINT_NAMES`.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["RobotDriver"]


@runtime_checkable
class RobotDriver(Protocol):
    """What trusbot needs of a robot."""

    def home(self) -> None:
        """Find every joint's home (switch + configured offset); required before moves."""

    def move_joints(self, target: np.ndarray, *, wait: bool = True) -> float:
        """Start a synchronised move to ``target`` (8,); return its duration in s.

        With ``wait`` the call returns when the move has ended. Raises
        :class:`~trusbot.errors.JointLimitError` or :class:`~trusbot.errors.InterlockError`
        and moves nothing when a rule refuses.
        """

    def read_joints(self) -> np.ndarray:
        """Present joint values from the encoders, shape (8,)."""

    def is_moving(self) -> bool:
        """Whether a move is under way."""

    def stop(self) -> None:
        """Stop where the robot is now (controlled stop; new moves allowed)."""

    def emergency_stop(self) -> None:
        """Stop at once and latch: every move is refused until :meth:`reset` and :meth:`home`."""

    def reset(self) -> None:
        """Clear a latched emergency stop (the robot must then be homed again)."""
