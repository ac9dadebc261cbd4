"""Pure error and lack of fit, grouped cross-validation, the compliance fitness (synthetic data)."""

import numpy as np
import pytest
from scipy.stats import f as f_dist

from trusbot.calibration.compliance import (StageComplianceFitness, cross_validate, fold_assignment,
                                            lack_of_fit, replicate_groups)
from trusbot.errors import TrusbotError
from trusbot.io.measurements import StageData
from trusbot.kinematics.compliance import StageCompliance, deflected_stage_fk
from trusbot.params import StageErrors
from trusbot.protocols import single_stage_protocol


def _replicated(n_poses=60, reps=3, k=2, sigma=0.1, offset=0.0, seed=0):
    rng = np.random.default_rng(seed)
    groups = np.repeat(np.arange(n_poses), reps)
    systematic = offset * rng.standard_normal((n_poses, k))
    return systematic[groups] + sigma * rng.standard_normal((groups.size, k)), groups, systematic


def test_pure_error_and_f_test_by_hand():
    r, g, _ = _replicated(n_poses=4, reps=3, k=2, offset=0.3, seed=3)
    out = lack_of_fit(r, g, n_params=2)
    means = np.array([r[g == i].mean(0) for i in range(4)])
    ss_pe = sum(np.sum((r[g == i] - means[i]) ** 2) for i in range(4))
    ss_lof = np.sum(3 * means**2)
    assert ss_pe + ss_lof == pytest.approx(np.sum(r * r))  # the SSR splits exactly
    F = (ss_lof / (4 * 2 - 2)) / (ss_pe / ((12 - 4) * 2))
    assert out.f_statistic == pytest.approx(F)
    assert out.lack_of_fit_p == pytest.approx(f_dist.sf(F, 6, 16))
    assert out.dof_pure == 16 and out.dof_lack == 6


def test_noise_only_is_repeatability_and_a_systematic_offset_is_flagged():
    r, g, _ = _replicated(sigma=0.1, offset=0.0, seed=1)
    noise = lack_of_fit(r, g, n_params=0)
    assert np.allclose(noise.pure_error_mm, 0.1, rtol=0.15)
    assert noise.lack_of_fit_p > 0.01 and not noise.systematic
    assert "not significantly systematic" in noise.describe()
    r, g, systematic = _replicated(sigma=0.1, offset=0.4, seed=2)
    biased = lack_of_fit(r, g, n_params=0)
    assert np.allclose(biased.pure_error_mm, 0.1, rtol=0.15)
    assert biased.lack_of_fit_p < 1e-6 and biased.systematic
    np.testing.assert_allclose(biased.lack_of_fit_mm, np.sqrt(np.mean(systematic**2, axis=0)), rtol=0.15)
    assert "is systematic (p < 1e-6)" in biased.describe()


def test_no_replicates_gives_no_test():
    r = np.random.default_rng(0).standard_normal((20, 2))
    assert lack_of_fit(r, np.arange(20), n_params=7) is None


def test_replicate_groups_from_labels_or_equal_joints():
    proto = single_stage_protocol()
    q = proto.commanded_joints()
    labels = {k: [str(int(v)) for v in vals] for k, vals in proto.labels.items()}
    by_label = replicate_groups(q, labels)
    by_joints = replicate_groups(q)
    assert np.unique(by_label).size == 96 == np.unique(by_joints).size
    # the same partition whichever way it was found
    assert all(np.unique(by_joints[by_label == g]).size == 1 for g in np.unique(by_label))


def test_folds_keep_the_repetitions_of_a_pose_together():
    groups = np.repeat(np.arange(23), 3)
    folds = fold_assignment(groups, k=5, rng=4)
    for g in range(23):
        assert np.unique(folds[groups == g]).size == 1
    sizes = np.bincount(folds)
    assert sizes.max() - sizes.min() <= 3 and sizes.size == 5
    with pytest.raises(TrusbotError, match="at least 5 distinct poses, got 3"):
        fold_assignment(np.repeat(np.arange(3), 3), k=5)


def _fit_predict(gain):
    rng = np.random.default_rng(0)
    truth = rng.standard_normal((100, 2))

    def fit_predict(model, train, test):
        return truth[test] * (1.0 - gain if model == "compliance" else 1.0)
    return fit_predict


def test_cross_validation_takes_the_richer_model_only_when_clearly_better():
    groups = np.arange(100)
    better = cross_validate(_fit_predict(0.5), groups, k=5)
    assert better.chosen == "compliance" and "better per fold" in better.reason
    same = cross_validate(_fit_predict(0.0), groups, k=5)
    assert same.chosen == "kinematic" and "not more than the fold-to-fold noise" in same.reason
    worse = cross_validate(_fit_predict(-0.2), groups, k=5)
    assert worse.chosen == "kinematic"
    # 1 % better in every fold (no fold-to-fold noise at all) is under the 2 % worth three parameters
    slight = cross_validate(_fit_predict(0.01), groups, k=5)
    assert slight.chosen == "kinematic" and slight.threshold_mm == pytest.approx(
        0.02 * np.mean(slight.fold_rms_mm["kinematic"]))
    doc = better.to_dict()
    assert set(doc["held_out_rms_mm"]) == {"kinematic", "compliance"} and len(doc["fold_rms_mm"]["kinematic"]) == 5


def test_compliance_fitness_jacobian_matches_finite_differences():
    q = single_stage_protocol().commanded_joints()[::5]
    x = np.concatenate([StageErrors(0.01, -0.01, 1.0, 0.5, -0.2, 0.3, -1.0).as_array(),
                        StageCompliance(3e-5, -6e-5, 0.1).as_array()])
    data = StageData(q, deflected_stage_fk(q, errors=x[:7], compliance=x[7:]) + 0.01)
    fitness = StageComplianceFitness(data)
    J = fitness.jacobian(x)
    steps = np.array([1e-6] * 7 + [1e-9, 1e-9, 1e-5])
    fd = np.stack([(fitness.residuals(x + h * e) - fitness.residuals(x - h * e)) / (2 * h)
                   for e, h in zip(np.eye(10), steps)], axis=-1)
    # the deflection's kinematic columns are forward differences (~1e-5 relative)
    np.testing.assert_allclose(J, fd, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(fitness.residuals(x), -0.01, atol=1e-12)  # model − measurement
    swarm = fitness(np.stack([x, np.zeros(10)]))  # the batch path agrees with the single one
    assert swarm[0] == pytest.approx(np.mean(np.sum(fitness.residuals(x) ** 2, -1)))
