"""The twin's axis-level fault hooks that any PLC program reads: the panel's stop, arrival on wait()."""

import numpy as np
import pytest

from trusbot.errors import MoveNotArrivedError
from trusbot.twin.robot import VirtualRobot


def _moving_twin():
    robot = VirtualRobot(rng=1)
    robot.home()
    target = robot.read_joints()
    target[2:4] += 1.0
    robot.move_joints(target, wait=False)
    robot.advance(0.5)  # of 1.25 s
    return robot, target


def test_the_panel_stop_halts_the_axes_and_sets_its_input_once():
    robot, target = _moving_twin()
    robot.panel_stop()
    q = robot.read_joints()
    assert not robot.is_moving() and robot.fault is None
    assert robot.take_panel_stop() and not robot.take_panel_stop()  # read once by the PLC
    robot.advance(2.0)
    np.testing.assert_array_equal(robot.read_joints(), q)
    assert q[2] < target[2] - 0.1


def test_wait_after_a_panel_stop_says_the_move_did_not_arrive():
    """Before: wait() returned as if the stopped move had arrived."""
    robot, target = _moving_twin()
    robot.panel_stop()
    with pytest.raises(MoveNotArrivedError, match="stopped before its target"):
        robot.wait()
    robot.wait()  # told once
    robot.move_joints(target)  # not a fault: the move is taken again
    np.testing.assert_array_equal(robot.read_joints(), robot._quantize_inside(target))


def test_wait_after_trusbots_own_stop_returns():
    robot, _ = _moving_twin()
    robot.stop()
    robot.wait()

