import math

import numpy as np
import pytest

from trusbot import Calibration, JointLimitError, RobotGeometry
from trusbot.kinematics import (check_joint_limits, joints_from_mapping, joints_to_mapping,
                                line_plane_intersection, needle_axis, needle_point, robot_fk,
                                stage_end_points, stage_fk)

CAL = Calibration.paper_table5()


def test_stage_ends_are_eq4_stage_fk_plus_planes_and_offsets():
    q = np.radians([[0.0, 40.0, 10.0, 45.0]])
    t1, t2 = stage_end_points(q, calibration=CAL)
    a = CAL.assembly
    np.testing.assert_allclose(t1[0, :2], stage_fk(q[0, :2], errors=CAL.top) + [a.dx_t, a.dy_t])
    np.testing.assert_allclose(t2[0, :2], stage_fk(q[0, 2:], errors=CAL.bottom) + [a.dx_b, a.dy_b])
    assert t1[0, 2] == pytest.approx(-27.15) and t2[0, 2] == pytest.approx(-134.85)


def test_assembly_swarm_broadcast():
    q = np.radians([[0.0, 40.0, 10.0, 45.0], [30.0, 70.0, 20.0, 60.0]])
    swarm = np.random.default_rng(0).normal(size=(5, 1, 6))
    t1, t2 = stage_end_points(q, calibration=CAL, assembly=swarm)
    assert t1.shape == (5, 2, 3)
    one = stage_end_points(q, calibration=CAL, assembly=swarm[3, 0])
    np.testing.assert_allclose(t2[3], one[1])


def test_needle_point_is_eq2_and_axis_is_unit_into_patient():
    t1, t2 = np.array([3.0, 4.0, -25.0]), np.array([0.0, 0.0, -130.0])
    u = needle_axis(t1, t2)
    assert np.linalg.norm(u) == pytest.approx(1.0) and u[2] < 0
    tip = needle_point(t1, t2, 70.0)
    assert np.linalg.norm(tip - t2) == pytest.approx(70.0)
    np.testing.assert_allclose(np.cross(tip - t1, t2 - t1), 0, atol=1e-10)


def test_line_plane_intersection_lies_on_plane_and_line():
    p = line_plane_intersection(np.array([1.0, 2.0, -25.0]), np.array([2.0, 0.0, -130.0]), -200.0)
    assert p[2] == pytest.approx(-200.0)
    np.testing.assert_allclose(np.cross(p - [1, 2, -25], [1, -2, -105]), 0, atol=1e-10)


def test_robot_fk_tip_is_t2_plus_insertion_along_axis_and_rotation_moves_no_point():
    q = np.zeros(8)
    q[2:6] = np.radians([5.0, 42.0, 15.0, 50.0])
    q[7] = 40.0
    a = robot_fk(q, calibration=CAL)
    np.testing.assert_allclose(a.needle_tip_mm, a.t2_mm + 40.0 * a.needle_axis)
    q[6] = 1.0
    b = robot_fk(q, calibration=CAL)
    np.testing.assert_array_equal(a.needle_tip_mm, b.needle_tip_mm)


def test_robot_fk_probe_translation_moves_tip_deeper():
    q = np.zeros(8)
    q[2:6] = np.radians([0.0, 40.0, 0.0, 40.0])
    q[1] = 20.0
    assert robot_fk(q).probe_tip_mm[2] == pytest.approx(-170.0)


def test_robot_fk_rejects_wrong_joint_count():
    with pytest.raises(ValueError, match="last axis of 8"):
        robot_fk(np.zeros(7))


def test_joint_mapping_round_trip():
    q = np.arange(8.0)
    np.testing.assert_array_equal(joints_from_mapping(joints_to_mapping(q)), q)
    with pytest.raises(ValueError, match="missing joints: needle_insertion_mm"):
        joints_from_mapping({k: v for k, v in joints_to_mapping(q).items() if k != "needle_insertion_mm"})


@pytest.mark.parametrize("index,value,match", [
    (7, 120.0, r"needle_insertion_mm = 120.000 mm is outside its limits \[0.000 mm, 100.000 mm\] by 20.000 mm"),
    (1, -60.0, r"probe_translation_mm = -60.000 .* by 10.000 mm"),
    (0, math.radians(100.0), r"probe_rotation_rad = 100.000° .* by 10.000°"),
    (3, math.radians(55.0), r"delta_top_rad = 55.000° is outside its limits \[30.000°, 50.000°\]"),
    (5, float("nan"), r"needle_rotation_rad|theta_b2_rad = nan"),
])
def test_joint_limits_refuse_with_name_and_excess(index, value, match):
    q = np.zeros(8)
    q[2:6] = np.radians([0.0, 40.0, 0.0, 40.0])
    q[index] = value
    with pytest.raises(JointLimitError, match=match):
        check_joint_limits(q, RobotGeometry())


def test_line_plane_intersection_of_a_parallel_line_is_nan_in_a_batch_as_alone():
    from trusbot.kinematics.assembly import line_plane_intersection
    p1 = np.array([[0.0, 0.0, -100.0], [1.0, 2.0, -100.0]])
    p2 = np.array([[5.0, 0.0, -100.0], [1.0, 2.0, -110.0]])  # parallel to z = -150, then not
    batch = line_plane_intersection(p1, p2, -150.0)
    assert np.all(np.isnan(batch[0])) and np.all(np.isnan(line_plane_intersection(p1[0], p2[0], -150.0)))
    np.testing.assert_allclose(batch[1], [1.0, 2.0, -150.0])
    np.testing.assert_allclose(batch[1], line_plane_intersection(p1[1], p2[1], -150.0))


def test_line_plane_intersection_of_a_line_in_the_plane_or_a_point_is_nan():
    from trusbot.kinematics.assembly import line_plane_intersection
    p1 = np.array([[0.0, 0.0, -150.0], [1.0, 2.0, -120.0]])
    p2 = np.array([[5.0, 0.0, -150.0], [1.0, 2.0, -120.0]])  # in the plane; p1 = p2
    assert np.all(np.isnan(line_plane_intersection(p1, p2, -150.0)))
    for a, b in zip(p1, p2):
        assert np.all(np.isnan(line_plane_intersection(a, b, -150.0)))


def test_joint_limit_message_names_each_unit_once():
    from trusbot.errors import JointLimitError
    message = str(JointLimitError("delta_top_rad", math.radians(50.206), math.radians(30.0),
                                  math.radians(50.0), "rad"))
    assert message == "delta_top_rad = 50.206° is outside its limits [30.000°, 50.000°] by 0.206°"
    assert "(deg)" not in message


def test_joint_limit_codes_of_one_pose_equal_the_batch_and_the_refusal_names_the_row():
    from trusbot.kinematics.robot import joint_limit_codes
    rng = np.random.default_rng(5)
    q = np.zeros((400, 8))
    q[:, 0], q[:, 1] = rng.uniform(-2.0, 2.0, 400), rng.uniform(-10.0, 110.0, 400)
    q[:, 2] = rng.uniform(-1.0, 1.0, 400)
    q[:, 3] = q[:, 2] + np.radians(rng.uniform(25.0, 55.0, 400))
    q[:, 4] = rng.uniform(-1.0, 1.0, 400)
    q[:, 5] = q[:, 4] + np.radians(rng.uniform(25.0, 55.0, 400))
    q[:, 6], q[:, 7] = rng.uniform(-4.0, 4.0, 400), rng.uniform(-10.0, 110.0, 400)
    q[rng.integers(0, 400, 30), rng.integers(0, 8, 30)] = np.nan
    codes = joint_limit_codes(q)
    assert 0 < np.count_nonzero(codes == 0) < 400 and set(np.unique(codes)) > {0, 1, 9, 13}
    assert [int(joint_limit_codes(row)) for row in q] == codes.tolist()
    for i in np.flatnonzero(codes)[:20]:
        with pytest.raises(JointLimitError) as one:
            check_joint_limits(q[i])
        with pytest.raises(JointLimitError) as batch:
            check_joint_limits(q[i:i + 1])
        assert str(batch.value) == str(one.value).replace(" is outside", " (row 0) is outside")
