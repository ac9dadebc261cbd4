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


class TwoComponentToy:
    """Residuals (N, 2): component c is w_c (A_c x − b_c), design weights w (eq. 8's √α)."""

    def __init__(self, A, b, weights=(1.0, 1.0)):
        self.A, self.b = A, b  # (N, 2, p), (N, 2)
        self.n_params = A.shape[-1]
        self.residual_weights = np.asarray(weights, float)

    def residuals(self, x):
        x = np.asarray(x, float)
        return self.residual_weights * (np.einsum("nkp,...p->...nk", self.A, x) - self.b)

    def jacobian(self, x):
        return self.residual_weights[:, None] * self.A

    def __call__(self, X):
        r = self.residuals(X)
        return np.mean(np.sum(r * r, axis=-1), axis=-1)


def test_fit_map_floors_weighted_residuals_at_the_weighted_tracker_noise():
    # eq. 8's weights √α scale the residuals, not the tracker's noise: with noise below the
    # tracker's σ the scale is σ_t in the measurement's units, so the posterior is the unweighted
    # problem's at σ_t (before: floored at σ_t in weighted units, the covariance twice too large)
    rng = np.random.default_rng(3)
    A = rng.normal(size=(60, 2, 3))
    sigma_t, prior = 0.015, np.array([1.0, 2.0, 0.5])
    b = np.einsum("nkp,p->nk", A, [0.3, -0.2, 0.1]) + rng.normal(scale=0.3 * sigma_t, size=(60, 2))
    w = np.sqrt([0.5, 0.5])
    fit = fit_map(TwoComponentToy(A, b, w), prior, tracker_sigma_mm=sigma_t)
    AtA = np.einsum("nkp,nkq->pq", A, A)
    np.testing.assert_allclose(fit.cov, np.linalg.inv(AtA / sigma_t**2 + np.diag(prior**-2.0)), rtol=1e-6)
    assert fit.sigma == pytest.approx(sigma_t, rel=1e-9)


def test_fit_map_covariance_per_component_matches_monte_carlo():
    # one parameter seen only by a noisy component (1 mm), one only by an exact one (0.01 mm):
    # one pooled scale (0.64 mm) over-states the second's variance some 300-fold (its error is
    # then mostly the prior's shrinkage at that scale, which the sandwich keeps); the sandwich does not
    rng = np.random.default_rng(11)
    n, prior = 50, np.array([2.0, 2.0])
    A = np.zeros((n, 2, 2))
    A[:, 0, 0] = rng.uniform(0.5, 1.5, n)
    A[:, 1, 1] = rng.uniform(0.5, 1.5, n)
    noise = np.array([1.0, 0.01])
    errors, covs, pooled = [], [], None
    for _ in range(200):
        x = rng.normal(0.0, prior)
        b = np.einsum("nkp,p->nk", A, x) + rng.normal(size=(n, 2)) * noise
        toy = TwoComponentToy(A, b)
        fit = fit_map(toy, prior, tracker_sigma_mm=1e-3, covariance_per_component=True)
        errors.append(fit.x - x)
        covs.append(fit.cov)
        pooled = pooled if pooled is not None else fit_map(toy, prior, tracker_sigma_mm=1e-3).cov
    mc = np.var(np.array(errors), axis=0)
    predicted = np.diag(np.mean(covs, axis=0))
    np.testing.assert_allclose(predicted, mc, rtol=0.25)
    assert pooled[1, 1] > 100 * mc[1]  # what one scale gave
