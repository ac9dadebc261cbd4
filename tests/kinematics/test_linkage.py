"""The scissor linkage points (Fig. 10a) against the stage model and the paper's eq. (1)."""

import numpy as np
import pytest

from trusbot.kinematics import (LINKAGE_LINKS, positioner_linkage, stage_end_points, stage_fk,
                                stage_linkage_points)
from trusbot.params import Calibration, RobotGeometry, StageErrors, StageGeometry

GEOMETRY = StageGeometry()


def _joints(n=300, seed=0):
    rng = np.random.default_rng(seed)
    th1 = rng.uniform(-np.pi, np.pi, n)
    return np.stack([th1, th1 + rng.uniform(np.radians(30.0), np.radians(50.0), n)], axis=-1)


def _errors(seed=1):
    rng = np.random.default_rng(seed)
    return StageErrors(*rng.normal(0, [0.02, 0.02, 1.5, 1.0, 0.5, 0.5, 0.5]))


def _paper_eq1(th1, th2, d1, d2, r):
    """Eq. (1) exactly as printed (not the radial form stage_fk uses)."""
    c = 1.0 - np.cos(th2 - th1)
    k = (d1 + 2 * d2) * np.sqrt(1 - r**2 / (2 * d1**2) * c) / np.sqrt(2 * c)
    return np.stack([0.5 * r * (np.cos(th1) + np.cos(th2)) - k * (np.sin(th2) - np.sin(th1)),
                     0.5 * r * (np.sin(th1) + np.sin(th2)) + k * (np.cos(th2) - np.cos(th1))], axis=-1)


@pytest.mark.parametrize("errors", [None, _errors()])
def test_end_point_is_stage_fk(errors):
    q = _joints()
    pts = stage_linkage_points(q, GEOMETRY, errors)
    assert pts["T"].shape == (300, 2)
    np.testing.assert_allclose(pts["T"], stage_fk(q, GEOMETRY, errors), atol=1e-9, rtol=0)


def test_end_point_is_papers_eq1_with_modified_values():
    q = _joints()
    e = _errors()
    pts = stage_linkage_points(q, GEOMETRY, e)
    expected = _paper_eq1(q[:, 0] + e.dtheta1, q[:, 1] + e.dtheta2, GEOMETRY.d1_mm + e.dd1,
                          GEOMETRY.d2_mm + e.dd2, GEOMETRY.r_mm + e.dr) + [e.dx, e.dy]
    np.testing.assert_allclose(pts["T"], expected, atol=1e-9, rtol=0)


def test_arm_lengths_and_angles_are_the_models():
    q = _joints()
    e = _errors()
    r, d1, d2 = GEOMETRY.r_mm + e.dr, GEOMETRY.d1_mm + e.dd1, GEOMETRY.d2_mm + e.dd2
    p = stage_linkage_points(q, GEOMETRY, e)

    def dist(a, b):
        return np.linalg.norm(p[a] - p[b], axis=-1)

    np.testing.assert_allclose(p["O"], np.broadcast_to([e.dx, e.dy], (300, 2)), atol=1e-12)
    for name, theta in (("A", q[:, 0] + e.dtheta1), ("B", q[:, 1] + e.dtheta2)):
        np.testing.assert_allclose(dist(name, "O"), r, atol=1e-9)
        rel = p[name] - p["O"]
        np.testing.assert_allclose(np.cos(np.arctan2(rel[:, 1], rel[:, 0]) - theta), 1.0, atol=1e-12)
    for a, b, length in (("A", "C", d1), ("B", "C", d1), ("C", "D", d2), ("D", "T", d2),
                         ("T", "E", d2), ("E", "C", d2), ("A", "D", d1 + d2), ("B", "E", d1 + d2)):
        np.testing.assert_allclose(dist(a, b), length, atol=1e-9, err_msg=f"{a}{b}")


def test_links_are_the_four_arms():
    assert LINKAGE_LINKS == (("A", "D"), ("B", "E"), ("D", "T"), ("E", "T"))


def test_impossible_geometry_is_nan():
    # Δ beyond the singular 54.07°: the scissor cannot close
    p = stage_linkage_points(np.radians([0.0, 60.0]))
    assert np.isnan(p["C"]).all() and np.isnan(p["T"]).all()
    assert np.isfinite(p["A"]).all()


@pytest.mark.parametrize("calibration", [None, Calibration.paper_table5()])
def test_positioner_linkage_ends_are_t1_t2(calibration):
    geometry = RobotGeometry()
    q = np.concatenate([_joints(50, 3), _joints(50, 4)], axis=-1)
    link = positioner_linkage(q, geometry, calibration)
    t1, t2 = stage_end_points(q, geometry, calibration)
    np.testing.assert_allclose(link["top"]["T"], t1, atol=1e-9, rtol=0)
    np.testing.assert_allclose(link["bottom"]["T"], t2, atol=1e-9, rtol=0)
    cal = calibration or Calibration()
    for stage, z in (("top", geometry.z_t_mm + cal.assembly.dz_t),
                     ("bottom", geometry.z_b_mm + cal.assembly.dz_b)):
        for pts in link[stage].values():
            np.testing.assert_allclose(pts[..., 2], z)
