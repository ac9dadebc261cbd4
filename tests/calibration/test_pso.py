import numpy as np
import pytest

from trusbot.calibration import PSOOptions, pso
from trusbot.calibration.pso import _reflect


def sphere(X):
    return 1.0 + np.sum((X - 0.25) ** 2, axis=1)


def test_pso_finds_minimum_and_reports_result_fields():
    res = pso(sphere, (np.full(4, -1.0), np.full(4, 1.0)), rng=3)
    np.testing.assert_allclose(res.x, 0.25, atol=1e-4)
    assert res.success and res.nit < 300 and res.nfev == 40 * (res.nit + 1)
    assert len(res.history) == res.nit + 1
    assert np.all(np.diff(res.history) <= 0)


def test_pso_evaluates_whole_swarm_in_one_call():
    shapes = []

    def fun(X):
        shapes.append(X.shape)
        return sphere(X)
    options = PSOOptions(n_particles=17, max_iter=5)
    pso(fun, (np.zeros(3), np.ones(3)), options=options, rng=0)
    assert set(shapes) == {(17, 3)} and len(shapes) == 6


def test_pso_is_deterministic_for_a_seed():
    a = pso(sphere, (np.full(2, -1.0), np.full(2, 1.0)), rng=5)
    b = pso(sphere, (np.full(2, -1.0), np.full(2, 1.0)), rng=5)
    c = pso(sphere, (np.full(2, -1.0), np.full(2, 1.0)), rng=6)
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.array_equal(a.x, c.x)


def test_pso_keeps_particles_in_bounds_and_handles_minimum_on_the_edge():
    seen = []

    def fun(X):
        seen.append(X.copy())
        return np.sum((X - 2.0) ** 2, axis=1)  # minimum outside the box
    res = pso(fun, (np.zeros(2), np.ones(2)), rng=1)
    allx = np.concatenate(seen)
    assert allx.min() >= 0.0 and allx.max() <= 1.0
    np.testing.assert_allclose(res.x, 1.0, atol=1e-3)


def test_non_finite_fitness_counts_as_worst():
    def fun(X):
        f = np.sum((X - 0.5) ** 2, axis=1)
        return np.where(X[:, 0] < 0, np.nan, f)  # half the box is "impossible geometry"
    res = pso(fun, (np.full(2, -1.0), np.full(2, 1.0)), rng=2)
    assert np.isfinite(res.fun)
    np.testing.assert_allclose(res.x, 0.5, atol=1e-3)


def test_reflection_mirrors_and_reverses_velocity():
    X = np.array([[1.3, -0.2]])
    V = np.array([[0.5, -0.4]])
    _reflect(X, V, np.zeros(2), np.ones(2))
    np.testing.assert_allclose(X, [[0.7, 0.2]])
    np.testing.assert_allclose(V, [[-0.5, 0.4]])


def test_velocity_is_clamped_to_vmax():
    trace = []
    options = PSOOptions(n_particles=10, max_iter=30, vmax_fraction=0.05, patience=100)

    def fun(X):
        trace.append(X.copy())
        return np.sum(X**2, axis=1)
    pso(fun, (np.full(2, -10.0), np.full(2, 10.0)), options=options, rng=0)
    steps = np.abs(np.diff(np.stack(trace), axis=0))
    assert steps.max() <= 0.05 * 20.0 * 2 + 1e-9  # a reflected step can at most double back


def test_pso_rejects_bad_bounds_and_options():
    with pytest.raises(ValueError, match="upper > lower"):
        pso(sphere, (np.ones(2), np.zeros(2)))
    with pytest.raises(ValueError, match="vmax_fraction"):
        PSOOptions(vmax_fraction=0.0)
