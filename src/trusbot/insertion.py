"""Executing a planned insertion on any robot driver, in the one safe order (DESIGN.md §9).

:func:`trusbot.safety.insertion_steps` says which moves (retract the needle, align probe and
positioner with it out, insert); :func:`execute_insertion` makes them on a
:class:`~trusbot.drivers.robot_driver.RobotDriver`, the insert holding the joints where the alignment left
them. The demo uses it, and so can a script driving the real robot. :func:`retract_needle` is
the one needle retraction every protocol, experiment and report commands.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .drivers.robot_driver import RobotDriver
from .errors import HardwareFault, TrusbotError
from .safety import insert_holding, insertion_steps, needle_inserted, retracted

__all__ = ["execute_insertion", "retract_needle"]


def retract_needle(driver: RobotDriver) -> float:
    """Retract the needle to 0 mm as its own move, every other joint held where it reads.

    The one command of a retraction (DESIGN.md §9: retract first, as its own step). The move
    waits until the driver says it arrived; the encoders are then read again, and a needle that
    still counts as inserted (:func:`~trusbot.safety.needle_inserted`) is a fault: the robot is
    stopped first, then it is raised.

    Parameters
    ----------
    driver : RobotDriver

    Returns
    -------
    float
        The move's duration, s, as the driver reports it.

    Raises
    ------
    HardwareFault
        The driver reported arrival but the needle reads inserted (names the reading, mm).
    InterlockError, EmergencyStopError, DriverError
        As the driver's :meth:`~trusbot.drivers.robot_driver.RobotDriver.move_joints`.
    """
    seconds = driver.move_joints(retracted(driver.read_joints()))
    q = driver.read_joints()
    if needle_inserted(q):
        try:
            driver.stop()
        except TrusbotError as exc:  # the stop could not be sent: the fault is still what to explain
            raise HardwareFault(f"{_still_in(q)}; the stop failed: {exc}") from exc
        raise HardwareFault(f"{_still_in(q)}; robot stopped")
    return seconds


def _still_in(q: np.ndarray) -> str:
    """Why a retraction reported arrived is a fault: the needle reads inserted."""
    return (f"the needle was retracted to 0 mm and the driver reported it arrived, but the encoders read "
            f"{q[7]} mm: it counts as inserted")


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
    JointLimitError, InterlockError, EmergencyStopError
        As the driver's :meth:`~trusbot.drivers.robot_driver.RobotDriver.move_joints`.
    HardwareFault
        As the driver's, or the retraction reported done with the needle still reading inserted
        (:func:`retract_needle`: the robot is stopped, nothing after it is attempted).
    """
    seconds: dict[str, float] = {}
    for name, q in insertion_steps(driver.read_joints(), target):
        if name == "insert":
            q = insert_holding(driver.read_joints(), q)
        if on_step is not None:
            on_step(name, q)
        # the needle comes out through the one retraction, which checks that it is out before the align
        seconds[name] = retract_needle(driver) if name == "retract" else driver.move_joints(q)
    return seconds
