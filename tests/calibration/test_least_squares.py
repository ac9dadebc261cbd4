"""fit_lm and fit_map of calibration/least_squares.py."""

import numpy as np
import pytest

from trusbot.calibration import StageFitness
from trusbot.calibration.least_squares import fit_lm, fit_map
from trusbot.tolerances import ManufacturingTolerances


class LinearToy:
    """A fitness with residuals A x − b: least squares has the closed form of lstsq."""

    def __init__(self, A, b):
        self.A, self.b = A, b
        self.n_params = A.shape[1]

    def residuals(self, x):
        return self.A @ np.asarray(x, float) - self.b

    def jacobian(self, x):
        return self.A

    def __call__(self, X):
        r = np.asarray(X, float) @ self.A.T - self.b
        return np.mean(r * r, axis=-1)


@pytest.fixture
def toy():
    rng = np.random.default_rng(7)
    A = rng.normal(size=(40, 4)) * [1.0, 10.0, 0.1, 3.0]
    b = A @ np.array([0.5, -2.0, 7.0, 0.0]) + rng.normal(scale=0.3, size=40)
    return LinearToy(A, b)


def test_fit_lm_on_a_linear_problem_equals_numpy_lstsq(toy):
    fit = fit_lm(toy, ftol=1e-14, xtol=1e-14, gtol=1e-14)
    x, ssr, *_ = np.linalg.lstsq(toy.A, toy.b, rcond=None)
    np.testing.assert_allclose(fit.x, x, rtol=1e-8, atol=1e-10)
    assert fit.success and fit.dof == 40 - 4
    assert fit.sigma ** 2 == pytest.approx(ssr[0] / 36, rel=1e-8)
    np.testing.assert_allclose(fit.cov, ssr[0] / 36 * np.linalg.inv(toy.A.T @ toy.A), rtol=1e-6)
    assert fit.fun == pytest.approx(ssr[0] / 40, rel=1e-8)


def test_fit_lm_result_does_not_depend_on_the_start(toy):
    a = fit_lm(toy, ftol=1e-14, xtol=1e-14, gtol=1e-14)
    b = fit_lm(toy, x0=np.array([5.0, 5.0, -5.0, 1.0]), ftol=1e-14, xtol=1e-14, gtol=1e-14)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-8, atol=1e-10)


def test_fit_map_with_vague_priors_on_a_linear_problem_equals_lstsq(toy):
    fit = fit_map(toy, np.full(4, 1e6), tracker_sigma_mm=1e-6)
    x, *_ = np.linalg.lstsq(toy.A, toy.b, rcond=None)
    np.testing.assert_allclose(fit.x, x, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("stage", ["top", "bottom"])
def test_fit_map_recovers_known_errors_from_ideal_twin_data_within_3_sigma(ideal, stage):
    truth = ideal.truth.stage(stage).as_array()
    assert np.any(np.abs(truth) > 0.1)  # there is something to recover
    fit = fit_map(StageFitness(ideal.stage(stage)), ManufacturingTolerances().stage_sd())
    sd = np.sqrt(np.diag(fit.cov))
    assert np.all(np.abs(fit.x - truth) <= 3.0 * sd), (fit.x - truth) / sd
    # the centre offset, which no other parameter trades against, to a hundredth of a mm
    np.testing.assert_allclose(fit.x[5:], truth[5:], atol=0.01)
    # and the residual scale is the tracker's, not a model error
    assert fit.sigma < 0.05
