"""Joint status of the stage and its reachable annulus (issue 10 items 7 and 13)."""

import math

import numpy as np
import pytest

from trusbot.errors import JointLimitError, SingularityError, UnreachableError
from trusbot.kinematics import stage_fk, stage_ik, stage_reach_mm
from trusbot.kinematics.stage_fk import singularity_margin_rad, stage_reach
from trusbot.kinematics.stage_limits import stage_fk_checked, stage_joint_status
from trusbot.params import StageErrors, StageGeometry


def _rho_brute(delta, g):
    """ρ(Δ) by the triangle construction (independent of eq. 1's closed form).

    A and B on the hinge circle at ±Δ/2 around the x axis; C is the apex of the
    isosceles triangle ABC (AC = BC = d1) on the far side of AB from the centre; the
    rhombus C D T E of side d2 extends the scissor along the axis to T.
    """
    ax = g.r_mm * np.cos(delta / 2)
    half_ab = g.r_mm * np.sin(delta / 2)
    h = np.sqrt(g.d1_mm**2 - half_ab**2)           # C beyond AB, away from the centre
    return ax - h - 2 * g.d2_mm * h / g.d1_mm        # T continues along AC's direction by 2 d2


@pytest.mark.parametrize("limits_deg", [(30, 50), (30, 40), (42, 50), (20, 53)])
def test_reach_matches_a_sampled_rho(limits_deg):
    g = StageGeometry(delta_limits_rad=tuple(math.radians(v) for v in limits_deg))
    delta = np.linspace(*g.delta_limits_rad, 20001)
    rho = _rho_brute(delta, g)
    reach = stage_reach(g)
    assert reach.outer_mm == pytest.approx(np.max(np.abs(rho)), abs=1e-6)
    assert reach.inner_mm == pytest.approx(np.min(np.abs(rho)), abs=1e-2)


def test_delta_max_40_reaches_an_annulus_and_ik_says_inside():
    g = StageGeometry(delta_limits_rad=(math.radians(30), math.radians(40)))
    reach = stage_reach(g)
    assert reach.inner_mm == pytest.approx(17.019, abs=1e-3) and reach.two_solution_mm == 0.0
    assert stage_reach_mm(g) == pytest.approx((34.896, 0.0), abs=1e-3)
    with pytest.raises(UnreachableError, match=r"annulus 17.019–34.896 mm.*inside by 17.019 mm"):
        stage_ik(np.zeros(2), g)
    # a point in the annulus is reached, and FK puts it back
    sol = stage_ik(np.array([20.0, 5.0]), g)
    np.testing.assert_allclose(stage_fk(sol.joints, g), [20.0, 5.0], atol=1e-9)


def test_design_reach_unchanged():
    assert stage_reach_mm() == pytest.approx((34.896, 15.636), abs=1e-3)
    with pytest.raises(UnreachableError, match=r"reaches 34.896 mm.*beyond by 5.104 mm"):
        stage_ik(np.array([40.0, 0.0]))


def test_fk_of_joints_outside_the_limits_is_marked_not_a_point():
    q = np.array([[0.0, 0.0], [0.0, math.radians(68.8)], [0.0, 0.7], [0.0, 40.0]])
    res = stage_fk_checked(q, strict=False)
    assert res.status.tolist() == ["delta_below_limit", "delta_above_limit", "ok", "delta_above_limit"]
    assert np.all(np.isnan(res.points[[0, 1, 3]]))
    np.testing.assert_allclose(res.points[2], stage_fk(q[2]))
    assert res.ok.tolist() == [False, False, True, False]


def test_strict_fk_names_the_row_and_the_excess():
    with pytest.raises(JointLimitError, match=r"row 1\).*limits \[30.000°, 50.000°\].*by 18.800°") as exc:
        stage_fk_checked(np.array([[0.0, 0.7], [0.0, math.radians(68.8)]]), stage_name="top")
    assert exc.value.row == 1
    with pytest.raises(JointLimitError, match=r"row 0"):
        stage_fk_checked(np.array([[0.0, 40.0]]))


def test_singular_inside_the_limits_with_a_calibration():
    # dd1 = -4 mm moves the singular Δ to 2 asin(26/66) = 46.4°, inside the 50° limit
    errors = StageErrors(dd1=-4.0)
    q = np.array([[0.0, math.radians(48.0)], [0.0, math.radians(40.0)]])
    assert stage_joint_status(q, errors=errors).tolist() == ["singular", "ok"]
    with pytest.raises(SingularityError, match=r"row 0"):
        stage_fk_checked(q, errors=errors)


def test_status_broadcasts():
    q = np.zeros((3, 4, 2))
    q[..., 1] = 0.7
    assert stage_joint_status(q).shape == (3, 4)


def test_huge_target_gives_a_short_message():
    with pytest.raises(UnreachableError) as exc:
        stage_ik(np.array([1e300, 0.0]))
    assert "1e+300 mm from the disc centre" in str(exc.value) and len(str(exc.value)) < 300


def test_strict_fk_with_a_batch_of_error_sets_names_the_singular_row():
    # one joint pose, three error sets: dd1 = -4 mm makes Δ = 48° singular (row 1 only)
    errors = np.zeros((3, 7))
    errors[1, StageErrors.NAMES.index("dd1")] = -4.0
    q = np.array([0.0, math.radians(48.0)])
    assert stage_joint_status(q, errors=errors).tolist() == ["ok", "singular", "ok"]
    with pytest.raises(SingularityError, match=r"row 1\)") as exc:
        stage_fk_checked(q, errors=errors)
    with pytest.raises(SingularityError, match=r"row 1\)"):  # one pose per error set
        stage_fk_checked(np.broadcast_to(q, (3, 2)), errors=errors)
    # the margin is that of the failing row's own errors
    assert exc.value.value == pytest.approx(math.degrees(float(
        singularity_margin_rad(q, errors=StageErrors(dd1=-4.0)))))
