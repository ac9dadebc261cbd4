"""The calibrated probe manipulator (ProbeErrors in kinematics/probe.py): closed forms, round trips,
finite differences."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trusbot.kinematics import (base_to_sagittal, base_to_transverse, probe_frame, probe_joints,
                                probe_joints_for_target, probe_point, probe_point_jacobian, probe_tip,
                                sagittal_off_plane, sagittal_to_base, transverse_off_plane, transverse_to_base)
from trusbot.params import ProbeErrors

SD = np.array([0.005, 0.005, 0.5, 0.5, 0.005, 0.005, 0.005, 0.02, 1.0])


def _poses(rng, n):
    return rng.uniform(-1.5, 1.5, n), rng.uniform(-50, 100, n)


def test_zero_errors_are_the_design():
    rng = np.random.default_rng(0)
    a, s = _poses(rng, 12)
    R, o = probe_frame(a, s, errors=np.zeros(9))
    assert np.allclose(o, probe_tip(a, s), atol=1e-12)
    assert np.allclose(R[:, :, 0], np.column_stack([np.cos(a), np.sin(a), np.zeros(12)]), atol=1e-12)
    img = rng.uniform(0, 60, (12, 2))
    # the fast path and the frame agree
    assert np.allclose(sagittal_to_base(img, a, s, errors=ProbeErrors(dc_x=1e-300)), sagittal_to_base(img, a, s))


def test_each_error_moves_the_probe_as_its_definition_says():
    m = np.array([20.0, 5.0, 40.0])
    base = probe_point(m, 0.3, 25.0)
    assert np.allclose(probe_point(m, 0.3, 25.0, errors=ProbeErrors(dc_x=0.7, dc_y=-0.2)), base + [0.7, -0.2, 0])
    # a scale error lengthens the travel; a zero offset adds to it
    assert np.allclose(probe_point(m, 0.3, 25.0, errors=ProbeErrors(dscale=0.01)), base + [0, 0, -0.25])
    assert np.allclose(probe_point(m, 0.3, 25.0, errors=ProbeErrors(ds=2.0)), probe_point(m, 0.3, 27.0))
    assert np.allclose(probe_point(m, 0.3, 25.0, errors=ProbeErrors(dalpha=0.1)), probe_point(m, 0.4, 25.0))
    # a tilted axis: w = (sin a, 0, cos a)
    R, _ = probe_frame(0.0, 0.0, errors=ProbeErrors(daxis_x=0.01))
    assert np.allclose(R[:, 2], [np.sin(0.01), 0.0, np.cos(0.01)], atol=1e-15)
    R, _ = probe_frame(0.0, 0.0, errors=ProbeErrors(daxis_y=0.01))
    assert np.allclose(R[:, 2], [0.0, np.sin(0.01), np.cos(0.01)], atol=1e-15)
    # a tilted translation: 100 mm of travel moves 100·sin(tx) in x
    _, o = probe_frame(0.0, 100.0, errors=ProbeErrors(dtrans_x=0.002))
    assert o[0] == pytest.approx(100 * np.sin(0.002), abs=1e-12)


@given(st.integers(0, 2**32 - 1))
@settings(max_examples=25, deadline=None)
def test_jacobian_matches_central_differences(seed):
    rng = np.random.default_rng(seed)
    a, s = _poses(rng, 5)
    m = rng.normal(0, 30, (5, 3))
    e = rng.normal(0, SD, (5, 9))
    J = probe_point_jacobian(m, a, s, errors=e)
    h = 1e-6
    numeric = np.stack([(probe_point(m, a, s, errors=e + h * np.eye(9)[k])
                         - probe_point(m, a, s, errors=e - h * np.eye(9)[k])) / (2 * h) for k in range(9)], -1)
    assert np.allclose(J, numeric, rtol=1e-6, atol=1e-6)


@given(st.integers(0, 2**32 - 1))
@settings(max_examples=25, deadline=None)
def test_image_maps_round_trip_with_a_calibrated_probe(seed):
    rng = np.random.default_rng(seed)
    a, s = _poses(rng, 6)
    e = ProbeErrors.from_array(rng.normal(0, SD))
    img = rng.uniform(-40, 60, (6, 2))
    p = sagittal_to_base(img, a, s, errors=e)
    assert np.allclose(base_to_sagittal(p, a, s, errors=e), img, atol=1e-9)
    assert np.allclose(sagittal_off_plane(p, a, s, errors=e), 0.0, atol=1e-9)
    p = transverse_to_base(img, a, s, errors=e)
    assert np.allclose(base_to_transverse(p, a, s, errors=e), img, atol=1e-9)
    assert np.allclose(transverse_off_plane(p, a, s, errors=e), 0.0, atol=1e-9)


@given(st.integers(0, 2**32 - 1))
@settings(max_examples=25, deadline=None)
def test_probe_joints_put_the_target_in_both_calibrated_planes(seed):
    rng = np.random.default_rng(seed)
    e = ProbeErrors.from_array(rng.normal(0, SD))
    target = np.array([rng.uniform(-25, 25), rng.uniform(-20, 25), rng.uniform(-220, -160)])
    a, s = probe_joints_for_target(target, errors=e)
    assert abs(float(sagittal_off_plane(target, a, s, errors=e))) < 1e-9
    assert abs(float(transverse_off_plane(target, a, s, errors=e))) < 1e-9
    assert float(base_to_sagittal(target, a, s, errors=e)[1]) > 0  # on the imaged side (v ≥ 0)


@given(st.integers(0, 2**32 - 1))
@settings(max_examples=15, deadline=None)
def test_calibrated_probe_joints_of_a_batch_put_every_target_in_both_planes(seed):
    # one Newton for all targets (each row stops at its own convergence), errors broadcast per row
    rng = np.random.default_rng(seed)
    e = rng.normal(0, SD, size=(6, 9))
    targets = np.column_stack([rng.uniform(-25, 25, 6), rng.uniform(-20, 25, 6), rng.uniform(-220, -160, 6)])
    joints = probe_joints(targets, errors=e)
    a, s = joints.rotation_rad, joints.translation_mm
    assert a.shape == (6,) and joints.reachable.all()
    assert np.all(np.abs(sagittal_off_plane(targets, a, s, errors=e)) < 1e-9)
    assert np.all(np.abs(transverse_off_plane(targets, a, s, errors=e)) < 1e-9)
    assert np.all(base_to_sagittal(targets, a, s, errors=e)[:, 1] > 0)
    one = probe_joints_for_target(targets[2], errors=e[2])
    np.testing.assert_allclose(one, (a[2], s[2]), rtol=0, atol=1e-9)
