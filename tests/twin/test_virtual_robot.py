import dataclasses
import math

import numpy as np
import pytest

from trusbot import Calibration, EmergencyStopError, InterlockError, JointLimitError
from trusbot.drivers.robot_driver import RobotDriver
from trusbot.kinematics import stage_end_points, stage_fk, needle_point
from trusbot.twin import (DriveConfig, HardwareFault, OpticalTracker, VirtualRobot,
                          assembly_protocol, run_assembly_protocol, run_stage_protocol,
                          single_stage_protocol)


def exact_robot(seed=0, **kw):
    return VirtualRobot(scenario="ideal", tracker=OpticalTracker(sigma_mm=0.0), rng=seed, **kw)


def test_virtual_robot_is_a_driver():
    assert isinstance(exact_robot(), RobotDriver)


@pytest.mark.parametrize("stage", ["top", "bottom"])
def test_noise_free_stage_measurements_equal_model_with_true_parameters(stage):
    robot = exact_robot()
    data = run_stage_protocol(robot, stage, single_stage_protocol())
    expected = stage_fk(data.joints, robot.geometry.stage(stage), robot.true_calibration.stage(stage))
    np.testing.assert_allclose(data.xy_mm, expected, atol=1e-10)


def test_noise_free_assembly_measurements_equal_eq4_with_true_parameters():
    robot = exact_robot()
    data = run_assembly_protocol(robot, assembly_protocol())
    t1, t2 = stage_end_points(data.joints, robot.geometry, robot.true_calibration)
    np.testing.assert_allclose(data.ins_mm, t2, atol=1e-10)
    np.testing.assert_allclose(data.tip_mm, needle_point(t1, t2, 70.0), atol=1e-10)


def test_homing_finds_home_within_one_encoder_count():
    for seed in range(20):
        robot = exact_robot(seed)
        robot.home()
        res = robot.drive.disc_rad_per_count
        np.testing.assert_allclose(robot.read_joints(), robot.drive.home_joints(), atol=res)
        true, nominal = robot.true_calibration, robot.truth
        for name in ("top", "bottom"):
            for k in ("dtheta1", "dtheta2"):
                found = getattr(true.stage(name), k) - getattr(nominal.stage(name), k)
                assert 0.0 <= found < res


def test_encoder_quantises_commands():
    robot = exact_robot()
    robot.home()
    q = robot.read_joints()
    q[2] += 1e-7
    robot.move_joints(q)
    res = robot.drive.disc_rad_per_count
    assert abs(robot.read_joints()[2] / res - round(robot.read_joints()[2] / res)) < 1e-6


def test_move_time_follows_velocity_limits_and_motion_interpolates():
    robot = exact_robot()
    robot.home()
    q0 = robot.read_joints()
    q = q0.copy()
    q[2] += 0.4
    q[3] += 0.4
    duration = robot.move_joints(q, wait=False)
    assert duration == pytest.approx(0.4 / robot.drive.velocity_limits[2], rel=1e-3)
    robot.advance(0.5 * duration)
    assert robot.is_moving()
    assert robot.read_joints()[2] == pytest.approx(q0[2] + 0.2, abs=1e-4)
    robot.stop()
    assert not robot.is_moving()
    frozen = robot.read_joints()
    robot.advance(10.0)
    np.testing.assert_array_equal(robot.read_joints(), frozen)


def test_move_before_homing_is_refused():
    robot = exact_robot()
    with pytest.raises(InterlockError, match="not homed"):
        robot.move_joints(DriveConfig().home_joints())


def _inserted(robot):
    robot.home()
    q = robot.read_joints()
    q[7] = 20.0
    robot.move_joints(q)
    return q


@pytest.mark.parametrize("joint", [0, 1, 2, 5])
def test_no_positioner_or_probe_motion_while_needle_inserted(joint):
    robot = exact_robot()
    q = _inserted(robot)
    before = robot.read_joints()
    q2 = q.copy()
    q2[joint] += 0.01
    with pytest.raises(InterlockError, match=r"needle is inserted 20.000 mm: .* may not move"):
        robot.move_joints(q2)
    np.testing.assert_array_equal(robot.read_joints(), before)


def test_retract_and_move_in_one_command_is_refused_but_retract_then_move_works():
    robot = exact_robot()
    q = _inserted(robot)
    q2 = q.copy()
    q2[7] = 0.0
    q2[2] += 0.01
    with pytest.raises(InterlockError, match="inserted"):
        robot.move_joints(q2)
    q[7] = 0.0
    robot.move_joints(q)
    robot.move_joints(q2)
    assert robot.read_joints()[2] == pytest.approx(q2[2], abs=1e-4)


def test_insert_and_move_in_one_command_is_refused():
    robot = exact_robot()
    robot.home()
    q = robot.read_joints()
    q[7] = 5.0
    q[3] += 0.01
    with pytest.raises(InterlockError, match="would be inserted 5.000 mm"):
        robot.move_joints(q)


def test_joint_limits_are_refused_not_clipped():
    robot = exact_robot()
    robot.home()
    q = robot.read_joints()
    before = q.copy()
    q[3] = q[2] + math.radians(52.0)
    with pytest.raises(JointLimitError, match=r"delta_top_rad = 52.000° .* by 2.000°"):
        robot.move_joints(q)
    np.testing.assert_array_equal(robot.read_joints(), before)


def test_emergency_stop_latches_until_reset_and_home():
    robot = exact_robot()
    robot.home()
    q = robot.read_joints()
    q[2] += 0.3
    q[3] += 0.3
    robot.move_joints(q, wait=False)
    robot.advance(0.1)
    robot.emergency_stop()
    stopped = robot.read_joints()
    robot.advance(5.0)
    np.testing.assert_array_equal(robot.read_joints(), stopped)
    with pytest.raises(EmergencyStopError, match="latched"):
        robot.move_joints(q)
    with pytest.raises(EmergencyStopError):
        robot.home()
    robot.reset()
    with pytest.raises(InterlockError, match="not homed"):
        robot.move_joints(q)
    robot.home()
    robot.move_joints(q)


def test_hardware_fault_stops_and_refuses_until_reset():
    robot = exact_robot()
    robot.home()
    robot.inject_fault("motor 3 overcurrent")
    with pytest.raises(HardwareFault, match="motor 3 overcurrent"):
        robot.move_joints(robot.read_joints())
    robot.reset()
    robot.home()
    robot.move_joints(robot.read_joints())


def test_true_calibration_defaults_to_paper_table5_plus_assumed_serial_errors():
    from trusbot.twin import SERIAL_NEEDLE_TRUTH, SERIAL_PROBE_TRUTH
    truth, paper = exact_robot().truth, Calibration.paper_table5()
    assert (truth.top, truth.bottom, truth.assembly) == (paper.top, paper.bottom, paper.assembly)
    assert truth.probe == SERIAL_PROBE_TRUTH and truth.needle == SERIAL_NEEDLE_TRUTH
    assert np.any(SERIAL_PROBE_TRUTH.as_array()) and np.any(SERIAL_NEEDLE_TRUTH.as_array())


def test_true_needle_tip_moves_by_the_true_needle_errors():
    from trusbot.params import NeedleErrors
    # only a zero offset and a scale: the tip stays on the true guide line, (1 + k)·s + ds0 beyond T2
    truth = dataclasses.replace(Calibration.paper_table5(), needle=NeedleErrors(ds0=1.5, dscale=0.01))
    robot = exact_robot(truth=truth)
    robot.home()
    q = robot.read_joints()
    q[7] = 40.0
    robot.move_joints(q)
    t1, t2 = robot.true_end_points()
    u = (t2 - t1) / np.linalg.norm(t2 - t1)
    s = robot.read_joints()[7]
    assert np.allclose(robot.true_needle_tip(), t2 + u * (1.01 * s + robot.true_calibration.needle.ds0),
                       atol=1e-12)
    assert 1.5 <= robot.true_calibration.needle.ds0 <= 1.5 + robot.drive.linear_mm_per_count
    assert np.linalg.norm(robot.measure_needle_tip() - robot.true_needle_tip()) < 0.1


def test_probe_marker_is_measured_where_the_true_probe_puts_it():
    from trusbot.params import ProbeErrors
    truth = dataclasses.replace(Calibration.paper_table5(), probe=ProbeErrors(dc_x=0.8))
    robot = exact_robot(truth=truth)
    robot.home()
    q = robot.read_joints()
    marker = np.array([25.0, 0.0, 40.0])
    # a pure axis offset shifts every probe point by (dc_x, 0, 0) from the design's
    a, s = q[0] + robot.true_calibration.probe.dalpha, q[1] + robot.true_calibration.probe.ds
    design = np.array([25.0 * np.cos(a), -45.0 + 25.0 * np.sin(a), -150.0 - s + 40.0])
    assert np.allclose(robot.true_probe_point(marker), design + [0.8, 0.0, 0.0], atol=1e-9)
    assert np.linalg.norm(robot.measure_probe(marker) - robot.true_probe_point(marker)) < 0.1


def test_unidirectional_approach_makes_backlash_the_same_at_every_pose():
    from trusbot.twin import StageProtocol, get_scenario
    from trusbot.twin.scenarios import Scenario, StageEffects
    scenario = Scenario("backlash", top=StageEffects(backlash_rad=0.01))
    joints = np.radians([[0.0, 40.0], [30.0, 72.0], [10.0, 45.0], [-20.0, 15.0]])
    for approach, expect_same in ((0.0, False), (0.03, True)):
        robot = VirtualRobot(scenario=scenario, tracker=OpticalTracker(sigma_mm=0.0), rng=2)
        data = run_stage_protocol(robot, "top", StageProtocol(stage_fk(joints), {}, joints=joints,
                                                              approach_rad=approach))
        truth = robot.true_calibration.top
        # with every disc turning forwards, the lag is −b/2 on both: an offset of the home angles
        lagged = truth.__class__(**{**truth.as_dict(), "dtheta1": truth.dtheta1 - 0.005,
                                    "dtheta2": truth.dtheta2 - 0.005})
        same = np.allclose(data.xy_mm, stage_fk(data.joints, errors=lagged), atol=1e-9)
        assert same == expect_same
    assert get_scenario("ideal").top.backlash_rad == 0.0


def test_twin_refuses_a_move_beyond_its_true_singularity():
    from trusbot import StageErrors
    truth = Calibration(top=StageErrors(dr=2.0, dd1=-1.5))  # singular Δ = 49.56° < the 50° limit
    robot = VirtualRobot(truth=truth, scenario="ideal", rng=0)
    robot.home()
    q = robot.read_joints()
    before = q.copy()
    q[3] = q[2] + np.radians(49.9)
    with pytest.raises(HardwareFault, match=r"top stage would jam: Δ = 49.90° is beyond .* 49.56°"):
        robot.move_joints(q)
    np.testing.assert_array_equal(robot.read_joints(), before)


def test_a_stage_its_load_twists_past_the_singular_delta_jams_instead_of_reading_nan():
    # true d1 2 mm short: the singular Δ lies 0.3° beyond Δ_max, so the bare stage moves there, but
    # under paper-load's load the drives' twist passes it (the twin's fixed point had no solution
    # and the tracker read NaN, which reached a calibration as data): the move is refused as a jam
    from trusbot.errors import HardwareFault
    from trusbot.params import Calibration, StageErrors
    truth = Calibration(top=StageErrors(dd1=-2.0))
    for scenario, jams in (("ideal", False), ("paper-load", True)):
        robot = VirtualRobot(truth=truth, scenario=scenario, rng=0)
        robot.home()
        q = robot.read_joints()
        q[2:4] = np.radians([-25.0, 25.0])
        if jams:
            with pytest.raises(HardwareFault, match="twist under the load"):
                robot.move_joints(q)
        else:
            robot.move_joints(q)
            assert np.all(np.isfinite(robot.measure_stage("top")))
