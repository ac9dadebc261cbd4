import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from trusbot import Calibration, StageErrors, StageGeometry, UnreachableError
from trusbot.kinematics.stage_fk import (manipulability, rho_from_delta, singularity_margin_rad, stage_fk,
                                         stage_jacobian_errors, stage_jacobian_joints, stage_reach_mm)
from trusbot.kinematics.stage_ik import stage_ik

TRUE_TOP = Calibration.paper_table5().top


def eq1_literal(theta1, theta2, d1=30.0, d2=45.0, r=66.0):
    """The paper's eq. (1) written out as printed (an independent derivation)."""
    c = 1 - np.cos(theta2 - theta1)
    k = (d1 + 2 * d2) * np.sqrt(1 - r**2 / (2 * d1**2) * c) / np.sqrt(2 * c)
    return np.stack([r / 2 * (np.cos(theta1) + np.cos(theta2)) + k * -(np.sin(theta2) - np.sin(theta1)),
                     r / 2 * (np.sin(theta1) + np.sin(theta2)) + k * (np.cos(theta2) - np.cos(theta1))],
                    axis=-1)


def test_rho_reference_values_at_joint_limits():
    assert rho_from_delta(math.radians(30)) == pytest.approx(-34.896, abs=5e-4)
    assert rho_from_delta(math.radians(50)) == pytest.approx(15.636, abs=5e-4)


def test_singular_delta_is_54_07_degrees():
    assert math.degrees(StageGeometry().delta_singular_rad) == pytest.approx(54.07, abs=5e-3)
    assert np.isnan(rho_from_delta(math.radians(54.2)))


def test_radial_form_equals_paper_eq1_as_printed():
    rng = np.random.default_rng(1)
    th1 = rng.uniform(-np.pi, np.pi, 500)
    th2 = th1 + rng.uniform(math.radians(30), math.radians(50), 500)
    q = np.stack([th1, th2], axis=-1)
    np.testing.assert_allclose(stage_fk(q), eq1_literal(th1, th2), atol=1e-12)


def test_modified_model_is_eq1_at_shifted_joints_and_lengths_plus_offset():
    q = np.radians([[10.0, 45.0], [-100.0, -62.0]])
    e = TRUE_TOP
    expected = eq1_literal(q[:, 0] + e.dtheta1, q[:, 1] + e.dtheta2, 30 + e.dd1, 45 + e.dd2,
                           66 + e.dr) + [e.dx, e.dy]
    np.testing.assert_allclose(stage_fk(q, errors=e), expected, atol=1e-12)


@pytest.mark.parametrize("shape", [(), (1,), (5,), (3, 1, 2)])
def test_fk_batch_equals_loop_of_single_calls(shape):
    rng = np.random.default_rng(2)
    th1 = rng.uniform(-3, 3, shape)
    q = np.stack([th1, th1 + rng.uniform(0.55, 0.85, shape)], axis=-1)
    out = stage_fk(q, errors=TRUE_TOP)
    assert out.shape == shape + (2,)
    for idx in np.ndindex(shape):
        # one pose takes the scalar path (math.sin/cos), a batch the tan half-angle kernel
        np.testing.assert_allclose(out[idx], stage_fk(q[idx], errors=TRUE_TOP), rtol=0, atol=1e-12)


def test_fk_swarm_broadcast_gives_particles_by_points():
    q = np.radians([[0.0, 40.0], [90.0, 125.0], [10.0, 50.0]])
    swarm = np.random.default_rng(3).normal(0, [0.01, 0.01, 1, 1, 1, 1, 1], (4, 7))
    out = stage_fk(q, errors=swarm[:, None, :])
    assert out.shape == (4, 3, 2)
    for i in range(4):
        np.testing.assert_allclose(out[i], stage_fk(q, errors=StageErrors.from_array(swarm[i])))


def test_impossible_geometry_gives_nan_not_an_exception():
    x = np.zeros(7)
    x[3] = -25.0  # d1 = 5 mm: the scissor cannot close
    assert np.all(np.isnan(stage_fk(np.radians([0.0, 40.0]), errors=x)))


@settings(max_examples=200, deadline=None)
@given(theta1=st.floats(-math.pi, math.pi, exclude_max=True),
       delta=st.floats(math.radians(30), math.radians(50)))
def test_ik_of_fk_returns_the_joints(theta1, delta):
    q = np.array([theta1, theta1 + delta])
    p = stage_fk(q, errors=TRUE_TOP)
    sol = stage_ik(p, errors=TRUE_TOP, current=q)
    # the same joint angles, up to a whole turn (θ1 is returned in [−π, π))
    np.testing.assert_allclose(np.angle(np.exp(1j * (sol.joints - q))), 0.0, atol=1e-9)
    assert sol.delta_rad == pytest.approx(delta, abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(radius=st.floats(0.0, 34.8), angle=st.floats(-math.pi, math.pi),
       branch=st.sampled_from(["negative", "positive"]))
def test_fk_of_ik_returns_the_point_over_the_whole_disc(radius, angle, branch):
    p = radius * np.array([math.cos(angle), math.sin(angle)])
    if branch == "positive" and radius > rho_from_delta(math.radians(50)) - 1e-9:
        with pytest.raises(UnreachableError, match="ρ > 0 branch reaches 15.636 mm"):
            stage_ik(p, branch=branch)
        return
    sol = stage_ik(p, branch=branch)
    np.testing.assert_allclose(stage_fk(sol.joints), p, atol=1e-9)
    lo, hi = StageGeometry().delta_limits_rad
    assert lo - 1e-12 <= sol.delta_rad <= hi + 1e-12
    assert sol.branch == (1 if branch == "positive" else -1)


@pytest.mark.parametrize("shape", [(), (1,), (5,), (3, 1, 2)])
def test_ik_batch_equals_loop_of_single_calls(shape):
    rng = np.random.default_rng(4)
    p = rng.uniform(-20, 20, shape + (2,))
    sol = stage_ik(p, errors=TRUE_TOP)
    assert sol.joints.shape == shape + (2,)
    for idx in np.ndindex(shape):
        np.testing.assert_allclose(sol.joints[idx], stage_ik(p[idx], errors=TRUE_TOP).joints, atol=1e-13)


def test_ik_default_branch_is_rho_negative_and_auto_picks_nearest_to_current():
    p = np.array([5.0, 2.0])
    neg = stage_ik(p)
    pos = stage_ik(p, branch="positive")
    assert neg.branch == -1 and pos.branch == 1
    assert stage_ik(p, current=pos.joints + 0.01).branch == 1
    assert stage_ik(p, current=neg.joints - 0.01).branch == -1


def test_ik_keeps_theta1_in_one_turn_even_from_wound_up_joints():
    p = np.array([-10.0, 1.0])
    base = stage_ik(p)
    sol = stage_ik(p, current=base.joints + 4 * np.pi)
    np.testing.assert_allclose(sol.joints, base.joints, atol=1e-12)
    assert -np.pi <= sol.joints[0] < np.pi


def test_ik_at_disc_centre_keeps_current_psi():
    cur = np.radians([60.0, 103.0])
    sol = stage_ik(np.zeros(2), current=cur)
    np.testing.assert_allclose(stage_fk(sol.joints), [0, 0], atol=1e-9)
    assert abs(0.5 * sol.joints.sum() - 0.5 * cur.sum()) < 0.1


def test_ik_refuses_beyond_reach_with_the_numbers():
    with pytest.raises(UnreachableError, match=r"40.000 mm from the disc centre; the stage reaches "
                                               r"34.896 mm .* beyond by 5.104 mm") as info:
        stage_ik(np.array([40.0, 0.0]))
    assert info.value.limit == "stage reach"
    assert info.value.excess == pytest.approx(5.104, abs=1e-3)


def test_ik_non_strict_marks_unreachable_rows_with_nan():
    sol = stage_ik(np.array([[1.0, 1.0], [50.0, 0.0]]), strict=False)
    assert sol.reachable.tolist() == [True, False]
    assert np.all(np.isnan(sol.joints[1])) and sol.branch[1] == 0


@pytest.mark.parametrize("current", [None, np.radians([0.0, 40.0])])
def test_strict_ik_raises_unreachable_not_joint_limit_for_the_first_row_in_c_order(current):
    """What the ``strict`` docstring says: first unreachable point in C order, flat row
    index, UnreachableError (not JointLimitError), limit/value/allowed; NaN rows if not strict."""
    from trusbot.errors import JointLimitError
    p = np.zeros((2, 2, 2))
    p[..., 0] = 1.0
    p[1, 0] = [50.0, 0.0]  # flat row 2
    p[1, 1] = [60.0, 0.0]
    with pytest.raises(UnreachableError, match=r"top stage target \(50.000, 0.000\) mm \(row 2\)") as info:
        stage_ik(p, current=current, stage_name="top stage")
    assert not isinstance(info.value, JointLimitError)
    assert info.value.limit == "top stage reach"
    assert info.value.value == pytest.approx(50.0)
    assert info.value.allowed == pytest.approx(34.896, abs=1e-3)
    sol = stage_ik(p, current=current, strict=False)
    assert sol.reachable.tolist() == [[True, True], [False, False]]
    assert np.all(np.isnan(sol.joints[1])) and np.all(np.isnan(sol.delta_rad[1]))
    assert sol.branch[1].tolist() == [0, 0]


def test_strict_ik_of_one_point_raises_as_a_batch_does():
    from trusbot.errors import JointLimitError
    with pytest.raises(UnreachableError) as info:
        stage_ik(np.array([50.0, 0.0]))
    assert not isinstance(info.value, JointLimitError) and info.value.limit == "stage reach"
    sol = stage_ik(np.array([50.0, 0.0]), strict=False)
    assert not sol.reachable and sol.branch == 0 and np.isnan(sol.delta_rad)
    assert np.all(np.isnan(sol.joints))


def test_ik_rejects_points_without_two_components():
    with pytest.raises(ValueError, match="last axis of 2"):
        stage_ik(np.zeros(3))


def _fd(fun, x, h=1e-6):
    cols = []
    for i in range(x.shape[-1]):
        dx = np.zeros_like(x)
        dx[..., i] = h
        cols.append((fun(x + dx) - fun(x - dx)) / (2 * h))
    return np.stack(cols, axis=-1)


# Random poses (Δ within the design limits, any θ1) and random errors of a few tolerances.
_poses = st.lists(st.tuples(st.floats(-math.pi, math.pi), st.floats(math.radians(30.0),
                                                                    math.radians(50.0))),
                  min_size=1, max_size=6)
_errors = st.one_of(st.just(StageErrors()), st.just(TRUE_TOP), st.builds(
    StageErrors, *[st.floats(-0.05, 0.05)] * 2, *[st.floats(-3.0, 3.0)] * 5))


def _joints(poses, errors=None):
    """Joints of the drawn poses; with ``errors``, only poses the mechanism can take, 1° or more
    short of its singular Δ (beyond it eq. (3) is undefined, and a finite difference across it
    means nothing)."""
    a = np.array(poses, dtype=float)
    q = np.column_stack([a[:, 0], a[:, 0] + a[:, 1]])
    if errors is not None:
        assume(np.all(singularity_margin_rad(q, StageGeometry(), errors) > math.radians(1.0)))
    return q


@settings(max_examples=50, deadline=None)
@given(poses=_poses, errors=_errors)
def test_joint_jacobian_matches_central_differences_at_random_poses(poses, errors):
    q = _joints(poses, errors)
    np.testing.assert_allclose(stage_jacobian_joints(q, errors=errors),
                               _fd(lambda z: stage_fk(z, errors=errors), q), rtol=1e-6, atol=1e-6)


@settings(max_examples=50, deadline=None)
@given(poses=_poses, errors=_errors)
def test_error_jacobian_matches_central_differences_at_random_poses(poses, errors):
    q = _joints(poses, errors)
    x0 = np.broadcast_to(errors.as_array(), (q.shape[0], 7)).copy()
    fd = _fd(lambda x: stage_fk(q, errors=x), x0)
    np.testing.assert_allclose(stage_jacobian_errors(q, errors=errors), fd, rtol=1e-6, atol=1e-6)


def test_joint_jacobian_determinant_is_minus_rho_times_rho_prime():
    q = np.radians([[10.0, 45.0], [0.0, 49.0]])
    det = np.linalg.det(stage_jacobian_joints(q))
    np.testing.assert_allclose(np.abs(det), manipulability(q), rtol=1e-12)


def test_singularity_margin_is_4_07_degrees_at_the_50_degree_limit():
    margin = singularity_margin_rad(np.radians([0.0, 50.0]))
    assert math.degrees(margin) == pytest.approx(4.07, abs=5e-3)


def test_reach_of_design_is_34_896_and_15_636():
    outer, inner = stage_reach_mm()
    assert outer == pytest.approx(34.896, abs=5e-4)
    assert inner == pytest.approx(15.636, abs=5e-4)
