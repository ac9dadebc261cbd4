import numpy as np
import pytest

from trusbot import Calibration
from trusbot.calibration import AssemblyFitness, StageFitness
from trusbot.kinematics import needle_point, stage_end_points, stage_fk


def test_stage_fitness_is_eq7(ideal):
    f = StageFitness(ideal.top)
    x = np.array([0.01, -0.02, 1.0, 0.5, 0.1, 0.3, -0.2])
    manual = np.mean(np.sum((ideal.top.xy_mm - stage_fk(ideal.top.joints, errors=x)) ** 2, axis=1))
    assert f(x[None])[0] == pytest.approx(manual, rel=1e-12)
    X = np.stack([x, np.zeros(7), x * 2])
    np.testing.assert_allclose(f(X), [f(X[i:i + 1])[0] for i in range(3)])


def test_stage_fitness_impossible_geometry_is_inf(ideal):
    x = np.zeros(7)
    x[3] = -25.0
    assert f_inf(StageFitness(ideal.top), x)


def f_inf(f, x):
    return np.isinf(f(x[None])[0])


def test_assembly_fitness_is_eq8_with_weights(ideal):
    stages = ideal.truth
    x = np.array([0.1, -0.1, -2.0, 0.05, 0.0, -4.0])
    for alpha1 in (0.5, 0.8):
        f = AssemblyFitness(ideal.assembly, stages=stages, alpha1=alpha1)
        from trusbot import AssemblyErrors
        cal = Calibration(stages.top, stages.bottom, AssemblyErrors.from_array(x))
        t1, t2 = stage_end_points(ideal.assembly.joints, calibration=cal)
        tip = needle_point(t1, t2, 70.0)
        manual = (alpha1 * np.sum((tip - ideal.assembly.tip_mm) ** 2)
                  + (1 - alpha1) * np.sum((t2 - ideal.assembly.ins_mm) ** 2)) / len(t2)
        assert f(x[None])[0] == pytest.approx(manual, rel=1e-12)


def test_assembly_jacobian_matches_finite_differences(ideal):
    f = AssemblyFitness(ideal.assembly, stages=ideal.truth, alpha1=0.7)
    x0 = np.array([0.1, -0.1, -2.0, 0.05, 0.0, -4.0])
    h = 1e-6
    fd = np.stack([(f.residuals(x0 + h * e) - f.residuals(x0 - h * e)) / (2 * h) for e in np.eye(6)], -1)
    np.testing.assert_allclose(f.jacobian(x0), fd, rtol=1e-6, atol=1e-7)


def test_assembly_fitness_rejects_bad_alpha(ideal):
    with pytest.raises(ValueError, match="alpha1"):
        AssemblyFitness(ideal.assembly, alpha1=1.5)


def test_map_with_one_residual_scale_per_component_finds_anisotropic_scatter():
    from trusbot.calibration.least_squares import fit_map
    from trusbot.tolerances import ManufacturingTolerances
    from trusbot.io.measurements import StageData
    from trusbot.kinematics.stage_fk import stage_fk
    from trusbot.params import StageErrors
    rng = np.random.default_rng(4)
    th1 = rng.uniform(-np.pi, np.pi, 400)
    q = np.stack([th1, th1 + rng.uniform(np.radians(32), np.radians(44), 400)], axis=-1)
    truth = StageErrors(0.01, -0.005, 0.5, 0.3, -0.2, 0.4, -0.3)
    xy = stage_fk(q, errors=truth) + rng.normal(0.0, [0.1, 0.5], (400, 2))
    fitness = StageFitness(StageData(q, xy))
    sd = ManufacturingTolerances().stage_sd()
    fit = fit_map(fitness, sd, sigma_per_component=True)
    assert fit.sigma_components == pytest.approx([0.1, 0.5], rel=0.1)
    pooled = fit_map(fitness, sd)
    assert pooled.sigma_components is None
    assert fit.sigma == pytest.approx(np.sqrt(np.mean(fit.sigma_components**2)))
    # weighting each axis by its own scale determines the parameters at least as well
    assert np.trace(fit.cov) < np.trace(pooled.cov)
