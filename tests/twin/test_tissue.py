"""The needle in tissue against Webster's ODE integrated numerically and against circle geometry."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from trusbot.errors import ConfigError
from trusbot.kinematics.needle import needle_frame
from trusbot.twin.tissue import (CURVATURE_RANGE_PER_MM, TissueModel, arc, gland_shift_mm, path_points)


def _hat(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def _webster(p0, R0, kappa, schedule):
    """Integrate dp/dt = R e3 v, dR/dt = R [κ v e1 + ω e3]^ (Webster et al. 2006) with RK45.

    ``schedule``: phases of (insertion speed v mm/s, spin ω rad/s, duration s).
    """
    y = np.concatenate([p0, R0.ravel()])
    for v, w, T in schedule:
        def f(_, y, v=v, w=w):
            R = y[3:].reshape(3, 3)
            return np.concatenate([R @ np.array([0, 0, v]), (R @ _hat([kappa * v, 0, w])).ravel()])
        y = solve_ivp(f, (0, T), y, rtol=1e-10, atol=1e-12).y[:, -1]
    return y[:3]


def test_chain_of_arcs_matches_websters_ode_with_a_spin_between():
    kappa = 1 / 60.0  # strongly curved so that the comparison is sensitive
    t = np.array([0.1, -0.05, -1.0])
    t /= np.linalg.norm(t)
    m1, m2 = needle_frame(t)
    # body frame: z = t, the tip turns towards −y_body; at rotation 0 that is m1
    y_body = -m1
    R0 = np.column_stack([np.cross(y_body, t), y_body, t])
    p0 = np.array([1.0, 2.0, -140.0])
    # insert 20 mm at rotation 0.4, spin to 2.0 (needle-only, no point moves), insert 25 mm
    phi0, phi1 = 0.4, 2.0
    # spin: rotation φ turns b from m1 towards m2; with x_body = −m2 that is ω = −dφ/dt
    R_start = R0 @ np.array([[np.cos(-phi0), -np.sin(-phi0), 0], [np.sin(-phi0), np.cos(-phi0), 0], [0, 0, 1]])
    got = path_points(p0, t, [20.0, 25.0], [phi0, phi1], kappa, [45.0])[0][0]
    ode = _webster(p0, R_start, kappa, [(10.0, 0.0, 2.0), (0.0, -(phi1 - phi0), 1.0), (5.0, 0.0, 5.0)])
    assert np.linalg.norm(got - ode) < 1e-6


def test_arc_has_the_stated_curvature_and_arc_length():
    kappa = CURVATURE_RANGE_PER_MM[1]
    s = np.linspace(0, 80, 81)
    p, tang = arc([0, 0, -140.0], [0, 0, -1.0], [0, 1.0, 0], kappa, s)
    # chord of arc length 1 mm is 2 sin(κ/2)/κ
    chords = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert np.allclose(chords, 2 * np.sin(kappa / 2) / kappa, atol=1e-12)
    # circumscribed circle of three points has radius 1/κ
    a, b, c = p[0], p[40], p[80]
    ab, bc, ca = np.linalg.norm(a - b), np.linalg.norm(b - c), np.linalg.norm(c - a)
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a))
    assert ab * bc * ca / (4 * area) == pytest.approx(1 / kappa, rel=1e-8)
    assert np.allclose(np.linalg.norm(tang, axis=1), 1.0)
    # deflection of order κ L²/2: 1.6 mm at 40 mm for a 0.5 m radius
    assert p[40, 1] == pytest.approx(kappa * 40**2 / 2, rel=1e-3)


def test_straight_needle_when_curvature_is_zero():
    p, _ = path_points([0, 0, -140.0], [0, 0.1, -1.0], [10.0, 30.0], [0.0, 3.0], 0.0, [40.0])
    d = np.array([0, 0.1, -1.0]) / np.linalg.norm([0, 0.1, -1.0])
    assert np.allclose(p[0], [0, 0, -140.0] + 40 * d, atol=1e-12)
    assert TissueModel.ideal().curvature_per_mm == 0 and TissueModel.ideal().gland_shift_mm == 0


def test_turning_the_bevel_half_a_turn_undoes_the_bend():
    # s arcs at φ and φ+π of equal length: the lateral offset of the second cancels the first's
    # heading change to first order; with the heading restored the tip lies on the entry line
    kappa = 1 / 800.0
    p, t = path_points([0, 0, 0], [0, 0, -1.0], [20.0, 40.0, 20.0], [0.0, np.pi, 0.0], kappa, [80.0])
    assert np.allclose(t[0], [0, 0, -1.0], atol=1e-12)
    assert np.hypot(p[0, 0], p[0, 1]) < 1e-9


def test_gland_shift_builds_up_and_is_refused_when_impossible():
    tissue = TissueModel(1e-3, 3.0, 20.0)
    assert gland_shift_mm(0.0, tissue) == 0.0
    assert gland_shift_mm(20.0, tissue) == pytest.approx(3.0 * (1 - np.exp(-1)))
    assert gland_shift_mm(1e6, tissue) == pytest.approx(3.0)
    with pytest.raises(ConfigError, match="curvature"):
        TissueModel(-1e-3)


def test_drawn_tissue_lies_in_the_ranges_and_depends_on_the_seed():
    a, b = TissueModel.draw(1), TissueModel.draw(2)
    assert a != b and TissueModel.draw(1) == a
    for t in (a, b):
        assert CURVATURE_RANGE_PER_MM[0] <= t.curvature_per_mm <= CURVATURE_RANGE_PER_MM[1]
