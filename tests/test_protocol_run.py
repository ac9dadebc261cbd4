"""Running a protocol on any driver: the one ready step, the approach, the assembly pairs."""

import numpy as np
import pytest

from trusbot.errors import ConfigError
from trusbot.insertion import execute_insertion
from trusbot.kinematics.stage_fk import stage_fk
from trusbot.params import RobotGeometry
from trusbot.planning import plan
from trusbot.protocol_run import make_ready, visit_assembly_poses, visit_stage_poses
from trusbot.protocols import assembly_protocol, single_stage_protocol
from trusbot.twin import VirtualRobot


class Recorder:
    """A driver that arrives exactly where it is sent and records every move."""

    geometry = RobotGeometry()

    def __init__(self, q) -> None:
        self.q, self.moves = np.asarray(q, float).copy(), []

    def read_joints(self):
        return self.q.copy()

    def move_joints(self, target, *, wait=True):
        self.moves.append(np.asarray(target, float).copy())
        self.q = self.moves[-1].copy()
        return 0.0


def test_make_ready_homes_and_takes_the_needle_out():
    robot = VirtualRobot(rng=1)
    q = make_ready(robot)
    assert robot.homed and q[7] == 0.0
    inserted = plan([4.0, -3.0, -190.0], current=q).joints
    execute_insertion(robot, inserted)
    before = robot.read_joints()
    assert before[7] > 10.0
    q = make_ready(robot)
    assert q[7] == 0.0
    np.testing.assert_allclose(q[:7], before[:7], atol=1e-12)  # a retraction: nothing else moved


def test_make_ready_refuses_a_latched_stop_unless_asked_to_reset():
    robot = VirtualRobot(rng=1)
    robot.home()
    robot.emergency_stop()
    with pytest.raises(ConfigError, match="latched emergency stop: clear the cause, then press reset"):
        make_ready(robot, how="press reset")
    assert robot.estop_latched
    make_ready(robot, reset=True)
    assert robot.homed and not robot.estop_latched


def test_make_ready_does_not_home_when_it_may_not():
    robot = VirtualRobot(rng=1)
    with pytest.raises(ConfigError, match="not homed"):
        make_ready(robot, may_home=False)
    assert not robot.homed
    make_ready(robot, may_home=False, reset=True)
    assert robot.homed


def test_stage_poses_are_approached_from_below_on_both_discs():
    protocol = single_stage_protocol(traces=2, points=3, repetitions=1)
    commanded = protocol.commanded_joints()
    hold = np.array([0.1, 20.0, 1.0, 1.6, 1.1, 1.7, 0.2, 0.0])
    driver = Recorder(hold)
    seen = list(visit_stage_poses(driver, "bottom", commanded, hold, approach_rad=0.05, start=2))
    assert seen == list(range(2, len(protocol)))
    assert len(driver.moves) == 2 * len(seen)
    for k, i in enumerate(seen):
        approach, pose = driver.moves[2 * k], driver.moves[2 * k + 1]
        np.testing.assert_array_equal(pose[4:6], commanded[i])
        np.testing.assert_allclose(approach[4:6], commanded[i] - 0.05, atol=1e-15)
        for q in (approach, pose):
            np.testing.assert_array_equal(np.delete(q, [4, 5]), np.delete(hold, [4, 5]))
    assert hold[4] == 1.1  # the joints to hold are not changed
    straight = Recorder(hold)
    list(visit_stage_poses(straight, "top", commanded, hold))
    assert len(straight.moves) == len(protocol)


def test_assembly_pairs_put_each_stage_on_its_target():
    protocol = assembly_protocol()
    hold = np.array([0.0, 0.0, 1.2, 1.9, 1.2, 1.9, 0.0, 0.0])
    driver = Recorder(hold)
    seen = list(visit_assembly_poses(driver, protocol, hold, start=len(protocol) - 5))
    assert seen == list(range(len(protocol) - 5, len(protocol)))
    g = RobotGeometry()
    for q, i in zip(driver.moves, seen):
        # checked by the forward kinematics, not by the IK that made them
        np.testing.assert_allclose(stage_fk(q[2:4], g.top), protocol.top_points[i], atol=1e-9)
        np.testing.assert_allclose(stage_fk(q[4:6], g.bottom), protocol.bottom_points[i], atol=1e-9)
        assert np.all(q[[0, 1, 6, 7]] == 0.0)
