import numpy as np
import pytest

from trusbot.errors import ConfigError, UnreachableError
from trusbot.kinematics.compliance import (StageCompliance, compliance_of, deflected_stage_fk, deflected_stage_ik,
                                           deflection_jacobian, stage_deflection, without_compliance)
from trusbot.kinematics.stage_fk import stage_fk
from trusbot.kinematics.stage_ik import stage_ik
from trusbot.params import Calibration, StageErrors, StageGeometry
from trusbot.protocols import single_stage_protocol
from trusbot.twin.scenarios import LoadLaw

GEOMETRY = StageGeometry()
ERRORS = StageErrors(-0.012, -0.015, 1.466, 0.966, -0.009, 0.3541, -1.7521)
COMP = StageCompliance(cf_x=2.4e-5, cf_y=-6.8e-5, c_asym=0.2)


def _joints():
    return single_stage_protocol().commanded_joints()[::7]


def test_deflection_is_the_linear_limit_of_springs_at_the_drives():
    """Independent: the twin's fixed-point equilibrium of two torsional springs, small load."""
    q = _joints()
    k1, k2, load, direction = 1.0e5, 1.5e5, 0.05, -70.0
    law = LoadLaw(load_n=load, direction_deg=direction, stiffness_nmm_per_rad=(k1, k2))
    twist = law.twist(q, GEOMETRY, ERRORS)
    springs = stage_fk(q + twist, GEOMETRY, ERRORS) - stage_fk(q, GEOMETRY, ERRORS)
    c1, c2 = 1 / k1, 1 / k2
    g = 0.5 * (c1 + c2) * law.force()
    model = stage_deflection(q, GEOMETRY, ERRORS, StageCompliance(g[0], g[1], (c1 - c2) / (c1 + c2)))
    assert np.max(np.abs(springs)) > 1e-4
    # equal to first order: what is left is second order in the twist (~1e-3 of the largest)
    np.testing.assert_allclose(model, springs, rtol=0, atol=2e-3 * np.max(np.abs(springs)))


def test_jacobian_matches_finite_differences_of_the_deflected_model():
    q = _joints()
    x = np.concatenate([ERRORS.as_array(), COMP.as_array()])
    J = deflection_jacobian(q, GEOMETRY, x[:7], x[7:])
    J[..., :7] += np.stack([(stage_fk(q, GEOMETRY, x[:7] + e) - stage_fk(q, GEOMETRY, x[:7] - e)) / 2e-6
                            for e in np.eye(7) * 1e-6], axis=-1)
    steps = np.array([1e-6] * 7 + [1e-9, 1e-9, 1e-5])
    fd = np.stack([(deflected_stage_fk(q, GEOMETRY, (x + h * e)[:7], (x + h * e)[7:])
                    - deflected_stage_fk(q, GEOMETRY, (x - h * e)[:7], (x - h * e)[7:])) / (2 * h)
                   for e, h in zip(np.eye(10), steps)], axis=-1)
    # the deflection's kinematic columns are forward differences (~1e-5 relative)
    np.testing.assert_allclose(J, fd, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("shape", [(), (1,), (5,), (3, 1)])
def test_batches_equal_a_loop_of_single_calls(shape):
    q = np.resize(_joints(), shape + (2,)) if shape else _joints()[3]
    batch = deflected_stage_fk(q, GEOMETRY, ERRORS, COMP)
    flat = q.reshape(-1, 2)
    loop = np.array([deflected_stage_fk(p, GEOMETRY, ERRORS, COMP) for p in flat]).reshape(batch.shape)
    np.testing.assert_allclose(batch, loop, rtol=0, atol=1e-12)
    assert batch.shape == np.shape(q)


def test_no_compliance_is_the_rigid_model():
    q = _joints()
    np.testing.assert_array_equal(deflected_stage_fk(q, GEOMETRY, ERRORS, None), stage_fk(q, GEOMETRY, ERRORS))
    assert not np.any(stage_deflection(q, GEOMETRY, ERRORS, None))


def test_deflection_is_largest_near_the_hinged_circle_centre():
    """The paper's Fig. 19: the top stage is worse near the centre (the scissor nearly closed)."""
    q = single_stage_protocol().commanded_joints()
    radius = np.linalg.norm(stage_fk(q), axis=-1)
    size = np.linalg.norm(stage_deflection(q, GEOMETRY, None, StageCompliance(cf_y=-5e-5)), axis=-1)
    assert size[radius < 10].mean() > 2.0 * size[radius > 30].mean()


def test_deflected_ik_reaches_the_target_with_the_deflected_model():
    q = _joints()
    p = stage_fk(q, GEOMETRY, ERRORS)
    sol = deflected_stage_ik(p, GEOMETRY, ERRORS, COMP, branch="negative")
    np.testing.assert_allclose(deflected_stage_fk(sol.joints, GEOMETRY, ERRORS, COMP), p, atol=1e-9)
    rigid = stage_ik(p, GEOMETRY, ERRORS, branch="negative")
    assert np.max(np.abs(sol.joints - rigid.joints)) > 1e-4  # it compensates
    same = deflected_stage_ik(p, GEOMETRY, ERRORS, None, branch="negative")
    np.testing.assert_array_equal(same.joints, rigid.joints)


def test_deflected_ik_refuses_a_point_out_of_reach():
    with pytest.raises(UnreachableError, match="reach"):
        deflected_stage_ik(np.array([500.0, 0.0]), GEOMETRY, ERRORS, COMP)
    loose = deflected_stage_ik(np.array([[500.0, 0.0], [10.0, 5.0]]), GEOMETRY, ERRORS, COMP, strict=False)
    assert loose.reachable.tolist() == [False, True]


def test_calibration_meta_round_trip():
    cal = Calibration(meta={"compliance": {"top": {"parameters": COMP.as_dict()}}})
    assert compliance_of(cal, "top") == COMP
    assert compliance_of(cal, "bottom") is None
    assert compliance_of(without_compliance(cal), "top") is None
    assert compliance_of(None, "top") is None


def test_asymmetry_outside_its_range_is_refused():
    with pytest.raises(ConfigError, match="c_asym = 1.2 must lie in"):
        StageCompliance(c_asym=1.2)
    assert StageCompliance(cf_x=0.0, cf_y=-1.0).load_direction_deg == pytest.approx(-90.0)


def test_the_views_draw_the_loaded_linkage_ending_at_the_deflected_t():
    from trusbot.kinematics.assembly import positioner_linkage, stage_end_points
    from trusbot.kinematics.compliance import drive_twist
    cal = Calibration(top=ERRORS, meta={"compliance": {"top": {"parameters": COMP.as_dict()}}})
    q = np.concatenate([_joints()[4], _joints()[9]])
    t1, t2 = stage_end_points(q, calibration=cal)
    links = positioner_linkage(q, calibration=cal)
    np.testing.assert_allclose(links["top"]["T"], t1, atol=1e-12)
    np.testing.assert_allclose(links["bottom"]["T"], t2, atol=1e-12)
    rigid = positioner_linkage(q, calibration=without_compliance(cal))
    assert np.linalg.norm(links["top"]["C"] - rigid["top"]["C"]) > 1e-3  # the scissor itself moved
    twist = drive_twist(q[:2], GEOMETRY, ERRORS, COMP)
    linear = stage_deflection(q[:2], GEOMETRY, ERRORS, COMP)
    moved = stage_fk(q[:2] + twist, GEOMETRY, ERRORS) - stage_fk(q[:2], GEOMETRY, ERRORS)
    assert np.linalg.norm(linear) > 1.0  # near the centre: a large deflection, equal to first order
    np.testing.assert_allclose(moved, linear, atol=0.05 * np.linalg.norm(linear))
