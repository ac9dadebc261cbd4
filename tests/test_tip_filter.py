"""The closed loop's needle filter against independent laws: the twin's exact arcs, sampling, quadrature."""

import numpy as np
import pytest
from scipy import integrate, stats

from trusbot.errors import ConfigError
from trusbot.tip_filter import (TipFilter, bend_transition, curvature_prior, gland_increment, needle_state,
                                sphere_radius)
from trusbot.tissue_ranges import CURVATURE_RANGE_PER_MM, GLAND_LENGTH_RANGE_MM, GLAND_SHIFT_RANGE_MM
from trusbot.twin.tissue import TissueModel, arc, gland_shift_mm, path_points


@pytest.mark.parametrize("C", [np.eye(3), np.diag([4.0, 0.25, 0.01]), np.diag([1.0, 1.0, 0.0]),
                               np.array([[0.3, 0.05, 0.0], [0.05, 0.05, 0.01], [0.0, 0.01, 0.02]])])
def test_sphere_radius_holds_95_percent_of_samples(C):
    # second law: the fraction of 200 000 Gaussian samples inside the sphere
    z = np.random.default_rng(3).multivariate_normal(np.zeros(3), C, 200_000)
    r = sphere_radius(C)
    assert np.mean(np.linalg.norm(z, axis=1) <= r) == pytest.approx(0.95, abs=0.003)
    assert r <= np.sqrt(stats.chi2.ppf(0.95, 3) * np.linalg.eigvalsh(C).max()) + 1e-12  # the largest semi-axis


def test_sphere_radius_closed_forms_and_refusals():
    assert sphere_radius(4.0 * np.eye(3)) == pytest.approx(2.0 * np.sqrt(stats.chi2.ppf(0.95, 3)), rel=1e-9)
    assert sphere_radius(np.diag([0.0, 9.0, 0.0]), 0.9) == pytest.approx(3.0 * np.sqrt(stats.chi2.ppf(0.9, 1)))
    assert sphere_radius(np.zeros((3, 3))) == 0.0
    with pytest.raises(ConfigError, match="confidence 1.0"):
        sphere_radius(np.eye(3), 1.0)
    with pytest.raises(ConfigError, match="3x3"):
        sphere_radius(np.eye(2))


def test_tip_filter_radius_is_the_sphere_and_the_semi_axis_bounds_it():
    f = TipFilter(np.zeros(3), np.diag([1.0, 0.01, 0.01]))
    assert f.radius_95_mm == pytest.approx(np.sqrt(stats.chi2.ppf(0.95, 1)), rel=0.02)  # one direction dominates
    assert f.semi_axis_95_mm == pytest.approx(np.sqrt(stats.chi2.ppf(0.95, 3)))


@pytest.mark.parametrize("kappa, length", [(1 / 500, 5.0), (1 / 3000, 10.0), (1 / 1200, 2.5)])
def test_bend_transition_follows_the_twins_arc(kappa, length):
    # second law: the twin's exact circular arc (Webster's model); the linear step is exact to O((κℓ)² ℓ)
    h = np.array([0.1, -0.05, -1.0])
    h /= np.linalg.norm(h)
    b = np.cross(h, [0.0, 1.0, 0.0])
    b /= np.linalg.norm(b)
    x = np.r_[1.0, 2.0, -150.0, h, kappa]
    y = bend_transition(length, b) @ x
    p, t = arc(x[:3], h, b, kappa, length)
    tol = (kappa * length) ** 2 * length
    assert np.allclose(y[:3], p, atol=tol) and np.allclose(y[3:6], t, atol=(kappa * length) ** 2)
    assert y[6] == kappa


def test_a_chain_of_steps_follows_the_twins_path_of_arcs():
    kappa = 1 / 600
    rotations = [0.0, 0.0, np.pi, 1.0, 1.0, -2.0]
    h0 = np.array([0.0, 0.0, -1.0])
    m1, m2 = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])  # needle_frame of −z
    x = np.r_[0.0, 0.0, -140.0, h0, kappa]
    for phi in rotations:
        x = bend_transition(5.0, np.cos(phi) * m1 + np.sin(phi) * m2) @ x
        x[3:6] /= np.linalg.norm(x[3:6])
    p, _ = path_points([0.0, 0.0, -140.0], h0, [5.0] * 6, rotations, kappa, [30.0])
    assert np.allclose(x[:3], p[0], atol=0.01)


def test_curvature_prior_is_the_log_uniform_ranges_moments():
    lo, hi = CURVATURE_RANGE_PER_MM
    pdf = lambda k: 1.0 / (k * np.log(hi / lo))  # noqa: E731
    m1 = integrate.quad(lambda k: k * pdf(k), lo, hi)[0]
    m2 = integrate.quad(lambda k: k * k * pdf(k), lo, hi)[0]
    mean, sd = curvature_prior((lo, hi))
    assert mean == pytest.approx(m1, rel=1e-9) and sd == pytest.approx(np.sqrt(m2 - m1 * m1), rel=1e-6)
    with pytest.raises(ConfigError, match="0 < lo < hi"):
        curvature_prior((1e-3, 1e-4))


def test_gland_increment_matches_tissues_drawn_from_the_ranges():
    # second law: the twin's own tissue draws and gland law, sampled
    shifts = np.array([[gland_shift_mm(s, t) for s in (10.0, 15.0)] for t in map(TissueModel.draw, range(4000))])
    inc = shifts[:, 1] - shifts[:, 0]
    mean, var = gland_increment(10.0, 5.0, GLAND_SHIFT_RANGE_MM, GLAND_LENGTH_RANGE_MM)
    assert mean == pytest.approx(inc.mean(), rel=0.03) and var == pytest.approx(inc.var(), rel=0.1)
    assert gland_increment(-20.0, 5.0, GLAND_SHIFT_RANGE_MM, GLAND_LENGTH_RANGE_MM) == (0.0, 0.0)  # still above


def test_needle_state_and_an_update_that_sees_the_heading_learns_it():
    f = needle_state(np.zeros(3), np.eye(3), [0.0, 0.0, -1.0], 0.01, 1e-3, 5e-4)
    assert f.x.shape == (7,) and np.allclose(np.sqrt(np.diag(f.P))[[0, 3, 4, 6]], [1.0, 0.01, 0.01, 5e-4])
    H = np.zeros((1, 7))
    H[0, 3] = 1.0
    before = f.P[3, 3]
    assert f.innovation_m2(H, [0.02], [[1e-4]]) == pytest.approx(0.02 ** 2 / (before + 1e-4))
    f.update(H, [0.02], [[1e-4]])
    assert f.P[3, 3] == pytest.approx(before * 1e-4 / (before + 1e-4)) and f.x[3] == pytest.approx(0.01)
    with pytest.raises(ConfigError, match="n >= 3"):
        TipFilter(np.zeros(2), np.eye(2))
