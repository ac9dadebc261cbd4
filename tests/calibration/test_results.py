"""One vocabulary: every solver returns a frozen SolverResult whose fields mean the same thing."""

import dataclasses

import numpy as np
import pytest

from trusbot.calibration import (CalibrationOptions, InfoPSOOptions, PSOOptions, StageFitness, calibrate_stage,
                                 fit_lm, fit_map, infopso, pso, stage_bounds)
from trusbot.calibration.solver_result import SolverResult

BASE = [f.name for f in dataclasses.fields(SolverResult)]


def _quadratic(X):
    return np.sum((np.atleast_2d(X) - 0.3) ** 2, axis=-1)


def _check(result, fitness):
    assert isinstance(result, SolverResult)
    assert [f.name for f in dataclasses.fields(result)][: len(BASE)] == BASE
    assert result.fun == pytest.approx(float(fitness(np.asarray(result.x)[None, :])[0]), rel=1e-9, abs=1e-15)
    assert result.nfev >= 1 and result.nit >= 1 and isinstance(result.message, str)
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.fun = 0.0


def test_pso_and_infopso_results():
    bounds = (np.zeros(3), np.ones(3))
    _check(pso(_quadratic, bounds, options=PSOOptions(n_particles=10, max_iter=50), rng=1), _quadratic)
    res = infopso(_quadratic, [[0], [1, 2]], bounds, np.ones(3),
                  options=InfoPSOOptions(pso=PSOOptions(n_particles=10, max_iter=40), max_sweeps=3), rng=1)
    _check(res, _quadratic)
    assert res.nit == len(res.history) - 1 and len(res.steps) == 2 * res.nit


@pytest.mark.parametrize("fit", [fit_lm, lambda f: fit_map(f, np.ones(7))])
def test_least_squares_results(ideal, fit):
    fitness = StageFitness(ideal.top)
    _check(fit(fitness), fitness)


@pytest.mark.parametrize("method", ["lm", "map", "pso", "infopso"])
def test_calibration_results(ideal, method):
    options = CalibrationOptions(pso=PSOOptions(n_particles=20, max_iter=60), infopso=InfoPSOOptions(max_sweeps=2))
    result = calibrate_stage(ideal.top, method, options=options, rng=2)
    fitness = StageFitness(ideal.top)
    _check(result, fitness)
    np.testing.assert_array_equal(result.x, result.parameters.as_array())
    assert result.average_error_mm == pytest.approx(np.sqrt(result.fun))
    if method in ("pso", "infopso"):  # the swarms stay in the box
        assert np.all(result.x >= stage_bounds()[0]) and np.all(result.x <= stage_bounds()[1])
    doc = result.to_dict()
    assert doc["nit"] == result.nit and doc["success"] == result.success


def test_evaluate_poses_and_covariance_report_are_dataclasses():
    from trusbot.calibration import CovarianceReport, PoseEvaluation, covariance_report, evaluate_poses
    joints = np.radians([[0.0, 40.0], [90.0, 125.0], [180.0, 215.0], [-90.0, -50.0], [45.0, 80.0],
                         [135.0, 168.0], [-135.0, -100.0], [-45.0, -8.0]])
    ev = evaluate_poses(joints)
    assert isinstance(ev, PoseEvaluation) and ev.poses == 8 and ev.value > 0 and ev.protocol_288_value > 0
    assert ev.to_dict()["observability"] == ev.observability.to_dict()
    rep = covariance_report(np.diag([4.0, 9.0]), ("a", "b"))
    assert isinstance(rep, CovarianceReport) and rep.std == {"a": 2.0, "b": 3.0}
    assert rep.correlation == [[1.0, 0.0], [0.0, 1.0]]


def test_infopso_and_pso_take_the_start_as_x0():
    bounds = (np.zeros(3), np.ones(3))
    opts = PSOOptions(n_particles=8, max_iter=20)
    res = infopso(_quadratic, [[0], [1, 2]], bounds, np.ones(3), x0=np.full(3, 0.3),
                  options=InfoPSOOptions(pso=opts, max_sweeps=1), rng=0)
    assert res.history[0] == 0.0  # the fitness at x0, before any sweep
    assert pso(_quadratic, bounds, options=opts, rng=0, x0=np.full(3, 0.3)).fun == 0.0
