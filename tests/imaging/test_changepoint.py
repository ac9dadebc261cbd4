"""The change-point tools against brute force, a closed form and a Monte Carlo of the estimator."""

import numpy as np
import pytest

from trusbot.imaging.changepoint import changepoint_sd, integrated_correlation, max_sum_run


def test_max_sum_run_is_the_brute_force_best_run():
    rng = np.random.default_rng(3)
    for n in (1, 2, 7, 40):
        for _ in range(20):
            g = rng.standard_normal(n) - 0.3
            first, last, total = max_sum_run(g)
            best = max((g[i: j + 1].sum(), i, j) for i in range(n) for j in range(i, n))
            assert total == pytest.approx(best[0]) and g[first: last + 1].sum() == pytest.approx(best[0])


def test_integrated_correlation_of_an_ar1_process_is_its_closed_form():
    rng = np.random.default_rng(4)
    rho = 0.6
    e = rng.standard_normal((200, 400))
    x = np.zeros_like(e)
    for k in range(1, e.shape[1]):
        x[:, k] = rho * x[:, k - 1] + e[:, k]
    # 1 + 2 Σ ρ^k = (1 + ρ) / (1 − ρ) = 4
    assert integrated_correlation(x[:, 50:], 30) == pytest.approx((1 + rho) / (1 - rho), rel=0.1)
    assert integrated_correlation(rng.standard_normal((50, 300)), 10) == pytest.approx(1.0, abs=0.1)


def test_changepoint_sd_matches_a_monte_carlo_of_the_likelihood_argmax():
    rng = np.random.default_rng(5)
    delta, side, trials = 1.5, 60, 3000
    x = rng.standard_normal((trials, 2 * side))
    x[:, :side] += delta
    c = np.cumsum(delta * x - 0.5 * delta * delta, axis=1)
    err = np.argmax(c, axis=1) - (side - 1)
    assert err.std() == pytest.approx(changepoint_sd(delta, 1.0), rel=0.15)
