"""StageFitness residuals and Jacobian for one error vector (angle addition) equal eq. (3)
through stage_fk and stage_jacobian_errors, and the Jacobian matches finite differences."""

import numpy as np
import pytest

from trusbot import StageErrors
from trusbot.calibration import StageFitness
from trusbot.io.measurements import StageData
from trusbot.kinematics import stage_fk, stage_jacobian_errors

X = np.array([0.01, -0.02, 1.5, -0.8, 0.6, 1.2, -0.7])


@pytest.fixture()
def fitness():
    rng = np.random.default_rng(0)
    th1 = rng.uniform(-np.pi, np.pi, 288)
    q = np.stack([th1, th1 + np.radians(rng.uniform(30, 50, 288))], axis=-1)
    return StageFitness(StageData(joints=q, xy_mm=stage_fk(q) + rng.normal(0, 0.2, (288, 2))))


@pytest.mark.parametrize("x", [np.zeros(7), X])
def test_residuals_and_jacobian_equal_the_kinematics(fitness, x):
    ref = stage_fk(fitness.joints, errors=StageErrors.from_array(x)) - fitness.measured
    assert np.max(np.abs(fitness.residuals(x) - ref)) < 1e-12
    assert np.max(np.abs(fitness.jacobian(x) - stage_jacobian_errors(fitness.joints, errors=x))) < 1e-10


def test_jacobian_matches_central_differences(fitness):
    J = fitness.jacobian(X)
    for k in range(7):
        h = 1e-6 if k < 2 else 1e-4
        e = np.zeros(7)
        e[k] = h
        fd = (fitness.residuals(X + e) - fitness.residuals(X - e)) / (2 * h)
        assert np.max(np.abs(J[..., k] - fd)) < 1e-5 * max(1.0, np.max(np.abs(fd)))


def test_swarm_residuals_keep_their_shape(fitness):
    assert fitness.residuals(np.stack([X, X])[:, None, :]).shape == (2, 1, 288, 2)
    assert fitness.residuals(np.stack([X, 2 * X])).shape == (2, 288, 2)
