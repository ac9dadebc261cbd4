"""The serial parts' protocols: the probe grid and the needle poses × depths × rotations."""

import math

import numpy as np
import pytest

from trusbot import ConfigError
from trusbot.kinematics.assembly import needle_axis, stage_end_points
from trusbot.kinematics.robot import check_joint_limits
from trusbot.params import ProbeGeometry, RobotGeometry
from trusbot.protocols import needle_protocol, probe_protocol


def test_probe_grid_visits_every_pose_once_per_repetition_within_the_limits():
    p = probe_protocol()
    assert len(p) == 9 * 7 * 2 and p.marker_mm == (25.0, 0.0, 40.0)
    g = ProbeGeometry()
    lo_a, hi_a = g.rotation_limits_rad
    lo_s, hi_s = g.translation_limits_mm
    assert np.all((lo_a < p.joints[:, 0]) & (p.joints[:, 0] < hi_a))
    assert np.all((lo_s < p.joints[:, 1]) & (p.joints[:, 1] < hi_s))
    # 90 % of each range: ±81° and -42.5 ... 92.5 mm
    assert p.joints[:, 0].min() == pytest.approx(-math.radians(81.0))
    assert (p.joints[:, 1].min(), p.joints[:, 1].max()) == pytest.approx((-42.5, 92.5))
    for rep in (0, 1):
        rows = p.joints[p.labels["repetition"] == rep]
        assert len(np.unique(rows, axis=0)) == 63
    # the second repetition runs the grid backwards: every pose approached from both sides
    first, second = (p.joints[p.labels["repetition"] == r] for r in (0, 1))
    np.testing.assert_array_equal(first[::-1], second)


def test_probe_protocol_refuses_an_empty_grid():
    with pytest.raises(ConfigError, match="must all be >= 1"):
        probe_protocol(rotations=0)
    with pytest.raises(ConfigError, match="fraction"):
        probe_protocol(fraction=1.5)


def test_needle_protocol_poses_are_reachable_and_differ_in_direction():
    g = RobotGeometry()
    p = needle_protocol()
    assert len(p) == 7 * 6 * 4
    q = p.positioner_joints(g)
    assert q.shape == (7, 4)
    for pose in q:
        check_joint_limits(np.concatenate([[0.0, 0.0], pose, [0.0, 0.0]]), g)
    t1, t2 = stage_end_points(q, g)
    u = needle_axis(t1, t2)
    # the planned needle passes through each entry point
    for k in range(7):
        lam = (p.entries_mm[k, 2] - t2[k, 2]) / u[k, 2]
        np.testing.assert_allclose(t2[k] + lam * u[k], p.entries_mm[k], atol=1e-6)
    angles = np.degrees(np.arccos(np.clip(u @ u.T, -1, 1)))
    assert angles[np.triu_indices(7, 1)].min() > 5.0  # seven different needle directions
    np.testing.assert_allclose(p.depths_mm, [0, 20, 40, 60, 80, 100])
    np.testing.assert_allclose(np.diff(p.rotations_rad), math.pi / 2)
    lo, hi = g.needle.rotation_limits_rad
    assert lo < p.rotations_rad.min() and p.rotations_rad.max() < hi


def test_needle_rows_advance_the_needle_only_within_a_pose():
    p = needle_protocol()
    k, depth, rotation = p.rows()
    assert k.size == depth.size == rotation.size == len(p)
    assert np.all(np.diff(k) >= 0)
    for pose in range(7):
        d = depth[k == pose]
        assert np.all(np.diff(d) >= 0) and d[0] == 0.0 and d[-1] == 100.0


def test_the_default_probe_grid_is_justified_by_its_identifiability():
    """What the docstring claims: 3 x 2 poses already identify the ten parameters; the default grid
    determines them better (smallest scaled singular value 0.113 -> 0.400)."""
    from trusbot.calibration.serial_identifiability import probe_identifiability
    small = probe_identifiability(probe_protocol(rotations=3, translations=2, repetitions=1).joints)
    full = probe_identifiability(probe_protocol().joints)
    assert small.identifiable == full.identifiable and len(full.identifiable) == 10
    assert small.fitted_observability.condition_number == pytest.approx(108.6, abs=0.1)
    assert full.fitted_observability.condition_number == pytest.approx(140.7, abs=0.1)
    assert full.fitted_observability.singular_values.min() == pytest.approx(0.400, abs=0.001)
    assert small.fitted_observability.singular_values.min() == pytest.approx(0.113, abs=0.001)
    # one rotation cannot locate the axis: more is unidentifiable
    two = probe_identifiability(probe_protocol(rotations=1, translations=2, repetitions=1).joints)
    assert len(two.not_identifiable) > 2
