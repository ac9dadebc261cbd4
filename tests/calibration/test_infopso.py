"""InfoPSO itself (§3.2.4): group by group, in the order given, each step only moving its group."""

import numpy as np
import pytest

from trusbot.calibration import InfoPSOOptions, PSOOptions, infopso

_TRUTH = np.array([0.5, -0.2, 0.7, 0.1])


def _coupled(X):
    # a coupled quadratic (x0 with x2): sweeps are needed, as on the stage's valley
    d = np.atleast_2d(X) - _TRUTH
    return np.sum(d**2, axis=-1) + 0.8 * d[:, 0] * d[:, 2]


_BOUNDS = (-np.ones(4), np.ones(4))
_OPTIONS = InfoPSOOptions(pso=PSOOptions(n_particles=12, max_iter=80, patience=10), max_sweeps=8)


def test_infopso_recovers_a_coupled_optimum_group_by_group():
    res = infopso(_coupled, [[0, 1], [2, 3]], _BOUNDS, np.ones(4), options=_OPTIONS, rng=3)
    np.testing.assert_allclose(res.x, _TRUTH, atol=2e-3)
    assert res.success and res.nit >= 2


def test_each_step_moves_only_its_group_and_counts_every_evaluation():
    calls = []

    def fitness(X):
        calls.append(np.array(X, copy=True))
        return _coupled(X)
    res = infopso(fitness, [[0, 1], [2, 3]], _BOUNDS, np.ones(4), options=_OPTIONS, rng=4)
    assert res.nfev == sum(len(c) for c in calls)
    first_step = np.concatenate(calls[1:1 + res.steps[0].nit + 1])
    # the first step searches x0, x1 with x2, x3 held at their start (zero: not identified yet)
    assert np.all(first_step[:, 2:] == 0.0) and np.ptp(first_step[:, 0]) > 0


def test_the_trusbot_rule_never_lets_the_fitness_rise():
    res = infopso(_coupled, [[0, 1], [2, 3]], _BOUNDS, np.ones(4), options=_OPTIONS, rng=5)
    assert np.all(np.diff(res.history) <= 1e-15)


def test_same_seed_same_result():
    a = infopso(_coupled, [[0, 1], [2, 3]], _BOUNDS, np.ones(4), options=_OPTIONS, rng=6)
    b = infopso(_coupled, [[0, 1], [2, 3]], _BOUNDS, np.ones(4), options=_OPTIONS, rng=6)
    assert np.array_equal(a.x, b.x) and a.nfev == b.nfev


@pytest.mark.parametrize("groups", [[[1, 0], [3, 2]], [[2, 3], [0, 1]]])
def test_group_order_and_order_within_a_group_reach_the_same_optimum(groups):
    res = infopso(_coupled, groups, _BOUNDS, np.ones(4), options=_OPTIONS, rng=7)
    np.testing.assert_allclose(res.x, _TRUTH, atol=2e-3)
