import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trusbot import JointLimitError, UnreachableError
from trusbot.errors import ShapeError, TrusbotError
from trusbot.kinematics.probe import (PROBE_REASONS, base_to_sagittal, base_to_transverse, probe_joints,
                                      probe_joints_for_target,
                                      sagittal_off_plane, sagittal_to_base, transverse_off_plane,
                                      transverse_to_base)

PAIRS = [(sagittal_to_base, base_to_sagittal, sagittal_off_plane),
         (transverse_to_base, base_to_transverse, transverse_off_plane)]


@settings(max_examples=100, deadline=None)
@given(u=st.floats(0, 60), v=st.floats(0, 60), rot=st.floats(-1.5, 1.5), trans=st.floats(-50, 100))
def test_sagittal_image_round_trip(u, v, rot, trans):
    p = sagittal_to_base([u, v], rot, trans)
    assert p.shape == (3,)
    np.testing.assert_allclose(base_to_sagittal(p, rot, trans), [u, v], rtol=0, atol=1e-9)
    assert sagittal_off_plane(p, rot, trans) == pytest.approx(0.0, abs=1e-9)


@settings(max_examples=100, deadline=None)
@given(a=st.floats(-40, 40), b=st.floats(0, 60), rot=st.floats(-1.5, 1.5), trans=st.floats(-50, 100))
def test_transverse_image_round_trip(a, b, rot, trans):
    p = transverse_to_base([a, b], rot, trans)
    np.testing.assert_allclose(base_to_transverse(p, rot, trans), [a, b], rtol=0, atol=1e-9)
    assert transverse_off_plane(p, rot, trans) == pytest.approx(0.0, abs=1e-9)


def test_sagittal_point_against_hand_derivation():
    # α = 90°: e_v = (−1, 0, 0); u runs along −z from tip + sagittal offset
    from trusbot.params import ProbeGeometry
    g = ProbeGeometry()
    p = sagittal_to_base([10.0, 30.0], math.pi / 2, 5.0)
    expected = [g.axis_xy_mm[0] - 30.0, g.axis_xy_mm[1], g.tip_z_mm - 5.0 + g.sagittal_offset_mm - 10.0]
    np.testing.assert_allclose(p, expected, atol=1e-12)
    q = transverse_to_base([10.0, 30.0], math.pi / 2, 5.0)  # e_a = (0, 1, 0)
    expected = [g.axis_xy_mm[0] - 30.0, g.axis_xy_mm[1] + 10.0, g.tip_z_mm - 5.0 + g.transverse_offset_mm]
    np.testing.assert_allclose(q, expected, atol=1e-12)


@pytest.mark.parametrize("shape", [(), (1,), (5,), (3, 1)])
@pytest.mark.parametrize("to_base, to_image, off_plane", PAIRS)
def test_batch_equals_loop_of_single_calls(shape, to_base, to_image, off_plane):
    rng = np.random.default_rng(11)
    image = rng.uniform([-30.0, 5.0], [60.0, 60.0], size=shape + (2,))
    rot = rng.uniform(-1.5, 1.5, size=shape)
    trans = rng.uniform(-50.0, 100.0, size=shape)
    points = to_base(image, rot, trans)
    assert points.shape == shape + (3,)
    back = to_image(points, rot, trans)
    assert back.shape == shape + (2,)
    assert off_plane(points, rot, trans).shape == shape
    for idx in np.ndindex(*shape):
        one = to_base(image[idx], float(rot[idx]), float(trans[idx]))
        np.testing.assert_allclose(points[idx], one, rtol=0, atol=1e-12)
        np.testing.assert_allclose(back[idx], to_image(one, float(rot[idx]), float(trans[idx])),
                                   rtol=0, atol=1e-12)


@pytest.mark.parametrize("to_base, to_image, off_plane", PAIRS)
def test_joints_broadcast_against_points(to_base, to_image, off_plane):
    image = np.array([[10.0, 20.0], [30.0, 40.0], [0.0, 50.0]])   # (3, 2)
    rot = np.array([[-0.3], [0.0], [0.4], [1.0]])                 # (4, 1)
    points = to_base(image, rot, 20.0)
    assert points.shape == (4, 3, 3)
    for i in range(4):
        for j in range(3):
            np.testing.assert_allclose(points[i, j], to_base(image[j], float(rot[i, 0]), 20.0), atol=1e-12)
    np.testing.assert_allclose(to_image(points, rot, 20.0), np.broadcast_to(image, (4, 3, 2)), atol=1e-9)
    # one image point seen at several probe poses
    assert to_base(image[0], rot[:, 0], 20.0).shape == (4, 3)


finite_mm = st.floats(-150.0, 150.0, allow_nan=False)


@settings(max_examples=100, deadline=None)
@given(x=finite_mm, y=finite_mm, z=st.floats(-300.0, 0.0), rot=st.floats(-1.5, 1.5),
       trans=st.floats(-50, 100))
def test_base_to_image_to_base_recovers_points_on_the_plane(x, y, z, rot, trans):
    for to_base, to_image, off_plane in PAIRS:
        p = np.array([x, y, z])
        # project onto the plane first: base -> image -> base is the identity on the plane
        on_plane = to_base(to_image(p, rot, trans), rot, trans)
        np.testing.assert_allclose(to_base(to_image(on_plane, rot, trans), rot, trans), on_plane,
                                   rtol=0, atol=1e-9)
        # and what it removes is exactly the off-plane distance
        assert np.linalg.norm(p - on_plane) == pytest.approx(abs(off_plane(p, rot, trans)), abs=1e-9)


@pytest.mark.parametrize("bad", [1.0, [1.0, 2.0, 3.0], np.zeros((4, 1))])
def test_image_points_of_the_wrong_shape_are_refused(bad):
    with pytest.raises(ShapeError, match=r"shape \(\.\.\., 2\)"):
        sagittal_to_base(bad, 0.0, 0.0)
    with pytest.raises(ShapeError, match=r"shape \(\.\.\., 3\)"):
        base_to_transverse([1.0, 2.0], 0.0, 0.0)


def test_probe_joints_put_target_in_both_planes():
    target = np.array([12.0, 5.0, -190.0])
    rot, trans = probe_joints_for_target(target)
    _, v = base_to_sagittal(target, rot, trans)
    assert v > 0 and abs(sagittal_off_plane(target, rot, trans)) < 1e-9
    assert abs(transverse_off_plane(target, rot, trans)) < 1e-9


def test_probe_refuses_target_below_axis_and_on_axis():
    with pytest.raises(JointLimitError, match="probe_rotation_rad"):
        probe_joints_for_target([0.0, -80.0, -190.0])
    with pytest.raises(UnreachableError, match="on the probe axis"):
        probe_joints_for_target([0.0, -45.0, -190.0])
    with pytest.raises(JointLimitError, match="probe_translation_mm = -55.000"):
        probe_joints_for_target([0.0, 0.0, -90.0])
    assert math.isfinite(probe_joints_for_target([0.0, 0.0, -190.0])[1])


def test_probe_joints_for_target_takes_a_batch():
    # it did reshape(3) and failed on (N, 3) with a bare numpy ValueError
    targets = np.array([[12.0, 5.0, -190.0], [-8.0, 20.0, -210.0]])
    rot, trans = probe_joints_for_target(targets)
    assert rot.shape == trans.shape == (2,)
    assert np.all(np.abs(sagittal_off_plane(targets, rot, trans)) < 1e-9)
    assert np.all(np.abs(transverse_off_plane(targets, rot, trans)) < 1e-9)


def test_probe_joints_name_every_refusal_and_strict_raises_the_first_row():
    targets = np.array([[12.0, 5.0, -190.0], [math.nan, 0.0, -190.0], [0.0, -45.0, -190.0],
                        [0.0, -80.0, -190.0], [0.0, 0.0, -90.0]])
    joints = probe_joints(targets, strict=False)
    assert joints.reason.tolist() == ["ok", "target not finite", "on the probe axis", "rotation limit",
                                      "translation limit"]
    assert joints.reachable.tolist() == [True, False, False, False, False]
    assert set(PROBE_REASONS) >= set(joints.reason.tolist())
    assert math.isnan(joints.rotation_rad[2]) and joints.translation_mm[4] == pytest.approx(-55.0)
    with pytest.raises(TrusbotError, match=r"finite.*\(row 1\)"):
        probe_joints(targets)
    with pytest.raises(UnreachableError, match=r"\(row 0\).*probe axis"):
        probe_joints(targets[2:3])
    with pytest.raises(JointLimitError, match=r"probe_translation_mm = -55.000 mm \(row 1\)"):
        probe_joints(targets[[0, 4]])
    with pytest.raises(ShapeError):
        probe_joints(np.zeros((2, 2)))


@settings(max_examples=100, deadline=None)
@given(x=st.floats(-80, 80), y=st.floats(-120, 80), z=st.floats(-300, -40))
def test_one_target_scalar_twin_equals_the_batch_rows(x, y, z):
    one = probe_joints([x, y, z], strict=False)
    row = probe_joints(np.array([[x, y, z], [1.0, 2.0, -200.0]]), strict=False)
    assert one.rotation_rad.shape == ()
    assert int(one.code) == int(row.code[0])
    # bit-equal (numpy's arctan2 in both): the planner's one target equals its row of a batch
    np.testing.assert_array_equal([one.rotation_rad, one.translation_mm],
                                  [row.rotation_rad[0], row.translation_mm[0]])
