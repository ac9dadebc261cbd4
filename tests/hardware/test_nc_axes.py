"""The twin's drives as NC axes (sim.nc_axes), under the ST program's Tc2_MC2 blocks."""

import threading

import numpy as np
import pytest

from trusbot.sim.nc_axes import ERR_DRIVE, ERR_HOMING_SWITCH, TwinNc
from trusbot.st.tc2_mc2 import NcJob
from trusbot.twin.robot import VirtualRobot


@pytest.fixture
def nc():
    robot = VirtualRobot(rng=3)
    nc = TwinNc(robot, threading.RLock())
    for a in nc.axes:
        a.set_enable(True)
    return nc


def _move_all(nc, target, velocity=0.5):
    jobs = [NcJob("move", float(t), velocity) for t in target]
    for a, j in zip(nc.axes, jobs):
        a.submit(j)
    nc.commit()
    return jobs


def test_a_segment_that_ends_between_the_reading_and_the_check_is_done_not_aborted(nc):
    """Before: the encoders were read first and is_moving() after; a segment ending in between
    (the wall clock runs on) left positions short of the target and the move 'aborted'."""
    robot = nc.robot
    q = robot.read_joints()
    target = q.copy()
    target[2:4] += 0.2
    jobs = _move_all(nc, target)
    end = robot.next_change_s()
    robot.advance(end - robot.time_s - 1e-3)  # just before the end
    reading = robot.read_joints

    def late_read():
        value = reading()
        robot.clock.advance(0.01)  # the segment ends while the NC looks
        return value

    robot.read_joints = late_read
    nc.update()
    robot.read_joints = reading
    nc.update()
    assert [j.state for j in jobs] == ["done"] * 8
    np.testing.assert_allclose(nc.positions, target, atol=2e-5)


def test_a_search_without_its_switch_holds_its_group_and_errs(nc):
    robot = nc.robot
    robot.break_switch(4)
    q = robot.read_joints()
    jobs = [NcJob("home") for _ in range(7)]
    for a, j in zip(nc.axes[:7], jobs):
        a.submit(j)
    nc.commit()
    robot.advance(robot.next_change_s() - robot.time_s + 1e-6)
    nc.update()
    np.testing.assert_array_equal(robot.read_joints(), q)  # nothing of the group moved
    assert jobs[4].state == "error" and jobs[4].error_id == ERR_HOMING_SWITCH
    assert robot.switch_trips(4)  # an injected broken switch breaks one homing


def test_an_armed_drive_fault_strikes_half_way(nc):
    robot = nc.robot
    target = robot.read_joints()
    target[2:4] += 0.8  # 1 s at 0.8 rad/s
    nc.arm_drive_fault(2)
    jobs = _move_all(nc, target, velocity=0.8)
    robot.advance(0.4)
    nc.update()
    assert all(j.state == "busy" for j in jobs)
    robot.advance(0.2)
    nc.update()
    assert jobs[2].state == "error" and jobs[2].error_id == ERR_DRIVE and nc.axes[2].error_id == ERR_DRIVE
    assert all(j.state == "aborted" for k, j in enumerate(jobs) if k != 2)
    assert not robot.is_moving() and abs(robot.read_joints()[2] - target[2]) > 0.2
