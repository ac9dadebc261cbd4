"""Homing interlocks, the power-up pose, encoder quantisation at the limits, the twin's clocks."""

import math
import time

import numpy as np
import pytest

from trusbot import Calibration, InterlockError, StageErrors
from trusbot.errors import ConfigError, DriverTimeoutError, HardwareFault
from trusbot.kinematics.robot import check_joint_limits
from trusbot.kinematics.stage_fk import singularity_margin_rad
from trusbot.params import STAGE_JOINTS
from trusbot.safety import INSERTED_TOLERANCE_MM
from trusbot.twin import OpticalTracker, VirtualRobot


def robot_at(seed=0, **kw):
    return VirtualRobot(scenario="ideal", tracker=OpticalTracker(sigma_mm=0.0), rng=seed, **kw)


def inserted_far_from_home(robot, insertion=65.0):
    """The issue's case: probe translated 50 mm, positioner turned, needle 65 mm in."""
    robot.home()
    q = robot.read_joints()
    q[1] = 50.0
    q[2:6] += 0.2
    robot.move_joints(q)
    q = robot.read_joints()
    q[7] = insertion
    robot.move_joints(q)
    return robot.read_joints()


def trace(robot, dt=0.005, limit_s=120.0):
    """Joint readings every ``dt`` simulated seconds until the robot stops."""
    out = [robot.read_joints()]
    t = 0.0
    while robot.is_moving() and t < limit_s:
        robot.advance(dt)
        t += dt
        out.append(robot.read_joints())
    return np.array(out)


def assert_no_positioner_motion_while_inserted(readings):
    for a, b in zip(readings[:-1], readings[1:]):
        if max(a[7], b[7]) > INSERTED_TOLERANCE_MM:
            np.testing.assert_array_equal(a[:6], b[:6], err_msg=f"moved with the needle at {a[7]:.3f} mm")


def test_homing_retracts_the_needle_alone_first():
    robot = robot_at()
    before = inserted_far_from_home(robot)
    robot.home(wait=False)
    assert robot.is_moving() and not robot.homed
    readings = trace(robot)
    assert_no_positioner_motion_while_inserted(readings)
    first_change = next(b - a for a, b in zip(readings[:-1], readings[1:]) if np.any(b != a))
    assert first_change[7] < 0 and np.all(first_change[:7] == 0)       # the needle retracts first
    assert robot.homed and not robot.is_moving()
    np.testing.assert_allclose(robot.read_joints(), robot.drive.home_joints(), atol=robot.drive.disc_rad_per_count)
    assert before[1] == pytest.approx(50.0)


def test_homing_after_emergency_stop_and_reset_retracts_first():
    robot = robot_at(1)
    inserted_far_from_home(robot)
    robot.emergency_stop()
    robot.reset()
    robot.home(wait=False)
    assert_no_positioner_motion_while_inserted(trace(robot))
    assert robot.homed


def test_homing_visits_every_switch():
    robot = robot_at(2)
    robot.home(wait=False)
    readings = trace(robot)
    switch = robot.drive.switch_joints()
    res = robot.drive.resolution()
    for i in range(8):
        assert np.any(np.abs(readings[:, i] - switch[i]) <= res[i]), f"joint {i} never reached its switch"


def test_after_reset_only_a_needle_retraction_may_move_before_homing():
    robot = robot_at(3)
    inserted_far_from_home(robot, insertion=40.0)
    robot.emergency_stop()
    robot.reset()
    q = robot.read_joints()
    moved = q.copy()
    moved[2] += 0.01
    with pytest.raises(InterlockError, match="not homed.*theta_t1_rad would move"):
        robot.move_joints(moved)
    deeper = q.copy()
    deeper[7] += 5.0
    with pytest.raises(InterlockError, match="not homed.*needle would advance"):
        robot.move_joints(deeper)
    out = q.copy()
    out[7] = 0.0
    robot.move_joints(out)
    assert robot.read_joints()[7] == 0.0 and not robot.homed
    np.testing.assert_array_equal(robot.read_joints()[:7], q[:7])


def test_a_switch_that_never_trips_ends_homing_in_a_fault():
    robot = robot_at(4)
    robot.break_switch("probe_translation_mm")
    with pytest.raises(HardwareFault, match="probe_translation_mm switch never tripped"):
        robot.home()
    assert not robot.homed and robot.fault is not None
    with pytest.raises(HardwareFault):
        robot.move_joints(robot.read_joints())


def test_stop_during_homing_leaves_the_robot_not_homed():
    robot = robot_at(5)
    robot.home(wait=False)
    robot.advance(0.05)
    robot.stop()
    assert not robot.is_moving() and not robot.homed
    with pytest.raises(InterlockError, match="not homed"):
        robot.move_joints(robot.drive.home_joints())


@pytest.mark.parametrize("truth", [None, Calibration(top=StageErrors(dr=2.0, dd1=-1.5))],
                         ids=["table5", "singular-below-50deg"])
def test_power_up_pose_is_physically_possible_for_every_seed(truth):
    for seed in range(200):
        robot = VirtualRobot(truth=truth, scenario="ideal", rng=seed)
        q = robot.read_joints()
        check_joint_limits(q, robot.geometry)
        for name, idx in STAGE_JOINTS.items():
            margin = singularity_margin_rad(q[idx], robot.geometry.stage(name), robot.true_calibration.stage(name))
            assert margin >= 0, f"seed {seed}: {name} stage beyond its true singular Δ"


def test_commands_at_the_delta_limits_end_inside_them():
    """Δ commanded exactly at 30° or 50°: the encoders end inside, and holding still works."""
    robot = robot_at(6)
    robot.home()
    rng = np.random.default_rng(0)
    lo, hi = robot.geometry.top.delta_limits_rad
    for _ in range(2000):
        q = robot.read_joints()
        for i1, i2 in STAGE_JOINTS.values():
            q[i1] = rng.uniform(0.9, 1.5)
            q[i2] = q[i1] + (lo if rng.random() < 0.5 else hi)
        robot.move_joints(q)
        now = robot.read_joints()
        check_joint_limits(now, robot.geometry)
        robot.move_joints(now)  # holding still is never refused


def test_wall_clock_moves_take_wall_time_and_wait_blocks_until_done():
    from trusbot.twin import WallClock
    clock = WallClock(speed=50.0)
    robot = robot_at(7, clock=clock)
    robot.home()
    assert robot.homed
    clock.speed = 5.0
    q = robot.read_joints()
    q[2] += 2.0
    q[3] += 2.0
    t0 = time.monotonic()
    duration = robot.move_joints(q, wait=False)  # 0.5 s of wall time (at 50x and 0.4 rad: 10 ms, which
    assert robot.is_moving()                     # a loaded machine could let end before this line)
    robot.wait()
    elapsed = time.monotonic() - t0
    assert not robot.is_moving()
    assert elapsed >= duration / 5.0 * 0.9
    np.testing.assert_allclose(robot.read_joints()[2:4], q[2:4], atol=robot.drive.disc_rad_per_count)


def test_wall_clock_wait_times_out_and_cannot_be_advanced():
    from trusbot.twin import WallClock
    robot = robot_at(8, clock=WallClock(speed=0.1))
    robot.home(wait=False)  # 10 s of wall time: it cannot end before the 0.05-s wait, however loaded
    with pytest.raises(DriverTimeoutError, match="did not end within 0.050 s"):
        robot.wait(timeout_s=0.05)
    robot.stop()
    with pytest.raises(ConfigError, match="wall clock"):
        robot.advance(1.0)


def test_wall_clock_speed_change_keeps_time_continuous():
    from trusbot.twin import WallClock
    clock = WallClock(speed=1000.0)
    before = clock.now()
    clock.speed = 1.0
    assert clock.now() >= before
    with pytest.raises(ConfigError, match="positive"):
        clock.speed = math.nan


@pytest.mark.parametrize("interrupt, error", [("emergency_stop", "EmergencyStopError"), ("stop", "DriverError")])
def test_a_waited_move_stopped_from_another_thread_raises_instead_of_returning(interrupt, error):
    import threading

    from trusbot import errors
    from trusbot.twin import WallClock
    clock = WallClock(speed=50.0)
    robot = robot_at(9, clock=clock)
    robot.home()
    clock.speed = 1.0
    q = robot.read_joints()
    q[1] += 20.0                                   # 2 s of wall time at 10 mm/s: the 0.1-s timer stops it
    timer = threading.Timer(0.1, getattr(robot, interrupt))
    timer.start()
    with pytest.raises(getattr(errors, error), match="before its target"):
        robot.move_joints(q)
    timer.join()
    assert not robot.is_moving() and robot.read_joints()[1] < q[1]


def test_waited_homing_stopped_from_another_thread_raises():
    import threading

    from trusbot.errors import DriverError
    from trusbot.twin import WallClock
    robot = robot_at(10, clock=WallClock(speed=0.2))  # 5 s of homing: the 0.1-s timer stops it
    timer = threading.Timer(0.1, robot.stop)
    timer.start()
    with pytest.raises(DriverError, match="homing was stopped"):
        robot.home()
    timer.join()
    assert not robot.homed


def test_random_plans_at_the_delta_limit_run_their_whole_insertion_sequence():
    """Plans whose Δ lies within a count of 50° (on the ρ > 0 branch): retract, align, insert all pass."""
    from trusbot.kinematics.stage_fk import stage_fk
    from trusbot.planning import plan
    from trusbot.safety import insert_holding, insertion_steps
    robot = robot_at(11)
    robot.home()
    q = robot.read_joints()
    q[2:6] = [0.3, 0.3 + math.radians(49.0)] * 2
    robot.move_joints(q)
    rng = np.random.default_rng(1)
    hi = robot.geometry.top.delta_limits_rad[1]
    res = robot.drive.disc_rad_per_count
    near = 0
    for _ in range(300):
        theta1 = rng.uniform(-0.2, 0.8)
        xy = stage_fk(np.array([theta1, theta1 + hi - rng.uniform(0, res)]), robot.geometry.top)
        p = plan([xy[0], xy[1], rng.uniform(-215.0, -185.0)], current=robot.read_joints())
        near += hi - (p.joints[3] - p.joints[2]) < res
        for step, target in insertion_steps(robot.read_joints(), p.joints):
            if step == "insert":
                target = insert_holding(robot.read_joints(), target)
            robot.move_joints(target)
        check_joint_limits(robot.read_joints(), robot.geometry)
        assert robot.read_joints()[7] == pytest.approx(p.joints[7], abs=robot.drive.linear_mm_per_count)
    assert near == 300
