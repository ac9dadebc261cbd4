"""The swarm fitness of eq. (7) by angle addition (numpy and the optional compiled loop)
agrees with eq. (3) evaluated point by point through stage_fk."""

import numpy as np
import pytest

from trusbot import Calibration, StageGeometry
from trusbot.calibration import StageFitness
from trusbot.calibration import stage_fitness_kernel as sfk
from trusbot.io.measurements import StageData
from trusbot.kinematics import stage_fk


def _data(n=288, seed=0, geometry=StageGeometry()):
    rng = np.random.default_rng(seed)
    th1 = rng.uniform(-np.pi, np.pi, n)
    q = np.stack([th1, th1 + np.radians(rng.uniform(30, 50, n))], axis=-1)
    xy = stage_fk(q, geometry, Calibration.paper_table5().top) + rng.normal(0, 0.3, (n, 2))
    return StageData(joints=q, xy_mm=xy)


def _swarm(n=28, seed=1):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 7)) * [0.02, 0.02, 2.0, 1.5, 1.0, 2.0, 2.0]


def _rel_diff(a, b):
    """Largest relative difference; both must be inf at the same particles."""
    assert np.array_equal(np.isinf(a), np.isinf(b))
    ok = np.isfinite(b)
    assert ok.sum() >= len(b) // 2
    return np.max(np.abs(a[ok] - b[ok]) / b[ok])


def _reference(fitness, X):
    r = stage_fk(fitness.joints, fitness.geometry, X[:, None, :]) - fitness.measured
    value = np.mean(np.sum(r * r, axis=-1), axis=-1)
    return np.where(np.isfinite(value), value, np.inf)


@pytest.mark.parametrize("geometry", [StageGeometry(), StageGeometry(r_mm=70.0, d1_mm=33.0)])
def test_numpy_angle_addition_agrees_with_eq3(geometry):
    f = StageFitness(_data(geometry=geometry), geometry)
    X = _swarm()
    ref = _reference(f, X)
    assert _rel_diff(sfk.stage_fitness_numpy(X, f.poses), ref) < 1e-12


def test_fitness_call_agrees_with_eq3_whichever_kernel():
    f = StageFitness(_data())
    X = _swarm()
    ref = _reference(f, X)
    assert _rel_diff(f(X), ref) < 1e-12
    # the average error of the truth is the noise level
    truth = Calibration.paper_table5().top.as_array()[None]
    assert np.sqrt(f(truth)[0]) == pytest.approx(0.3 * np.sqrt(2), rel=0.15)


def test_compiled_kernel_agrees_with_numpy_fallback():
    pytest.importorskip("numba")
    sfk.compiled_kernel.cache_clear()
    try:
        kernel = sfk.compiled_kernel()
        assert kernel is not None
        f = StageFitness(_data(seed=3))
        X = _swarm(40, seed=4)
        fast = sfk.stage_fitness(X, f.poses)
        slow = sfk.stage_fitness_numpy(X, f.poses)
        assert _rel_diff(fast, slow) < 1e-12
    finally:
        sfk.compiled_kernel.cache_clear()


def test_numba_switched_off_by_environment(monkeypatch):
    monkeypatch.setenv("TRUSBOT_NUMBA", "0")
    sfk.compiled_kernel.cache_clear()
    try:
        assert sfk.compiled_kernel() is None
        f = StageFitness(_data())
        X = _swarm()
        assert np.array_equal(f(X), sfk.stage_fitness_numpy(X, f.poses))
    finally:
        sfk.compiled_kernel.cache_clear()


def test_impossible_geometry_is_inf_in_both():
    f = StageFitness(_data())
    X = np.zeros((3, 7))
    X[1, 2] = 40.0  # r sin(Δ/2) > d1 somewhere: NaN residuals
    for value in (f(X), sfk.stage_fitness_numpy(X, f.poses), _reference(f, X)):
        assert np.isinf(value[1]) and np.all(np.isfinite(value[[0, 2]]))


def test_one_particle():
    f = StageFitness(_data())
    x = _swarm(1)
    assert f(x).shape == (1,)
    assert f(x)[0] == pytest.approx(_reference(f, x)[0], rel=1e-12)


def test_numpy_form_in_blocks_equals_one_block(monkeypatch):
    f = StageFitness(_data(n=2000, seed=7))
    X = _swarm(30, seed=8)
    whole = sfk.stage_fitness_numpy(X, f.poses)
    monkeypatch.setattr(sfk, "_NUMPY_BLOCK", 30 * 97)  # ragged blocks of 97 poses
    blocks = sfk.stage_fitness_numpy(X, f.poses)
    assert _rel_diff(blocks, whole) < 1e-12
    assert _rel_diff(blocks, _reference(f, X)) < 1e-12
