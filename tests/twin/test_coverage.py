"""The predicted 95 % tip-error ellipsoid holds on twin robots (the full study: bench/uncertainty.py)."""

import numpy as np
import pytest
from scipy import stats

from trusbot.protocols import single_stage_protocol
from trusbot.twin.coverage import coverage_study, draw_truth


@pytest.mark.slow
def test_the_95_percent_ellipsoid_covers_93_to_97_percent_of_true_tips():
    # 36 robots, paper scenario (unmodeled sag, backlash, repeatability), one repetition of
    # the radial protocol to keep the test short; whole chain: true probe and needle errors
    # drawn too, MAP calibrations of the stages, the assembly and the needle driver, needle-tip
    # fiducials and registration, targets picked in the image, driven on the twin
    r = coverage_study(range(36), scenario="paper", n_targets=10,
                       stage_protocol=single_stage_protocol(repetitions=1))
    assert r.mahalanobis2.size == 360 - r.unreachable
    assert 0.93 <= r.coverage <= 0.97, r.to_dict()
    # a budget that ignored the pose scatter would fail: the true errors are far outside it
    assert np.median(r.error_mm) > 0.5 and np.median(r.radius_95_mm) > np.median(r.error_mm)


def test_drawn_truths_follow_the_tolerances():
    rng = np.random.default_rng(0)
    x = np.array([draw_truth(rng).top.as_array() for _ in range(400)])
    assert np.allclose(x.std(axis=0), [0.02, 0.02, 2.0, 1.5, 1.0, 2.0, 2.0], rtol=0.15)
    assert stats.ttest_1samp(x, 0.0).pvalue.min() > 1e-3


def test_drawn_serial_truths_follow_the_tolerances_and_keep_the_positioner():
    from trusbot.calibration import ManufacturingTolerances
    tol = ManufacturingTolerances()
    cals = [draw_truth(np.random.default_rng([i, 1]), serial_rng=np.random.default_rng([i, 2])) for i in range(400)]
    needle = np.array([c.needle.as_array() for c in cals])
    probe = np.array([c.probe.as_array() for c in cals])
    assert np.allclose(needle.std(axis=0), tol.needle_sd(), rtol=0.15)
    assert np.allclose(probe.std(axis=0), tol.probe_sd(), rtol=0.15)
    plain = draw_truth(np.random.default_rng([7, 1]))
    assert not np.any(plain.needle.as_array()) and not np.any(plain.probe.as_array())
    assert np.array_equal(plain.top.as_array(), cals[7].top.as_array())
    assert np.array_equal(plain.assembly.as_array(), cals[7].assembly.as_array())


@pytest.mark.slow
def test_sagittal_image_targets_are_covered_with_the_probe_calibrated():
    # targets picked in the probe's sagittal image: the lesion where the true probe puts the
    # image point; the probe and the needle driver calibrated on the twin (MAP), no registration
    r = coverage_study(range(36), scenario="paper", n_targets=10, targets="sagittal",
                       stage_protocol=single_stage_protocol(repetitions=1))
    assert r.mahalanobis2.size == 360 - r.unreachable
    assert 0.93 <= r.coverage <= 0.97, r.to_dict()


def test_an_uncalibrated_probe_is_not_silently_covered(monkeypatch):
    # the same robots without the serial calibrations: the budget takes the tolerances (the
    # prior the truths are drawn from), so it still covers them, with a larger radius, where
    # leaving the probe and needle out of the budget would not
    import trusbot.twin.coverage as coverage
    seeds = range(6)
    kw = dict(scenario="ideal", n_targets=6, targets="sagittal", stage_protocol=single_stage_protocol(repetitions=1))
    calibrated = coverage_study(seeds, **kw)
    prior = coverage_study(seeds, serial_calibration=False, **kw)
    assert np.median(prior.radius_95_mm) > np.median(calibrated.radius_95_mm)
    assert prior.coverage >= 0.85
    original = coverage.sources_from_calibration

    def without_serial(*args, **kwargs):
        s = original(*args, **kwargs)
        for part in ("probe", "needle"):
            s.parameter_covariance.pop(part)
        return s
    monkeypatch.setattr(coverage, "sources_from_calibration", without_serial)
    ignored = coverage_study(seeds, serial_calibration=False, **kw)
    assert ignored.coverage < 0.5, ignored.to_dict()


def _assembly_sources(scenario):
    """The assembly's MAP fit on the twin (stages taken as known) and the budget's sources from it."""
    from trusbot.calibration import calibrate_assembly
    from trusbot.calibration.two_step import with_result
    from trusbot.params import Calibration
    from trusbot.protocols import assembly_protocol
    from trusbot.twin import VirtualRobot, run_assembly_protocol
    from trusbot.uncertainty import sources_from_calibration
    robot = VirtualRobot(scenario=scenario, rng=3)
    robot.home()
    truth = robot.true_calibration
    stages = Calibration(top=truth.top, bottom=truth.bottom)
    result = calibrate_assembly(run_assembly_protocol(robot, assembly_protocol()), stages, "map")
    return sources_from_calibration(with_result(stages, "assembly", result))


def test_an_assembled_only_sag_is_seen_by_the_misfit_test_along_the_axis_it_lies_on():
    from trusbot.twin import VirtualRobot
    from trusbot.uncertainty import Topic
    # the sag is the assembled robot's: a stage alone on the bench does not show it
    robots = [VirtualRobot(scenario=s, rng=3) for s in ("ideal", "assembled-sag")]
    for r in robots:
        r.home()
    assert np.array_equal(robots[0].true_stage_point("top"), robots[1].true_stage_point("top"))
    t_ideal, t_sag = robots[0].true_end_points()[0], robots[1].true_end_points()[0]
    radius = np.hypot(*robots[0].true_stage_point("top"))
    assert t_sag - t_ideal == pytest.approx([0.0, -0.9 * radius / 34.896, 0.0], abs=1e-3)
    sag = _assembly_sources("assembled-sag")
    assert "tip" in sag.model_sigma_mm
    x, y, z = sag.model_tip_axes_mm
    assert y > 0.1 and y > 3 * max(x, z)  # along −y, where it is, not spread over x and z
    warning = [a for a in sag.assumptions if a.topic is Topic.ASSEMBLY and "χ² test" in a]
    assert len(warning) == 1 and "x, y, z at the tip" in warning[0]
    # no false alarm on the ideal robot
    ideal = _assembly_sources("ideal")
    assert "tip" not in ideal.model_sigma_mm and ideal.model_tip_axes_mm is None


@pytest.mark.slow
def test_an_unmodelled_assembled_sag_is_still_covered_with_its_misfit_warning():
    # issue 23 item 7: an effect of a shape the model does not have (the assembled robot sagging
    # ∝ the stage end's radius, ≤ 0.9 mm): the misfit test fires on every robot, the budget adds
    # it as model error, and at least 90 % of true tips stay inside the 95 % ellipsoid
    r = coverage_study(range(24), scenario="assembled-sag", n_targets=10, targets="base",
                       stage_protocol=single_stage_protocol(repetitions=1))
    assert all("tip" in m for m in r.misfit)
    assert r.coverage >= 0.90, r.to_dict()
