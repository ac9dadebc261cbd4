"""Executing a planned insertion on any robot driver, in the one safe order (DESIGN.md §9).

:func:`trusbot.safety.insertion_steps` says which moves (retract the needle, align probe and
positioner with it out, insert); :func:`execute_insertion` makes them on a
:class:`~trusbot.driver.RobotDriver`, the insert holding the joints where the alignment left
them. The demo uses it, and so can a script driving the real robot.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .driver import RobotDriver
from .safety import insert_holding, insertion_steps

__all__ = ["execute_insertion"]


def execute_insertion(driver: RobotDriver, target: np.ndarray, *,
                      on_step: Callable[[str, np.ndarray], None] | None = None) -> dict[str, float]:
    """Move ``driver`` to the planned joints ``target`` (8,): retract, align, insert.

    Each move waits until done; the driver refuses (raises) a move that breaks a rule, and
    nothing after it is attempted.

    Parameters
    ----------
    driver : RobotDriver
    target : array_like, shape (8,), rad and mm
        Planned joints (:attr:`trusbot.planning.Plan.joints`).
    on_step : callable, optional
        ``on_step(name, joints)`` just before each move is commanded.

    Returns
    -------
    dict of str to float
        Duration of each move (``"retract"``, ``"align"``, ``"insert"``), s, as the driver
        reports it.

    Raises
    ------
    JointLimitError, InterlockError, HardwareFault, EmergencyStopError
        As the driver's :meth:`~trusbot.driver.RobotDriver.move_joints`.
    """
    seconds: dict[str, float] = {}
    for name, q in insertion_steps(driver.read_joints(), target):
        if name == "insert":
            q = insert_holding(driver.read_joints(), q)
        if on_step is not None:
            on_step(name, q)
        seconds[name] = driver.move_joints(q)
    return seconds
