"""The one-point IK (scalar arithmetic) equals the array IK, branch choice and refusals included."""

import numpy as np
import pytest

from trusbot import Calibration, StageErrors, UnreachableError
from trusbot.kinematics.stage_fk import singularity_margin_rad, stage_fk
from trusbot.kinematics.stage_ik import stage_ik

TRUE_TOP = Calibration.paper_table5().top
ODD = StageErrors(dtheta1=0.03, dtheta2=-0.02, dr=1.5, dd1=-0.8, dd2=0.6, dx=1.2, dy=-0.7)


def _points(n=300, seed=0):
    rng = np.random.default_rng(seed)
    radius = rng.uniform(0.0, 36.5, n)
    angle = rng.uniform(-np.pi, np.pi, n)
    return np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1)


@pytest.mark.parametrize("errors", [None, TRUE_TOP, ODD])
@pytest.mark.parametrize("branch", ["auto", "negative", "positive"])
@pytest.mark.parametrize("with_current", [False, True])
def test_one_point_ik_equals_the_array_ik(errors, branch, with_current):
    pts = _points()
    rng = np.random.default_rng(1)
    currents = np.stack([rng.uniform(-np.pi, np.pi, len(pts)), np.zeros(len(pts))], axis=-1)
    currents[:, 1] = currents[:, 0] + np.radians(40.0)
    for p, cur in zip(pts, currents):
        kw = {"branch": branch, "strict": False, "current": cur if with_current else None}
        one = stage_ik(p, errors=errors, **kw)
        arr = stage_ik(p[None], errors=errors, **{**kw, "current": None if cur is None or not with_current
                                                  else cur[None]})
        assert one.joints.shape == (2,) and one.reachable.shape == one.branch.shape == one.delta_rad.shape == ()
        assert bool(one.reachable) == bool(arr.reachable[0])
        assert int(one.branch) == int(arr.branch[0])
        if one.reachable:
            # bit-equal, not close: the planner's one target must equal its row of a batch exactly
            assert np.array_equal(one.joints, arr.joints[0])
            assert float(one.delta_rad) == float(arr.delta_rad[0])
            assert np.max(np.abs(stage_fk(one.joints, errors=errors) - p)) < 1e-11
        else:
            assert np.all(np.isnan(one.joints)) and np.isnan(one.delta_rad)


def test_one_point_ik_at_the_disc_centre_keeps_current_psi():
    cur = np.radians([100.0, 140.0])
    sol = stage_ik(np.zeros(2), current=cur, branch="positive")
    arr = stage_ik(np.zeros((1, 2)), current=cur[None], branch="positive")
    assert np.array_equal(sol.joints, arr.joints[0])


def test_one_point_refusal_has_the_same_message_as_the_array_path():
    p = np.array([40.0, 0.0])
    with pytest.raises(UnreachableError) as one:
        stage_ik(p, stage_name="top stage")
    with pytest.raises(UnreachableError) as arr:
        stage_ik(p[None], stage_name="top stage")
    assert str(one.value) == str(arr.value).replace(" (row 0)", "")
    assert one.value.allowed == pytest.approx(arr.value.allowed)


def test_one_pose_singularity_margin_equals_the_array_form():
    q = np.radians([12.0, 55.0])
    for errors in (None, TRUE_TOP, ODD):
        assert float(singularity_margin_rad(q, errors=errors)) == float(singularity_margin_rad(q[None],
                                                                                             errors=errors)[0])


@pytest.mark.parametrize("errors", [None, TRUE_TOP, ODD, StageErrors(dr=30.0)])
def test_one_pose_fk_equals_the_reference_formula(errors):
    from trusbot.kinematics.stage_fk import _fk_reference
    rng = np.random.default_rng(5)
    for q in np.stack([rng.uniform(-4, 4, 50), rng.uniform(-4, 4, 50)], axis=-1):
        one = stage_fk(q, errors=errors)
        ref = _fk_reference(q[None], errors=errors)[0]
        assert one.shape == (2,)
        assert np.array_equal(np.isnan(one), np.isnan(ref))
        assert np.max(np.abs(one - ref), initial=0.0, where=~np.isnan(ref)) < 1e-12


def test_one_pose_probe_frames_equal_the_array_form():
    from trusbot.kinematics.probe import image_axes, probe_tip
    for a, t in ((0.3, 12.0), (-1.2, 0.0), (3.0, 55.5)):
        e_a, e_v = image_axes(a)
        arr_a, arr_v = image_axes(np.array([a]))
        assert np.allclose(e_a, arr_a[0], atol=1e-15) and np.allclose(e_v, arr_v[0], atol=1e-15)
        assert np.array_equal(probe_tip(a, t), probe_tip(np.array([a]), np.array([t]))[0])
