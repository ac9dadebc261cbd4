import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trusbot import Calibration, JointLimitError, NeedleErrors, RobotGeometry, TrusbotError, UnreachableError
from trusbot.kinematics import base_to_sagittal, robot_fk, sagittal_off_plane, sagittal_to_base
from trusbot.planning import plan, plan_from_image

CAL = Calibration.paper_table5()


@settings(max_examples=150, deadline=None)
@given(x=st.floats(-20, 20), y=st.floats(-20, 20), z=st.floats(-225, -150),
       ex=st.floats(-8, 8), ey=st.floats(-8, 8), calibrated=st.booleans())
def test_plan_puts_tip_on_target_and_line_through_entry(x, y, z, ex, ey, calibrated):
    cal = CAL if calibrated else None
    target, entry = np.array([x, y, z]), np.array([ex, ey, -140.0])
    try:
        p = plan(target, entry=entry, calibration=cal)
    except UnreachableError:
        return  # refusals are tested below; here only accepted plans are checked
    pose = robot_fk(p.joints, calibration=cal)
    assert np.linalg.norm(pose.needle_tip_mm - target) < 1e-9
    # distance of the entry point from the needle line
    d = np.linalg.norm(np.cross(entry - pose.t2_mm, pose.needle_axis))
    assert d < 1e-9
    np.testing.assert_allclose(p.insertion_point_mm, entry, atol=1e-9)


def test_default_plan_is_parallel_to_z():
    p = plan([4.0, -6.0, -200.0])
    assert p.tilt_rad == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(p.t1_mm[:2], [4.0, -6.0])
    assert p.joints[7] == pytest.approx(70.0)


def test_plan_with_direction():
    d = np.array([0.1, 0.0, -1.0])
    p = plan([0.0, 0.0, -200.0], direction=d)
    np.testing.assert_allclose(p.direction, d / np.linalg.norm(d))


def test_plan_prefers_branch_nearest_current_joints():
    first = plan([3.0, 2.0, -200.0])
    cur = first.joints.copy()
    again = plan([3.5, 2.0, -200.0], current=cur)
    assert np.max(np.abs(again.joints[2:6] - cur[2:6])) < 0.1


def test_plan_refuses_tilt_with_excess():
    with pytest.raises(UnreachableError, match=r"tilt 26.565° exceeds the 25.0° limit by 1.565°") as info:
        plan([0.0, 0.0, -200.0], entry=[-30.0, 0.0, -140.0])
    assert info.value.limit == "tilt"


def test_plan_refuses_stage_reach():
    with pytest.raises(UnreachableError, match=r"top stage target .* beyond by"):
        plan([20.0, 0.0, -200.0], entry=[26.0, 0.0, -140.0])


def test_plan_refuses_target_not_beyond_bottom_stage():
    with pytest.raises(UnreachableError, match=r"not beyond the bottom stage"):
        plan([0.0, 0.0, -120.0])


def test_plan_refuses_depth_beyond_stroke():
    with pytest.raises(UnreachableError, match=r"insertion of 120.000 mm .* beyond by 20.000 mm"):
        plan([0.0, 0.0, -250.0])


def test_plan_refuses_probe_limit():
    geometry = RobotGeometry()
    with pytest.raises(JointLimitError, match="probe_translation_mm"):
        plan([0.0, 0.0, -135.0], geometry=geometry.__class__(
            probe=geometry.probe.__class__(translation_limits_mm=(0.0, 100.0))))


@pytest.mark.parametrize("kwargs,match", [
    (dict(target=[0, 0, float("nan")]), "target must be three finite numbers"),
    (dict(target=[0, 0, -200], entry=[0, 0, -250]), "must lie above the target"),
    (dict(target=[0, 0, -200], direction=[0, 0, 1]), "must point into the patient"),
    (dict(target=[0, 0, -200], direction=[0, 0, -1], entry=[0, 0, -140]), "not both"),
])
def test_plan_refuses_bad_input(kwargs, match):
    with pytest.raises(TrusbotError, match=match):
        plan(kwargs.pop("target"), **kwargs)


@pytest.mark.parametrize("targets", [[5.0, 3.0, -200.0], [[5.0, 3.0, -200.0], [0.0, 0.0, -180.0]]])
def test_plan_refuses_non_finite_current_joints(targets):
    # an encoder reading of NaN must not silently pick an IK branch (it chose the far one)
    current = np.zeros(8)
    current[2] = float("nan")
    with pytest.raises(TrusbotError, match="current joints must be finite"):
        plan(targets, current=current)


@pytest.mark.parametrize("rotation,translation,match", [
    (float("nan"), 0.0, "probe_rotation_rad"), (0.0, float("inf"), "probe_translation_mm"),
    ([0.0, 0.1], 0.0, "probe_rotation_rad")])
def test_plan_from_image_refuses_bad_probe_joints(rotation, translation, match):
    # the probe joints the image was taken at are a reading: checked, and named, before use
    # (were: the target blamed for their NaN, a TypeError for an array)
    with pytest.raises(TrusbotError, match=match):
        plan_from_image((10.0, 5.0), "sagittal", rotation, translation)


def test_plan_from_sagittal_image_point_reaches_that_point():
    rot, trans = math.radians(5.0), 40.0
    p = plan_from_image([50.0, 45.0], "sagittal", rot, trans, calibration=CAL)
    target = sagittal_to_base([50.0, 45.0], rot, trans)
    np.testing.assert_allclose(robot_fk(p.joints, calibration=CAL).needle_tip_mm, target, atol=1e-9)
    # and the planned probe joints put the target on the sagittal plane
    _, v = base_to_sagittal(target, p.joints[0], p.joints[1])
    off = sagittal_off_plane(target, p.joints[0], p.joints[1])
    assert abs(off) < 1e-9 and v > 0


def test_plan_from_transverse_image_point():
    p = plan_from_image([3.0, 40.0], "transverse", 0.0, 50.0)
    assert p.target_mm[2] == pytest.approx(-150.0 - 50.0 + 5.0)
    with pytest.raises(TrusbotError, match="plane must be"):
        plan_from_image([3.0, 40.0], "coronal", 0.0, 50.0)


def test_plan_refuses_a_pose_too_near_the_calibrated_singularity():
    from trusbot import SingularityError, StageErrors
    short = StageErrors(dr=2.0, dd1=-1.5)  # singular Δ = 2 asin(28.5/68) = 49.56°, inside the 50° limit
    cal = Calibration(top=short, bottom=short)
    from trusbot.kinematics import stage_fk
    near = np.radians([0.0, 49.0])                     # 0.56° from the singular Δ
    point = stage_fk(near, errors=cal.top)
    current = np.zeros(8)
    current[2:4] = near
    current[4:6] = near
    target = [point[0], point[1], -200.0]
    with pytest.raises(SingularityError, match=r"top stage pose Δ = 49.00° is 0.56° from this calibration's "
                                               r"singular Δ; at least 1.0° is required: short by 0.44°") as info:
        plan(target, calibration=cal, current=current)
    assert info.value.limit == "singularity"


# ------------------------------------------------ checked by forward kinematics (issue 10 item 6)
def test_plan_is_refused_when_fk_of_the_same_model_misses_the_target():
    from trusbot.errors import PlanCheckError
    from trusbot.params import AssemblyErrors, Calibration
    # the top stage plane moved below the bottom one: the needle line flips; plan() used to
    # return joints whose tip is 140 mm from the target, with no error
    cal = Calibration(assembly=AssemblyErrors(dz_t=-200.0))
    with pytest.raises(PlanCheckError, match=r"tip misses the target by 140.*tolerance 0.001 mm"):
        plan([3.0, 4.0, -200.0], calibration=cal)


def test_check_plan_catches_a_changed_joint():
    import dataclasses

    from trusbot.errors import PlanCheckError
    from trusbot.planning import check_plan
    p = plan([5.0, 3.0, -200.0], entry=[4.0, 2.0, -100.0])
    check_plan(p, entry=[4.0, 2.0, -100.0])
    q = p.joints.copy()
    q[7] += 0.01
    with pytest.raises(PlanCheckError, match=r"tip misses the target by 0.01"):
        check_plan(dataclasses.replace(p, joints=q))
    q = p.joints.copy()
    q[0] += 0.01
    with pytest.raises(PlanCheckError, match=r"sagittal image plane"):
        check_plan(dataclasses.replace(p, joints=q))
    with pytest.raises(PlanCheckError, match=r"misses the entry point"):
        check_plan(p, entry=[4.0, 3.0, -100.0])


def test_plan_from_image_explains_the_probe_move():
    from trusbot.planning import plan_from_image
    p = plan_from_image([45.0, 52.0], "sagittal", 0.0, 40.0)
    assert p.joints[1] == pytest.approx(30.0)
    assert len(p.notes) == 1
    assert "taken at 40.000 mm" in p.notes[0] and "30.000 mm" in p.notes[0]
    assert "transverse image plane" in p.notes[0]
    assert p.to_dict()["notes"] == list(p.notes)
    # u = 55 mm is already in the transverse plane (60 − 5 mm above the tip): nothing to explain
    assert plan_from_image([55.0, 52.0], "sagittal", 0.0, 40.0).notes == ()


# ----------------------------------------------------- calibrated serial parts (issue 13 item 1)
def _serial_calibration():
    from trusbot.params import ProbeErrors
    return dataclasses.replace(
        Calibration.paper_table5(),
        needle=NeedleErrors(ds0=1.2, dscale=-0.004, dtilt_a=0.003, dtilt_b=-0.002, ecc_a=0.3, ecc_b=-0.2),
        probe=ProbeErrors(0.003, -0.002, 0.4, -0.3, 0.002, 0.001, 0.003, 0.01, 0.5))


@pytest.mark.parametrize("kwargs", [{}, {"entry": [4.0, 2.0, -140.0]}, {"direction": [0.1, -0.05, -1.0]}])
def test_plan_compensates_a_calibrated_needle_and_probe(kwargs):
    from trusbot.kinematics import needle_direction, sagittal_off_plane, transverse_off_plane
    cal = _serial_calibration()
    target = np.array([6.0, 3.0, -200.0])
    p = plan(target, calibration=cal, needle_rotation_rad=0.8, **kwargs)
    pose = robot_fk(p.joints, calibration=cal)
    assert np.linalg.norm(pose.needle_tip_mm - target) < 1e-6
    # the needle's own path has the requested direction (not the guide line's)
    path = needle_direction(pose.needle_axis, cal.needle)
    assert np.allclose(path, p.direction, atol=1e-9)
    assert abs(float(sagittal_off_plane(target, p.joints[0], p.joints[1], errors=cal.probe))) < 1e-9
    assert abs(float(transverse_off_plane(target, p.joints[0], p.joints[1], errors=cal.probe))) < 1e-9
    # and the uncompensated plan would miss by about the needle errors
    plain = plan(target, calibration=dataclasses.replace(cal, needle=NeedleErrors()), needle_rotation_rad=0.8,
                 **kwargs)
    assert np.linalg.norm(robot_fk(plain.joints, calibration=cal).needle_tip_mm - target) > 0.3


def test_a_batch_plans_calibrated_serial_rows_like_one_target():
    cal = _serial_calibration()
    targets = np.array([[6.0, 3.0, -200.0], [-10.0, 8.0, -185.0], [0.0, 0.0, -100.0]])
    batch = plan(targets, calibration=cal, needle_rotation_rad=0.8)
    assert batch.reachable.tolist() == [True, True, False]
    for i in range(2):  # the compensation runs per target: bit-equal to the one-target plan
        assert np.array_equal(batch.joints[i], plan(targets[i], calibration=cal, needle_rotation_rad=0.8).joints)
