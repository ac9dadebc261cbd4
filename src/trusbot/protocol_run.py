"""Running a measurement protocol on any robot driver: the one ready step and the one way to a pose.

:mod:`trusbot.protocols` says which poses an experiment visits; this module moves a
:class:`~trusbot.drivers.robot_driver.RobotDriver` to them. The twin's experiments
(:mod:`trusbot.twin.experiments`) and the collection on a real robot (:mod:`trusbot.collect`)
both call it, each measuring with its own tracker at the poses it yields: the twin is a driver
and a tracker like any other.

- :func:`make_ready`: homed, no fault, the needle retracted (:func:`~trusbot.insertion.retract_needle`).
- :func:`visit_stage_poses`: each commanded stage pose, with the protocol's unidirectional approach.
- :func:`visit_assembly_poses`: each (top, bottom) pair of an assembly protocol, by the ρ < 0 IK.
"""

from __future__ import annotations

from typing import Iterator

import numpy as np

from .drivers.robot_driver import RobotDriver
from .errors import ConfigError
from .insertion import retract_needle
from .kinematics.stage_ik import stage_ik
from .params import STAGE_JOINTS, Calibration, RobotGeometry
from .protocols import AssemblyProtocol
from .safety import needle_inserted

__all__ = ["make_ready", "visit_stage_poses", "visit_assembly_poses"]


def make_ready(driver: RobotDriver, *, reset: bool = False, may_home: bool = True,
               how: str = "reset the robot (reset=True resets and homes it)") -> np.ndarray:
    """A homed robot with the needle retracted, ready to run a protocol; its joints (8,).

    A robot that reports a fault or a latched emergency stop is refused unless ``reset`` (then it
    is reset and homed); one that is not homed is homed, unless ``may_home`` is False and not
    ``reset`` (a resumed collection: the robot may have stopped in a fault). A needle that counts
    as inserted is then retracted as its own move.

    Parameters
    ----------
    driver : RobotDriver
    reset : bool
        Clear a fault or an emergency stop (and home).
    may_home : bool
        Home a robot that is not homed without being asked to ``reset``.
    how : str
        What the operator does to clear a refusal, in the refusal's words.

    Returns
    -------
    ndarray, shape (8,)
        The joints the encoders read, rad and mm.

    Raises
    ------
    ConfigError
        A fault, a latched emergency stop or an unhomed robot without ``reset`` (or ``may_home``).
    """
    if driver.fault is not None or driver.estop_latched:
        if not reset:
            raise ConfigError(f"the robot reports {driver.fault or 'a latched emergency stop'}: "
                              f"clear the cause, then {how}")
        driver.reset()
        driver.home()
    elif not driver.homed:
        if not (may_home or reset):
            raise ConfigError("the robot is not homed: a resumed collection does not home it by itself "
                              f"(it may have stopped in a fault); check it, then {how}")
        driver.home()
    if needle_inserted(driver.read_joints()):
        retract_needle(driver)
    return driver.read_joints()


def visit_stage_poses(driver: RobotDriver, stage: str, commanded: np.ndarray, q: np.ndarray, *,
                      approach_rad: float = 0.0, start: int = 0) -> Iterator[int]:
    """Move one stage to each commanded pose in turn; yield the pose's index once it has arrived.

    The other joints hold ``q``'s values. With ``approach_rad`` > 0 each pose is approached from
    both discs that much lower (same Δ) first, so every pose is reached turning forwards.

    Parameters
    ----------
    driver : RobotDriver
    stage : str
        ``"top"`` or ``"bottom"``.
    commanded : ndarray, shape (M, 2), rad
        Stage joints (θ1, θ2) per pose (:meth:`trusbot.protocols.StageProtocol.commanded_joints`).
    q : ndarray, shape (8,)
        Joints to hold, rad and mm (from :func:`make_ready`); not changed.
    approach_rad : float
        Unidirectional approach, rad (:attr:`trusbot.protocols.StageProtocol.approach_rad`).
    start : int
        First pose to visit (a resumed collection).

    Yields
    ------
    int
        Index of the pose the robot is at.
    """
    idx = STAGE_JOINTS[stage]
    q = np.array(q, float)
    for i in range(start, len(commanded)):
        if approach_rad > 0:
            q[idx] = commanded[i] - approach_rad
            driver.move_joints(q)
        q[idx] = commanded[i]  # θ1 in [−π, π): the discs turn back rather than wind up
        driver.move_joints(q)
        yield i


def visit_assembly_poses(driver: RobotDriver, protocol: AssemblyProtocol, q: np.ndarray, *,
                         geometry: RobotGeometry | None = None, command_model: Calibration | None = None,
                         start: int = 0) -> Iterator[int]:
    """Point the needle through each (top, bottom) pair in turn; yield its index once arrived.

    The targets become joints by the ρ < 0 IK of ``command_model`` (nominal by default), each from
    the joints the encoders read after the previous pose, as the paper's controller did (the ρ < 0
    branch keeps Δ away from the singular end).

    Parameters
    ----------
    driver : RobotDriver
    protocol : AssemblyProtocol
    q : ndarray, shape (8,)
        Joints at the start, rad and mm (from :func:`make_ready`); not changed.
    geometry : RobotGeometry, optional
        The model's geometry (default: the driver's).
    command_model : Calibration, optional
        The model whose IK turns targets into joints (default: nominal, no errors).
    start : int
        First pair to visit (a resumed collection).

    Yields
    ------
    int
        Index of the (top, bottom) pair the needle points through now; the caller measures it.
    """
    g = driver.geometry if geometry is None else geometry
    cal = command_model or Calibration()
    q = np.array(q, float)
    for i in range(start, len(protocol)):
        top = stage_ik(protocol.top_points[i], g.top, cal.top, branch="negative", current=q[2:4],
                       stage_name="top stage")
        bottom = stage_ik(protocol.bottom_points[i], g.bottom, cal.bottom, branch="negative",
                          current=q[4:6], stage_name="bottom stage")
        q[2:4], q[4:6] = top.joints, bottom.joints
        driver.move_joints(q)
        yield i
        q = driver.read_joints()
